"""Closed loops for the tests, run by the orchestrator's own master (direct backend: the core
components in-process, the default Gauss-Seidel order controller, plant, reference,
disturbance). There is no second stepping loop in the tests: what they check is what a run
computes."""


import orchestrator
from orchestrator.results import by_signal
from uvms.conventions import wrap_angle
from uvms.kinds import LAWS as KIND_LAWS

#: controller kind -> controller.type (uvms.kinds)
LAWS = {kind: law for law, kind in KIND_LAWS.items()}


def run_loop(preset: str, kind: str, *, T: float, h: float = 1e-3, plant=None,
             controller=None, reference=None, uncertainty=None, disturbance=None) -> dict:
    """A scenario of ``preset`` with the controller ``kind`` (``controller_fbl`` ...) run for
    T seconds at base step h, every step recorded; the disturbance is off unless given.
    The tables are scenario sections (``plant = {"eta0": ...}``, ``uncertainty =
    {"delta_M": 0.25}``). Returns arrays by signal name (``t``, ``eta``, ``tau`` ...; rows
    t = 0, h, ..., T) plus ``e`` = eta - eta_d (angles wrapped) and ``e_dot``."""
    sc = {"preset": preset, "duration": T, "step": h, "name": "test_loop",
          "controller": {"type": LAWS[kind], **(controller or {})},
          "plant": plant or {}, "reference": reference or {},
          "uncertainty": uncertainty or {},
          "disturbance": disturbance or {"mode": "off"},
          "outputs": {"interval": h, "figures": False}}
    r = orchestrator.run(sc, backend="direct", keep_data=True, progress=False,
                         l1_design=False)
    assert r.status == "completed", r.message
    res = by_signal(r.data, r.signals)          # the recorder's own split: time, eta, ...
    res["t"] = res.pop("time")
    e = res["eta"] - res["eta_d"]
    e[:, 3:] = wrap_angle(e[:, 3:])
    res["e"] = e
    res["e_dot"] = res["eta_dot"] - res["eta_d_dot"]
    return res
