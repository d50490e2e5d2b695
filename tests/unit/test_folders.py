"""The one writing rule's folder layer (orchestrator.folders), fast: the marker's lock and
rewrite, the claim's decision on the locked record, the record reader on special files,
the lists kept in step with the files, a moved and a copied folder (docs/results.md)."""

import errno
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from orchestrator import folders
from orchestrator.atomic import atomic_write
from orchestrator.folders import FolderError, OutputError


def marker(path):
    return json.loads((path / folders.MARKER).read_text())


def write(path, text="x"):
    atomic_write(path, lambda tmp: open(tmp, "w").write(text))


# ---- the marker's rewrite ---------------------------------------------------------------
def test_a_marker_rewrite_that_finds_no_room_changes_nothing_and_the_folder_stays_usable(
        tmp_path, monkeypatch):
    out = tmp_path / "run"
    with folders.claim(out, "run") as c:
        write(out / "run.json", "{}")
    good = (out / folders.MARKER).read_bytes()

    def full(fd, offset, length):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(os, "posix_fallocate", full)
    with pytest.raises(OutputError, match="No space left on device"):
        folders.claim(out, "run", force=True)   # it records its writer: a rewrite
    assert (out / folders.MARKER).read_bytes() == good, \
        "a rewrite refused for want of room must leave the marker as it was"
    monkeypatch.undo()
    with folders.claim(out, "run", force=True) as c:   # not refused forever
        c.replace()
    assert not (out / "run.json").exists()


def test_a_short_write_of_the_marker_is_completed_not_padded_with_zeros(tmp_path,
                                                                        monkeypatch):
    real = os.pwrite

    def short(fd, data, offset):          # one byte at a time, as a full disk may
        return real(fd, bytes(data[:1]), offset)
    out = tmp_path / "f"
    c = folders.claim(out, "files")
    monkeypatch.setattr(os, "pwrite", short)
    c.will_write("a.json")
    monkeypatch.undo()
    c.release()
    raw = (out / folders.MARKER).read_bytes()
    assert b"\x00" not in raw, "the marker holds zero bytes: a short write was padded"
    assert marker(out)["files"] == ["a.json"]


def test_a_failed_marker_write_puts_the_old_record_back(tmp_path, monkeypatch):
    out = tmp_path / "f"
    c = folders.claim(out, "files")
    c.will_write("a.json")
    calls = []
    real = os.pwrite

    def fails_once(fd, data, offset):
        calls.append(offset)
        if len(calls) == 1:               # half the new record, then an I/O error
            real(fd, bytes(data[:len(data) // 2]), offset)
            raise OSError(errno.EIO, "Input/output error")
        return real(fd, data, offset)
    monkeypatch.setattr(os, "pwrite", fails_once)
    with pytest.raises(OutputError, match="Input/output error"):
        c.will_write("b.json")
    monkeypatch.undo()
    c.release()
    assert marker(out)["files"] == ["a.json"], "the old record must be put back"


# ---- the claim decides on the locked record ---------------------------------------------
def test_a_writer_that_finishes_between_the_check_and_the_lock_is_seen(tmp_path,
                                                                       monkeypatch):
    """Another process lists a.json and lets go just before this claim locks: the claim
    must read the record from the locked marker, so a.json stays listed (ours), not the
    user's forever."""
    out = tmp_path / "f"
    folders.claim(out, "files").release()
    real = folders._lock_marker

    def other_writer_first(path, what):
        subprocess.run([sys.executable, "-c", (
            "from orchestrator import folders; from orchestrator.atomic import "
            "atomic_write; import sys; p = sys.argv[1]; c = folders.claim(p, 'files'); "
            "atomic_write(c.path / 'a.json', lambda t: open(t, 'w').write('{}'))"),
            str(out)], check=True, cwd=os.getcwd())
        return real(path, what)
    monkeypatch.setattr(folders, "_lock_marker", other_writer_first)
    c = folders.claim(out, "files", files=["a.json"], replace=True)
    c.release()
    assert "a.json" in marker(out)["files"], \
        "a file listed by a writer that finished before the lock was unlisted"


def test_a_refused_claim_leaves_no_marker_and_does_not_rewrite_one(tmp_path):
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("x")
    with pytest.raises(FolderError, match="not empty and was not written by uvms-cosim"):
        folders.claim(user, "run")
    assert sorted(os.listdir(user)) == ["notes.txt"]
    (user / "path.png").write_text("my figure")
    with pytest.raises(FolderError, match="path.png exists and was not written"):
        folders.claim(user, "files", files=["path.png"], replace=True)
    assert sorted(os.listdir(user)) == ["notes.txt", "path.png"], \
        "a refused files claim left its marker in the user's folder"
    run = tmp_path / "run"
    with folders.claim(run, "run", command="uvms-cosim run x"):
        write(run / "path.png")
    before = (run / folders.MARKER).read_bytes()
    with pytest.raises(FolderError, match="pass --force"):
        folders.claim(run, "files", files=["path.png"], command="uvms-cosim plot")
    assert (run / folders.MARKER).read_bytes() == before, "a refused claim rewrote the marker"
    folders.claim(run, "files", files=["path.png"], replace=True,
                  command="uvms-cosim plot").release()
    assert marker(run)["command"] == "uvms-cosim run x", \
        "a command adding files to a run folder replaced the run's writer record"


def test_a_second_claim_is_refused_while_the_first_holds_the_lock(tmp_path):
    out = tmp_path / "run"
    c = folders.claim(out, "run")
    try:
        with pytest.raises(FolderError, match="being written by process"):
            folders.claim(out, "run", force=True)
    finally:
        c.release()


def test_claims_racing_for_one_new_folder_give_one_writer(tmp_path):
    out, won, lost = tmp_path / "race", [], []
    barrier = threading.Barrier(8)

    def take():
        barrier.wait()
        try:
            won.append(folders.claim(out, "run"))
        except FolderError as exc:
            lost.append(str(exc))
    threads = [threading.Thread(target=take) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(won) == 1, (won, lost)
    won[0].release()


# ---- the record reader ------------------------------------------------------------------
@pytest.mark.parametrize("special", ["fifo", "dev_zero", "symlink", "huge"])
def test_a_status_file_that_is_not_a_small_regular_file_reads_as_no_status(tmp_path,
                                                                          special):
    out = tmp_path / "run"
    with folders.claim(out, "run"):
        pass
    target = out / "run.json"
    if special == "fifo":
        os.mkfifo(target)
    elif special == "dev_zero":
        target.symlink_to("/dev/zero")
    elif special == "symlink":
        (tmp_path / "elsewhere.json").write_text('{"status": "running"}')
        target.symlink_to(tmp_path / "elsewhere.json")
    else:
        with open(target, "wb") as fh:
            fh.truncate(folders.MAX_RECORD_BYTES + 1)
    result = []
    t = threading.Thread(target=lambda: result.append(folders.inspect(out)), daemon=True)
    t.start()
    t.join(10)
    assert result, f"inspect hung on a run.json that is a {special}"
    assert result[0].status is None
    assert folders.read_record(target) == {}


# ---- the lists follow the files ---------------------------------------------------------
def test_remove_deletes_only_a_listed_file_and_unlists_it(tmp_path):
    out = tmp_path / "campaign"
    with folders.claim(out, "campaign"):
        write(out / "box_rms.png")
        (out / "box_x_tilde_inf.png").write_text("the user's")
        assert folders.remove(out / "box_rms.png")
        assert folders.remove(out / "box_x_tilde_inf.png") is False
    assert not (out / "box_rms.png").exists()
    assert (out / "box_x_tilde_inf.png").read_text() == "the user's", \
        "a file the marker does not list was deleted"
    assert "box_rms.png" not in marker(out)["files"], "a deleted file stayed listed"


def test_a_renamed_or_deleted_stream_is_unlisted(tmp_path):
    from orchestrator import results
    out = tmp_path / "run"

    class Rec(results.Recorder):
        def __init__(self):               # just the stream
            self.stream = results.Stream(out, ["time"])
    with folders.claim(out, "run"):
        r = Rec()
        r.stream.append(__import__("numpy").zeros((2, 1)))
        r.stream.close()
        r.publish_csv(out / "results.csv")
        r.discard_raw()
    listed = marker(out)["files"]
    assert results.PARTIAL_CSV not in listed and results.PARTIAL_RAW not in listed, listed
    assert "results.csv" in listed


def test_a_write_through_a_symlinked_sub_folder_is_refused(tmp_path):
    out, elsewhere = tmp_path / "fmus", tmp_path / "elsewhere"
    elsewhere.mkdir()
    with folders.claim(out, "fmus") as c:
        (out / "mares").symlink_to(elsewhere)
        with pytest.raises(OutputError, match="not a folder uvms-cosim made"):
            write(out / "mares" / "plant.fmu")
        assert "mares/plant.fmu" not in c.record["files"]
    assert os.listdir(elsewhere) == [], "a file was written through the symbolic link"


def test_an_atomic_write_rewrites_the_marker_only_for_a_new_name(tmp_path, monkeypatch):
    out = tmp_path / "run"
    c = folders.claim(out, "run")
    write(out / "run.json")
    saves = []
    monkeypatch.setattr(folders, "_write_marker", lambda *a: saves.append(a))
    write(out / "run.json")
    write(out / "run.json")
    c.release()
    assert saves == [], f"rewriting a listed file rewrote the marker {len(saves)} times"


def test_the_first_atomic_write_of_a_new_name_rewrites_the_marker_once(tmp_path,
                                                                      monkeypatch):
    """The new name and the staging folder its temporary file goes to are listed in one
    rewrite of the marker, not one each."""
    out = tmp_path / "run"
    saves = []
    real = folders._write_marker
    with folders.claim(out, "run") as c:
        monkeypatch.setattr(folders, "_write_marker",
                            lambda *a: (saves.append(a[1]["files"][:]), real(*a)))
        write(out / "run.json")
        (out / "sub").mkdir()
        write(out / "sub" / "a.txt")
        monkeypatch.setattr(folders, "_write_marker", real)
        assert c.record["folders"] == [folders.STAGING, f"sub/{folders.STAGING}"]
    assert saves == [["run.json"], ["run.json", "sub/a.txt"]], saves


def test_a_killed_writers_temporary_file_is_removed_by_the_next_claim(tmp_path):
    out = tmp_path / "run"
    with folders.claim(out, "run"):
        staging = folders.staging(out)
        (staging / ".results.mat.0123abcd.tmp").write_text("half")   # killed here
        (staging / "mine.txt").write_text("not a temporary file of ours")
    assert folders.STAGING in marker(out)["folders"]
    with folders.claim(out, "run", force=True):
        pass
    assert sorted(os.listdir(out / folders.STAGING)) == ["mine.txt"]
    os.unlink(out / folders.STAGING / "mine.txt")
    with folders.claim(out, "run", force=True):
        pass
    assert not (out / folders.STAGING).exists()
    assert folders.STAGING not in marker(out)["folders"]


# ---- moved and copied folders -----------------------------------------------------------
def test_a_moved_folder_stays_ours_and_a_copied_one_is_refused(tmp_path):
    out = tmp_path / "run"
    with folders.claim(out, "run"):
        write(out / "run.json", "{}")
    moved = tmp_path / "moved"
    os.rename(out, moved)
    with folders.claim(moved, "run", force=True) as c:
        c.replace()
    assert marker(moved)["folder"] == str(moved), "the moved folder's new path not recorded"
    with folders.claim(moved, "run", force=True):
        write(moved / "run.json", "{}")
    copy = tmp_path / "copy"
    shutil.copytree(moved, copy, symlinks=True)
    with pytest.raises(FolderError, match="was copied here"):
        folders.claim(copy, "run", force=True)
    assert (copy / "run.json").exists()


def test_git_ignores_the_marker_and_the_staging_folder_written_into_the_project():
    """``l1-check --figure lambda.png`` or ``export-ssp --out pkg.ssp`` run in the project
    claim it as a ``files`` folder: its marker and staging folder are not the project's."""
    root = Path(__file__).resolve().parents[2]
    ignored = (root / ".gitignore").read_text().splitlines()
    assert folders.MARKER in ignored and f"{folders.STAGING}/" in ignored
