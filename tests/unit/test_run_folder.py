"""The run folder's files come from one list of writers (orchestrator.results.WRITERS): a
new output format is one entry, claimed, listed and written like the others; a writer that
fails fails the run without losing the other files (an optional one only warns); rows that
cannot be read back fail one file, not every writer that needs them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from orchestrator import results, scenario
from orchestrator.atomic import atomic_write
from orchestrator.runner import run

#: a short direct run: 50 base steps of 1 ms, every one recorded
SCENARIO = {"preset": "mares", "duration": 0.05, "controller": {"type": "fbl"},
            "outputs": {"interval": 0.001}}


def _run(tmp_path, **kw):
    kw.setdefault("figures", False)
    return run(scenario.from_dict(SCENARIO), out=tmp_path / "r", backend="direct",
               progress=False, **kw)


def _record(tmp_path) -> dict:
    return json.loads((tmp_path / "r" / "run.json").read_text())


def _with(monkeypatch, *writers) -> None:
    monkeypatch.setattr(results, "WRITERS", results.WRITERS + writers)


def _npy(run_: results.FinishedRun) -> list[str]:
    def w(tmp):
        with open(tmp, "wb") as fh:
            np.save(fh, np.asarray(run_.rows()))
    atomic_write(run_.folder / "results.npy", w)
    return ["results.npy"]


def test_a_new_output_format_is_one_entry_of_the_writers(tmp_path, monkeypatch):
    _with(monkeypatch, results.Writer("results.npy", _npy, late=True))
    assert "results.npy" in results.run_files("png")        # claimed before the run
    for force in (False, True):         # the second run replaces it: the marker lists it
        r = _run(tmp_path, force=force)
        assert r.status == "completed" and r.write_error is None
    folder = tmp_path / "r"
    assert "results.npy" in _record(tmp_path)["files"]
    assert "results.npy" in json.loads((folder / ".uvms-cosim").read_text())["files"]
    rows = np.load(folder / "results.npy")
    csv = np.loadtxt(folder / "results.csv", delimiter=",", skiprows=1)
    assert rows.shape == csv.shape == (51, rows.shape[1])      # t0 and 50 steps
    # results.csv prints 12 significant digits (%.12g): a relative error below 5e-12
    np.testing.assert_allclose(csv, rows, rtol=1e-11, atol=0)


def test_every_file_a_run_writes_is_one_its_claim_names(tmp_path):
    r = _run(tmp_path, figures=True)
    assert r.status == "completed"
    written = {p.name for p in (tmp_path / "r").iterdir()} - {".uvms-cosim"}
    meta = _record(tmp_path)
    assert written == set(meta["files"])
    assert written <= set(results.run_files("png"))
    assert {"results.csv", "results.columns.csv", "metrics.json", "results.mat", "run.json",
            "path.png", "errors.png", "commands.png"} == written


def _boom(run_):
    raise RuntimeError("boom")


@pytest.mark.parametrize("late", [False, True])
def test_a_writer_that_fails_fails_the_run_and_the_others_are_written(tmp_path, monkeypatch,
                                                                      late):
    _with(monkeypatch, results.Writer("broken.dat", _boom, late=late))
    r = _run(tmp_path)
    meta = _record(tmp_path)
    message = (f"cannot write {tmp_path / 'r' / 'broken.dat'}: internal error: "
               "RuntimeError: boom")
    assert r.status == meta["status"] == "failed"
    assert meta["write_errors"] == [message] and r.write_error == message
    assert {"results.csv", "results.columns.csv", "metrics.json", "results.mat"} \
        <= set(meta["files"])
    assert "broken.dat" not in meta["files"]


def test_an_optional_writer_that_fails_only_warns(tmp_path, monkeypatch):
    _with(monkeypatch, results.Writer("extra", _boom, late=True, optional=True))
    logged = []
    r = _run(tmp_path, log=logged.append)
    meta = _record(tmp_path)
    assert r.status == meta["status"] == "completed" and "write_errors" not in meta
    assert meta["extra_error"] == "boom"
    assert logged == ["warning: extra not written: boom"]


def test_rows_that_cannot_be_read_back_fail_one_file_and_keep_the_raw_stream(tmp_path,
                                                                           monkeypatch):
    def lost(self):
        raise RuntimeError("the raw stream is gone")
    monkeypatch.setattr(results.Recorder, "data", lost)
    _with(monkeypatch, results.Writer("results.npy", _npy, late=True))
    r = _run(tmp_path, figures=True)
    meta = _record(tmp_path)
    assert r.status == "failed"
    # told once, by results.mat (the first to ask); the figures and results.npy skipped
    assert meta["write_errors"] == [f"cannot write {tmp_path / 'r' / 'results.mat'}: "
                                    "internal error: RuntimeError: the raw stream is gone"]
    assert "figures_error" not in meta
    assert set(meta["files"]) == {"results.csv", "results.columns.csv", "metrics.json",
                                  results.PARTIAL_RAW, "run.json"}
    assert (tmp_path / "r" / results.PARTIAL_RAW).is_file()
