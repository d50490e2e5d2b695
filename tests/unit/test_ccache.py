"""orchestrator.ccache: C code compiled once per digest, into the checkout's build folder
or one private folder per process where that cannot be written."""

import pytest

from orchestrator import ccache


class Failed(Exception):
    pass


def _source(tmp_path):
    src = tmp_path / "one.c"
    src.write_text("int one(void) { return 1; }\n")
    return src


def test_an_output_is_compiled_once_and_reused(tmp_path):
    src = _source(tmp_path)
    out = ccache.folder("t", tmp_path / "cache") / f"one-{ccache.digest(src.read_bytes())}.so"
    cmd = ["cc", "-shared", "-fPIC", str(src)]
    assert ccache.compile_once(out, cmd, error=Failed, what="one", no_compiler="{exc}") == out
    made = out.stat().st_mtime_ns
    ccache.compile_once(out, ["false"], error=Failed, what="one", no_compiler="{exc}")
    assert out.stat().st_mtime_ns == made          # there already: not compiled again
    assert sorted(p.name for p in out.parent.iterdir()) == [out.name]   # no temporary


def test_a_failed_compile_says_why_and_leaves_nothing(tmp_path):
    out = tmp_path / "bad.so"
    (tmp_path / "bad.c").write_text("this is not C\n")
    with pytest.raises(Failed, match=r"(?s)compiling the bad one failed \(cc .*error"):
        ccache.compile_once(out, ["cc", "-shared", "bad.c"], cwd=tmp_path, error=Failed,
                            what="the bad one", no_compiler="{exc}")
    with pytest.raises(Failed, match="no compiler here: .*No such file"):
        ccache.compile_once(out, ["/no/such/cc"], error=Failed, what="x",
                            no_compiler="no compiler here: {exc}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.c"]


def test_a_cache_that_cannot_be_made_gives_one_private_folder_per_process(tmp_path):
    """(an installed, read-only package: here a cache under a file, which cannot be
    made) one private folder, not one per call (before: a mkdtemp folder per compile,
    never removed), removed at exit."""
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    first = ccache.folder("blocked-test", blocker / "cache")
    again = ccache.folder("blocked-test", blocker / "cache")
    assert first == again and first.is_dir() and blocker not in first.parents
    ccache._remove_private()                            # what runs at exit
    assert not first.exists()
