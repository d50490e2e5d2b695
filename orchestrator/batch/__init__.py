"""One batch engine for grids and campaigns: a plan of samples (a base scenario times
gridded and sampled factors), run on Dask worker processes in-process with
``runner.run``, recorded and resumed the same way, summarised with figures.

The user's manual (both file formats, outputs, resume rules, Dask): docs/batch.md.

    plan.py, factors.py, grid_spec.py   files -> Plan (every sample validated)
    store.py, fmus.py                   the folder's record, the resume rule, FMU digests
    session.py, execute.py, worker.py   claim, run what is missing, record each result
    summary.py, compare.py, figures.py  summary.csv / worst.csv / comparison.*, figures
"""

from .execute import ALLOWED_FAILURES, BatchRunError
from .factors import BatchError
from .grid_spec import VEHICLE
from .grid_spec import load as load_grid
from .plan import Plan, Sample
from .plan import from_dict as campaign_from_dict
from .plan import load as load_campaign
from .session import run_batch
from .store import METRICS, parse_runs, read_runs

__all__ = ["ALLOWED_FAILURES", "BatchError", "BatchRunError", "METRICS", "Plan", "Sample",
           "VEHICLE", "campaign_from_dict", "load_campaign", "load_grid", "parse_runs",
           "read_runs", "run_batch"]
