"""A campaign's summary.csv (orchestrator.batch.summary): statistics over the completed
runs that are a result; the not-a-result ones are counted, never averaged in."""

import csv
from types import SimpleNamespace

from orchestrator.batch import summary
from orchestrator.batch.summary import SUMMARY_METRICS


def _row(sample, rms, flags=""):
    row = dict.fromkeys(SUMMARY_METRICS, "")
    row.update(sample_id=sample, controller="fbl", condition="all", status="completed",
               message="", rms_position=str(rms), flags=flags, sim_time="3")
    return row


def test_the_statistics_leave_out_the_runs_that_are_not_a_result(tmp_path, monkeypatch):
    monkeypatch.setattr(summary, "box_plots", lambda *args: [])
    task = SimpleNamespace(id="s1", controller="fbl", condition="all",
                           scenario=SimpleNamespace(resolved={"plant": {"eta0": [0.0] * 6}}))
    plan = SimpleNamespace(kind="campaign", tasks=[task], factor_paths=[])
    rows = [_row("s1", 0.1), _row("s2", 0.3), _row("s3", 50.0, flags="1")]   # s3 capsized
    summary.summarise(plan, tmp_path, rows)
    (rms,) = [r for r in csv.DictReader(open(tmp_path / summary.SUMMARY_CSV))
              if r["metric"] == "rms_position"]
    assert (rms["samples"], rms["failed"], rms["not_a_result"], rms["n"]) == ("3", "0", "1",
                                                                              "2")
    assert float(rms["max"]) == 0.3 and float(rms["mean"]) == 0.2
