"""A minimal closed loop of core components for the tests (Gauss-Seidel order within a
communication step: reference, controller (reads plant and reference), plant (reads the
controller and the disturbance), disturbance). Not the orchestrator: just enough to show
that the control laws work."""

import numpy as np

from uvms.components import Disturbance, Plant, Reference
from uvms.conventions import wrap_angle


def run_loop(preset, controller_cls, *, T, h=1e-3, plant=None, controller=None,
             reference=None, disturbance=None, record=("tau",)):
    comps = {"ref": Reference(preset), "ctrl": controller_cls(preset), "plant": Plant(preset),
             "dist": Disturbance(preset)}
    comps["dist"].parameters["mode"] = 0
    for name, over in (("plant", plant), ("ctrl", controller), ("ref", reference),
                       ("dist", disturbance)):
        comps[name].set_parameters(over or {})
    ref, ctrl, pl, dist = comps["ref"], comps["ctrl"], comps["plant"], comps["dist"]
    ref.initialize(0.0)
    pl.initialize(0.0)
    dist.initialize(0.0)

    def wire():
        for s in ("eta", "eta_dot"):
            ctrl.inputs[s][:] = pl.outputs[s]
        for s in ("eta_d", "eta_d_dot", "eta_d_ddot"):
            ctrl.inputs[s][:] = ref.outputs[s]

    wire()
    ctrl.initialize(0.0)
    n = int(round(T / h))
    out = {k: [] for k in ("t", "eta", "eta_dot", "eta_d", "eta_d_dot", *record)}

    def sample(t):
        out["t"].append(t)
        for k in ("eta", "eta_dot"):
            out[k].append(pl.outputs[k].copy())
        for k in ("eta_d", "eta_d_dot"):
            out[k].append(ref.outputs[k].copy())
        for k in record:
            out[k].append(ctrl.outputs[k].copy())

    for k in range(n):
        t = k * h
        wire()
        sample(t)
        ctrl.do_step(t, h)
        pl.inputs["tau"][:] = ctrl.outputs["tau"]
        pl.inputs["tau_ext"][:] = dist.outputs["d"]
        pl.do_step(t, h)
        ref.do_step(t, h)
        dist.do_step(t, h)
    wire()
    sample(n * h)
    res = {k: np.array(v) for k, v in out.items()}
    e = res["eta"] - res["eta_d"]
    e[:, 3:] = wrap_angle(e[:, 3:])
    res["e"] = e
    res["e_dot"] = res["eta_dot"] - res["eta_d_dot"]
    return res
