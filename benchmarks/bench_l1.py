"""One certified L1 norm of the 9-DOF L1 design (G = H (I - C), default gains, omega_c =
20 rad/s, as one 27-state, 9-input, 18-output system) against a naive dense
impulse-response integration (python-control's impulse_response on a uniform grid,
trapezoid of |g_ij|, the grid halved until the result is within the same relative
accuracy of the certified value). Same process, alternated over repeats."""

from __future__ import annotations

import statistics
import time

import control
import numpy as np


def design():
    from analysis.l1_norm import design_G
    from uvms.control.shared import default_gains
    kp, kd = default_gains(9)
    return control.append(*[control.ss(design_G(float(p), float(d), 20.0))
                            for p, d in zip(kp, kd)])


def naive(G, n_points: int) -> float:
    margin = -np.max(np.linalg.eigvals(G.A).real)
    t = np.linspace(0.0, 40.0 / margin, n_points)
    resp = control.impulse_response(G, T=t)
    y = np.asarray(resp.outputs)                       # (outputs, inputs, time)
    integ = np.trapezoid(np.abs(y), t, axis=-1)
    return float(integ.sum(axis=1).max())


def main(repeats: int = 3, rtol: float = 1e-4) -> list[str]:
    from analysis.l1_norm import l1_norm
    G = design()
    est, lo, up = l1_norm(G, rtol=rtol)
    n = 1000                                            # grid needed by the naive method
    while abs(naive(G, n) - est) > rtol * est and n < 4_000_000:
        n *= 2
    t_cert, t_naive = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        l1_norm(G, rtol=rtol)
        t_cert.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        value = naive(G, n)
        t_naive.append(time.perf_counter() - t0)
    ratios = [b / a for a, b in zip(t_cert, t_naive)]
    return ["## L1 norm of the 9-DOF design: certified bracket vs dense integration", "",
            f"G: {G.nstates} states, {G.ninputs} inputs, {G.noutputs} outputs. Certified: "
            f"[{lo:.7g}, {up:.7g}] (relative gap ≤ {rtol:g}). Naive: {n} uniform points "
            f"to come within {rtol:g} of it (value {value:.7g}, no bound on its error). "
            f"{repeats} alternated repeats.", "",
            "| method | s (median) | naive/certified |", "|---|---|---|",
            f"| certified `l1_norm` | {statistics.median(t_cert):.3f} | |",
            f"| dense `impulse_response` + trapezoid | {statistics.median(t_naive):.3f} | "
            f"**{statistics.median(ratios):.1f}×** ({min(ratios):.1f}-{max(ratios):.1f}) |"]


if __name__ == "__main__":
    print("\n".join(main()))
