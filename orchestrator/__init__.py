"""The co-simulation host of uvms-cosim: scenarios in, run folders out.

From Python::

    import orchestrator
    result = orchestrator.run("scenarios/examples/mares_fbl_helix.toml", duration=20.0,
                              backend="direct", keep_data=True)
    print(result.status, result.rtf, result.metrics["error"]["whole_run"]["grouped"])
    eta = result.signal("eta")          # (rows, 6): the recorded pose

``run`` is the one entry point the CLI's ``uvms-cosim run`` uses too (docs/python.md).
"""

from __future__ import annotations


def run(scenario, *, out=None, duration: float | None = None, algorithm: str | None = None,
        l1_design: bool = True, **options):
    """Run a scenario and return its ``RunResult`` (orchestrator.runner).

    ``scenario``: a scenario file (str or Path), a dict with a scenario's tables (as the TOML
    would give), or a ``Scenario`` (orchestrator.scenario.load / from_dict). ``out``: the run
    folder to write (None: nothing is written; results are in the returned object with
    ``keep_data=True``). ``duration`` / ``algorithm`` override the scenario's.
    ``l1_design``: for an L1 controller, add the design's lambda = L ||G||_L1 to the metrics
    (analysis.l1_check.design_metrics, about 0.5 s). ``options`` go to ``runner.run``:
    ``backend`` ("fmu" default, "direct"), ``fmu_dir``, ``force``, ``progress``,
    ``figures``, ``keep_data``, ``timeout``, ``log``. Bad input raises ``ValueError`` subclasses
    (ScenarioError, FolderError, RunError) naming what is wrong; a run that fails while
    stepping returns with ``status == "failed"``."""
    from pathlib import Path

    from . import scenario as scn
    from .runner import run as run_scenario
    if isinstance(scenario, (str, Path)):
        sc = scn.load(scenario)
    elif isinstance(scenario, dict):
        sc = scn.from_dict(scenario)
    elif isinstance(scenario, scn.Scenario):
        sc = scenario
    else:
        raise TypeError(f"scenario: a file path, a dict or a Scenario is required, not "
                        f"{type(scenario).__name__}")
    sc = sc.with_overrides(duration=duration, algorithm=algorithm)
    design = None
    if l1_design:
        from analysis.l1_check import design_metrics
        design = design_metrics(sc)
    return run_scenario(sc, out=None if out is None else Path(out), l1_design=design,
                        **options)
