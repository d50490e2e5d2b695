"""The C entry points of the compiled component steps (uvms.steps): ``int32_t
step(int64_t *args, double t, double h)`` per compiled step (uvms.kinds says which kind
uses which), each compiled (or loaded from the compile cache) the first time its address
is asked for (``address``, which ``Component.step_address`` calls); importing uvms
compiles none of them."""

from __future__ import annotations

from numba import carray, types

from . import steps
from ._jit import cfunc, njit
from .kinds import KINDS, resolve

SIGNATURE = types.int32(types.CPointer(types.int64), types.float64, types.float64)


@njit
def table(args):
    return carray(args, (1 + 2 * args[0],))


def plant():
    @cfunc(SIGNATURE)
    def plant(args, t, h):
        return steps.plant_step(table(args), t, h)
    return plant


def reference():
    @cfunc(SIGNATURE)
    def reference(args, t, h):
        return steps.reference_step(table(args), t, h)
    return reference


def disturbance():
    @cfunc(SIGNATURE)
    def disturbance(args, t, h):
        return steps.disturbance_step(table(args), t, h)
    return disturbance


def controller_fbl():
    @cfunc(SIGNATURE)
    def controller_fbl(args, t, h):
        return steps.fbl_step(table(args), t, h)
    return controller_fbl


def controller_smc():
    @cfunc(SIGNATURE)
    def controller_smc(args, t, h):
        return steps.smc_step(table(args), t, h)
    return controller_smc


def controller_l1():
    @cfunc(SIGNATURE)
    def controller_l1(args, t, h):
        return steps.l1_step(table(args), t, h)
    return controller_l1


def delay():
    @cfunc(SIGNATURE)
    def delay(args, t, h):
        return steps.delay_step(table(args), t, h)
    return delay


#: the entry points made so far (kept alive for the process)
_ENTRIES: dict = {}


def entry(kind: str):
    """The compiled ``numba.cfunc`` of a kind (uvms.kinds names the function that makes
    it; kinds sharing a step, the delays, share one entry)."""
    cf = _ENTRIES.get(kind)
    if cf is None:
        path = KINDS[kind].entry
        cf = next((_ENTRIES[k] for k in _ENTRIES if KINDS[k].entry == path), None)
        if cf is None:
            cf = resolve(kind, "entry")()
        _ENTRIES[kind] = cf
    return cf


def address(kind: str) -> int:
    return entry(kind).address
