"""The grid comparison's one-line reading (orchestrator.batch.compare.takeaway), computed
from the table: the ranking, the price of the best tracker, cells that did not complete."""

import math

from orchestrator.batch.compare import md_cell, takeaway


def _row(ctrl, rms, chat, sat=0.0, status="completed", cond="c1"):
    return {"vehicle": "mares", "condition": cond, "controller": ctrl, "status": status,
            "rms_position": rms, "chattering": chat, "saturated": sat}


def test_ranking_and_price_of_the_best():
    rows = [_row("fbl", 0.434, 0.629), _row("smc", 0.045, 0.594),
            _row("l1", 2.67e-6, 20.1, sat=0.00235)]
    (line,) = takeaway(rows)
    assert line == ("mares under c1: every controller completed; position RMS after settling "
                    "l1 2.67e-06 m < smc 0.045 m < fbl 0.434 m; l1 tracks best at 33.8x the "
                    "chattering of smc, saturated 0.235 % of the time.")


def test_one_line_per_condition_and_incomplete_cells_named():
    rows = [_row("fbl", 1.0, 1.0, cond="a"), _row("l1", 0.5, 0.5, cond="a"),
            _row("fbl", math.nan, math.nan, status="failed", cond="b"),
            _row("l1", 0.1, 2.0, cond="b")]
    a, b = takeaway(rows)
    # the best tracker is also the calmest: no price to report
    assert a == ("mares under a: every controller completed; position RMS after settling "
                 "l1 0.5 m < fbl 1 m.")
    assert b == "mares under b: not every cell completed (fbl failed: see the message column)"


def test_markdown_cells_are_escaped():
    assert md_cell("a | b\nc") == "a \\| b c"


def test_no_price_named_when_the_commands_are_alike():
    """Chattering within 5 % of the calmest command is not called a price."""
    (line,) = takeaway([_row("fbl", 3.1e-7, 0.031), _row("l1", 1.9e-10, 0.0312)])
    assert line == ("mares under c1: every controller completed; position RMS after settling "
                    "l1 1.9e-10 m < fbl 3.1e-07 m.")


def test_a_cell_that_is_not_a_result_is_marked_and_left_out_of_the_ranking():
    """Issue 27: a completed cell that breaks a FLAGS rule (here lost = 1, saturated = 8)
    is named in the table's not-a-result column and in the reading, not ranked."""
    from types import SimpleNamespace

    from orchestrator.batch.compare import markdown, table_rows
    plan = SimpleNamespace(name="g", description="", conditions={"c1": ""}, tasks=[
        SimpleNamespace(id=f"mares_{c}_c1", controller=c,
                        factors={"preset": "mares", "conditions": "c1"})
        for c in ("fbl", "smc")])
    runs = [{"sample_id": "mares_fbl_c1", "status": "completed", "message": "",
             "rms_position": "0.16", "chattering": "5", "flags": "9"},
            {"sample_id": "mares_smc_c1", "status": "completed", "message": "",
             "rms_position": "0.05", "chattering": "1", "flags": "0"}]
    rows = table_rows(plan, runs)
    assert rows[0]["flags"] == "lost + saturated" and rows[1]["flags"] == ""
    md = markdown(plan, rows)
    assert "| not a result |" in md and "| lost + saturated |" in md
    flagged, ranked = takeaway(rows)
    assert flagged == ("mares under c1: not a result for fbl (lost + saturated) (the "
                       "not-a-result column)")
    assert ranked.startswith("mares under c1: of the others, position RMS after settling "
                             "smc 0.05 m")
