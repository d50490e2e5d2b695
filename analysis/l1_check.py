"""The L1-norm condition of an L1 adaptive design (docs/l1-analysis.md): the Lipschitz
bound L of the model mismatch, estimated from sampled Jacobians, and lambda = L ||G||_L1
for a parameter set (``design_check``) or a scenario (``scenario_check``; the quick
``scenario_lambda`` a run's metrics carry). The scenario's true and nominal models are built
by the same components a run uses (``scenario_models``).
"""

from __future__ import annotations

import math

import numpy as np

from . import L_SAMPLES
from .l1_norm import condition, design_G, l1_norm, min_bandwidth, time_delay_margin


def uncertainty(plant, nominal, eta, eta_dot) -> np.ndarray:
    """f(eta, eta_dot) = M_e^-1 (n_e_hat - n_e): the acceleration error the nominal
    inversion leaves (the part not proportional to the command; the inertia mismatch is the
    input gain omega of the L1 design)."""
    M_e, n_e = plant.earth_frame(eta, eta_dot)
    _, n_hat = nominal.earth_frame(eta, eta_dot)
    return np.linalg.solve(M_e, n_hat - n_e)


def estimate_L(plant, nominal, eta_lo, eta_hi, eta_dot_lo, eta_dot_hi, *, samples: int = L_SAMPLES,
               seed: int = 0, step: float = 1e-6) -> dict:
    """Lipschitz bound L of the uncertainty f over a box of states, from sampled Jacobians.

    At ``samples`` points drawn uniformly (seeded) in the box, the Jacobian of f with
    respect to x = (eta, eta_dot) is taken by central differences (relative step ``step``);
    its induced infinity norm (largest row sum, the regressor being ||x||_inf over all DOFs)
    is the local Lipschitz constant; L is the largest sample. An estimate, not a bound: the
    report says how many samples and where the maximum was.
    """
    rng = np.random.default_rng(seed)
    n = plant.ndof
    lo = np.concatenate([eta_lo, eta_dot_lo])
    hi = np.concatenate([eta_hi, eta_dot_hi])
    best, where = 0.0, None
    for _ in range(samples):
        x = rng.uniform(lo, hi)
        J = np.empty((n, 2 * n))
        for k in range(2 * n):
            dx = step * max(1.0, abs(x[k]))
            xp, xm = x.copy(), x.copy()
            xp[k] += dx
            xm[k] -= dx
            J[:, k] = (uncertainty(plant, nominal, xp[:n], xp[n:])
                       - uncertainty(plant, nominal, xm[:n], xm[n:])) / (2 * dx)
        local = float(np.abs(J).sum(axis=1).max())
        if local > best:
            best, where = local, x
    return {"L": best, "samples": samples, "seed": seed, "argmax": where,
            "method": "max over samples of the inf-norm of central-difference Jacobians "
                      "of f = M_e^-1 (n_e_hat - n_e) over the given box"}


def design_check(params, L: float) -> dict:
    """The L1-norm condition for an L1 controller's parameters (uvms.control.l1.L1Params).

    The filter bandwidth at the smallest input gain of the omega_hat set counts (omega_l k
    for the projection law; omega_c for the piecewise-constant law, whose estimate carries
    the input-gain error as part of sigma). Reports lambda = L ||G||_L1 (certified upper
    bound), the verdict, the smallest bandwidth that satisfies the condition for the worst
    DOF, and the time-delay margin (theta box +-L/2 per component, i.e. |theta|_1 <= L).
    """
    kp, kd = np.asarray(params.Kp), np.asarray(params.Kd)
    lo_w, hi_w = params.omega_bounds
    bandwidth = design_bandwidth(params)
    if params.law == "projection":
        k, omegas = params.k, (lo_w, hi_w)
    else:                       # C/(1 - C) = w_c / s: the loop of omega k = w_c, omega = 1
        k, omegas = params.omega_c, (1.0, 1.0)
    norms = [l1_norm(design_G(float(p), float(d), bandwidth)) for p, d in zip(kp, kd)]
    worst = int(np.argmax([u for _, _, u in norms]))
    lam_up, lam_lo = L * norms[worst][2], L * max(lo for _, lo, _ in norms)
    try:
        w_min = min_bandwidth(lambda w: design_G(float(kp[worst]), float(kd[worst]), w), L)
    except ValueError:
        w_min = math.inf
    tdm = time_delay_margin(float(kp[worst]), float(kd[worst]), k, 0.5 * L, omegas)
    return {"lambda": lam_up, "lambda_lower": lam_lo, "holds": lam_up < 1.0,
            "bandwidth": bandwidth, "min_bandwidth": w_min, "margin": 1.0 - lam_up,
            "time_delay_margin": tdm, "worst_dof": worst, "L": L}


#: margins added around the reference's range to make the state box of a scenario (assumed:
#: tracking errors of the order seen in the closed-loop runs): position m, angles rad,
#: joints rad; linear velocity m/s, angular and joint rates rad/s
BOX_MARGIN = {"position": 1.0, "angle": 0.2, "joint": 0.2, "velocity": 0.2, "rate": 0.2}


def _our_plant(scenario):
    """The scenario's plant spec; ValueError for a plant of the user's."""
    spec = scenario.instance("plant")
    if not spec.ours:
        raise ValueError(f"scenario {scenario.name!r} has a plant of the user's "
                         f"([units.plant]); l1-check needs our plant (its true model is "
                         "what the condition is checked against)")
    return spec


def scenario_box(scenario, dt: float = 0.1):
    """(eta_lo, eta_hi, eta_dot_lo, eta_dot_hi): the range of the scenario's reference over
    its duration (sampled every ``dt``) and the plant's initial state, widened by
    ``BOX_MARGIN``."""
    from uvms.components import Plant, Reference
    from uvms.reference import evaluate
    ref = Reference(scenario.preset)
    ref.set_parameters(scenario.instance("reference").parameters)
    ref.initialize(0.0)                 # its checked parameters: ref.params
    o = ref.outputs
    pts, vel = [], []
    for t in np.arange(0.0, scenario.duration + 0.5 * dt, dt):
        evaluate(ref.params, float(t), o["eta_d"], o["eta_d_dot"], o["eta_d_ddot"])
        pts.append(o["eta_d"].copy())
        vel.append(o["eta_d_dot"].copy())
    plant = Plant(scenario.preset)
    plant.set_parameters(_our_plant(scenario).parameters)
    pts.append(np.asarray(plant.parameters["eta0"], dtype=float))
    pts, vel = np.array(pts), np.array(vel)
    n = pts.shape[1]
    m_eta = np.r_[[BOX_MARGIN["position"]] * 3, [BOX_MARGIN["angle"]] * 3,
                  [BOX_MARGIN["joint"]] * (n - 6)]
    m_vel = np.r_[[BOX_MARGIN["velocity"]] * 3, [BOX_MARGIN["rate"]] * (n - 3)]
    return (pts.min(0) - m_eta, pts.max(0) + m_eta, vel.min(0) - m_vel, vel.max(0) + m_vel)


def scenario_l1_params(scenario):
    """The L1Params the scenario's controller (component or FMU) would use."""
    from uvms.components import ControllerL1
    if scenario.controller_law != "l1":
        raise ValueError(f"scenario {scenario.name!r} has controller.type = "
                         f"{scenario.controller_law!r}; l1-check needs 'l1'")
    ctrl = ControllerL1(scenario.preset)
    ctrl.set_parameters(scenario.instance("controller").parameters)
    ctrl.initialize(0.0)
    return ctrl.law_params


def scenario_models(scenario):
    """(true, nominal): the core models of the scenario's plant and of its controller, each
    built by its component from the scenario's resolved parameters, exactly as a run builds
    them (the plant's current input included)."""
    from uvms.components import COMPONENTS
    spec = _our_plant(scenario)
    plant = COMPONENTS[spec.kind](scenario.preset)
    plant.set_parameters(spec.parameters)
    for name, value in spec.inputs.items():
        plant.inputs[name][:] = value
    plant.initialize(0.0)
    plant.model.set_current(plant.inputs["current"])
    return plant.model, scenario_l1_params(scenario).model


def _scenario_L(scenario, samples: int, seed: int):
    """(L1Params, the L estimate, the box) of a scenario's L1 controller."""
    plant, nominal = scenario_models(scenario)
    box = scenario_box(scenario)
    return (scenario_l1_params(scenario),
            estimate_L(plant, nominal, *box, samples=samples, seed=seed), box)


def design_bandwidth(params) -> float:
    """The filter bandwidth that counts for the condition (see design_check)."""
    return (params.omega_bounds[0] * params.k if params.law == "projection"
            else params.omega_c)


def scenario_lambda(scenario, *, samples: int = 50, seed: int = 0) -> dict:
    """lambda = L ||G||_L1 of a scenario's L1 design alone (no bandwidth search, no margin:
    about 0.5 s), for a run's metrics."""
    params, est, _ = _scenario_L(scenario, samples, seed)
    lam, lam_lower = condition(params.Kp, params.Kd, design_bandwidth(params), est["L"])
    return {"lambda": lam, "lambda_lower": lam_lower, "holds": lam < 1.0, "L": est["L"],
            "L_samples": samples, "bandwidth": design_bandwidth(params)}


def design_metrics(scenario) -> dict | None:
    """What a run's metrics.json carries for an L1 scenario (``runner.run(l1_design=...)``):
    ``scenario_lambda``, or ``lambda = None`` with the reason when it cannot be computed (a
    metric must not lose the run). None for another controller."""
    if scenario.controller_law != "l1":
        return None
    try:
        return scenario_lambda(scenario)
    except Exception as exc:  # noqa: BLE001 - reported in the metrics, the run goes on
        return {"lambda": None, "lambda_error": str(exc)}


def scenario_check(scenario, *, samples: int = L_SAMPLES, seed: int = 0) -> dict:
    """The L1-norm condition of a scenario's L1 controller: L estimated from the scenario's
    true (plant) and nominal (controller) models over ``scenario_box``, then
    ``design_check``. Raises ValueError for a scenario without an L1 controller."""
    params, est, box = _scenario_L(scenario, samples, seed)
    out = design_check(params, est["L"])
    out.update(scenario=scenario.name, law=params.law, samples=samples, seed=seed,
               L_method=est["method"], box={"eta_lo": box[0].tolist(),
                                             "eta_hi": box[1].tolist(),
                                             "eta_dot_lo": box[2].tolist(),
                                             "eta_dot_hi": box[3].tolist()},
               box_margin=BOX_MARGIN, loop_delay=scenario_delay(scenario))
    return out


def scenario_delay(scenario) -> dict:
    """The scenario's transport delays (its [delay] section, orchestrator.scenario) and
    the controller's hold, s: ``sensor`` + ``actuator`` = ``transport``; ``hold`` = Ts/2,
    the zero-order hold's equivalent delay (the command computed at a sample is held over
    Ts), which the continuous-time margin does not count either."""
    step = scenario.step
    steps = {i.kind: int(i.parameters["steps"]) for i in scenario.instances
             if i.kind.startswith("delay_")}
    sensor = steps.get("delay_sensor", 0) * step
    actuator = steps.get("delay_actuator", 0) * step
    Ts = float(scenario.instance("controller").parameters["Ts"])
    return {"sensor": sensor, "actuator": actuator, "transport": sensor + actuator,
            "hold": 0.5 * Ts}


def lambda_curve(params, L: float, bandwidths, rtol: float = 1e-3) -> np.ndarray:
    """lambda(w) = L max_i ||G_i||_L1 (certified upper bound, relative gap ``rtol``: enough
    for a figure) for each filter bandwidth w of ``bandwidths``, over the DOFs of an L1
    design (each distinct gain pair once)."""
    pairs = sorted({(float(p), float(d)) for p, d in zip(params.Kp, params.Kd)})
    return np.array([L * max(l1_norm(design_G(p, d, float(w)), rtol=rtol)[2]
                             for p, d in pairs) for w in bandwidths])


def lambda_figure(reports: list[dict], curves: list[np.ndarray], bandwidths):
    """lambda against filter bandwidth for several checked designs: the matplotlib figure
    (the analysis draws, it never writes: ``orchestrator.plots.write_figure`` writes it by
    the one writing rule, as ``l1-check --figure`` does)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    styles = ("-", "--", "-.", ":")        # designs with equal curves stay visible
    for k, (r, lam) in enumerate(zip(reports, curves)):
        line, = ax.loglog(bandwidths, lam, lw=1.5, ls=styles[k % len(styles)],
                          label=f"{r['scenario']} ($L$ = {r['L']:.3g} 1/s)")
        ax.plot([r["bandwidth"]], [r["lambda"]], "o", color=line.get_color())
    ax.axhline(1.0, color="k", ls="--", lw=1, label=r"$\lambda = 1$ (the condition's limit)")
    ax.set_xlabel(r"filter bandwidth (rad/s): $\omega_c$ (pwc) or $\omega_l k$ (projection)")
    ax.set_ylabel(r"$\lambda = L\,\|G\|_{\mathcal{L}_1}$ (upper bound)")
    ax.set_title(r"L1-norm condition: $\lambda < 1$ needed (dots: the designs)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    return fig


def report_json(r: dict) -> str:
    """A check's report (scenario_check) as JSON: arrays as lists, inf/nan as strings."""
    import json

    def plain(v):
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if hasattr(v, "tolist"):
            return v.tolist()
        if isinstance(v, float) and not math.isfinite(v):
            return str(v)
        return v
    return json.dumps(plain(r), indent=2)


def report_text(r: dict) -> str:
    """A check's report (scenario_check) for a reader: the verdict, L and where it comes
    from, the bandwidth the condition needs, the time-delay margin."""
    verdict = "HOLDS" if r["holds"] else "FAILS"
    cmp_ = "<" if r["holds"] else ">="
    which = ("omega_c of the piecewise-constant law" if r["law"] == "pwc"
             else "omega_lower k of the projection law")
    w_min = r["min_bandwidth"]
    return "\n".join([
        f"L1-norm condition for {r['scenario']}: {verdict}: lambda = L ||G||_L1 = "
        f"{r['lambda']:.4g} {cmp_} 1 (margin 1 - lambda = {r['margin']:.3g})",
        f"  L = {r['L']:.4g}: the largest of {r['samples']} sampled Jacobians of the "
        "model mismatch over the reference's state range widened by "
        + ", ".join(f"{k} {v:g}" for k, v in r["box_margin"].items()),
        f"  filter bandwidth {r['bandwidth']:.4g} rad/s ({which}); the condition needs "
        + (f">= {w_min:.4g} rad/s" if math.isfinite(w_min) else "more than any bandwidth "
           "(the reference system cannot dominate L)")
        + f" (worst DOF {r['worst_dof'] + 1})",
        f"  time-delay margin {1e3 * r['time_delay_margin']:.4g} ms" + _delay_text(r),
    ])


def _delay_text(r: dict) -> str:
    """The scenario's loop delay beside the margin (nothing for a report without it)."""
    d = r.get("loop_delay")
    if d is None:
        return ""
    total = d["transport"] + d["hold"]
    side = "below" if total < r["time_delay_margin"] else "at or above"
    return (f"; the scenario's loop delay {1e3 * total:.4g} ms is {side} it (transport "
            f"{1e3 * d['sensor']:.4g} ms sensor + {1e3 * d['actuator']:.4g} ms actuator, "
            f"+ Ts/2 = {1e3 * d['hold']:.4g} ms of the sample-and-hold)")
