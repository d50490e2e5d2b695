"""Control laws of the thesis, corrected (spec/CONTROL.md): feedback linearisation (fbl),
sliding mode (smc) and L1 adaptive control (l1). Each module offers
``output(t, x, u, p) -> Command`` and, if it has a state, ``update(t, x, u, p) -> x_next``,
with ``p`` a frozen parameter dataclass holding the controller's *nominal* model."""
