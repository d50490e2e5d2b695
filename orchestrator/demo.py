"""Interim demo (until the co-simulation exists): a short open-loop simulation of both
presets with the core model, and a summary of energy and final state.

Each preset starts at rest, slightly rolled and pitched, with the arm (if any) away from
its rest pose, and is released with tau = 0 for 10 s, once without drag (energy must be
conserved: a check of the physics) and once with drag and a 0.2 m/s current (energy is
dissipated and the vehicle drifts with the current).
"""

from __future__ import annotations

import time

import numpy as np

from uvms import Model

DURATION = 10.0   # s
H = 1e-3          # s, RK4 step (MODEL.md §5: h <= 2 ms for the 9-DOF model)


def _initial_state(ndof: int) -> tuple[np.ndarray, np.ndarray]:
    eta = np.zeros(ndof)
    eta[3:6] = [0.2, -0.15, 0.3]          # roll, pitch, yaw, rad
    if ndof > 6:
        eta[6:] = [0.5, -0.6, 0.8]        # joint angles, rad
    zeta = np.zeros(ndof)
    zeta[0] = 0.3                         # surge, m/s
    return eta, zeta


def simulate(model: Model, duration: float = DURATION, h: float = H):
    eta, zeta = _initial_state(model.ndof)
    E0 = model.energy(eta, zeta)
    tau = np.zeros(model.ndof)
    n = int(round(duration / h))
    t0 = time.perf_counter()
    eta, zeta = model.step(eta, zeta, tau, h, nsteps=n)
    wall = time.perf_counter() - t0
    return E0, model.energy(eta, zeta), eta, zeta, wall


def main() -> int:
    np.set_printoptions(precision=4, suppress=True, linewidth=120)
    print(f"uvms-cosim interim demo: open loop, tau = 0, {DURATION:g} s, RK4 h = {H * 1e3:g} ms\n")
    for name in ("mares", "jason_puma"):
        for drag, current in ((False, (0.0, 0.0, 0.0)), (True, (0.2, 0.0, 0.0))):
            m = Model.from_preset(name, drag=drag, current=current)
            simulate(m, duration=H)   # load the compiled kernels before timing
            E0, E1, eta, zeta, wall = simulate(m)
            label = "drag on, current 0.2 m/s north" if drag else "drag off, no current"
            print(f"{name:10s} {label}")
            print(f"  energy  E(0) = {E0:12.5f} J   E(T) = {E1:12.5f} J   "
                  f"change = {E1 - E0:+.3e} J")
            print(f"  eta(T)  = {eta}")
            print(f"  zeta(T) = {zeta}")
            print(f"  wall {wall:.3f} s = {DURATION / wall:.0f}x real time "
                  f"({4 * DURATION / H / wall / 1e3:.0f}k dynamics evaluations/s)\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
