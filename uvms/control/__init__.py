"""Control laws of the thesis, corrected (docs/controllers.md, docs/thesis.md#errata):
feedback linearisation (fbl), sliding mode (smc) and L1 adaptive control (l1); and the
industry baseline, PID with gravity-and-buoyancy compensation (pid). Each module offers
``output(t, x, u, p) -> Command`` and, if it has a state, ``update(t, x, u, p) -> x_next``,
with ``p`` a frozen parameter dataclass holding the controller's *nominal* model; both run
the law's compiled kernels, the same the compiled component steps run (shared.py)."""
