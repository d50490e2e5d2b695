"""Bad input raises ValueError naming the argument, the value and what is allowed; the Euler
singularity raises AttitudeSingularityError. No silent wrong numbers."""

import math
import subprocess
import sys

import numpy as np
import pytest

from uvms import AttitudeSingularityError, Model
from uvms.physical import Environment, Link, Scaling

m9 = Model.from_preset("jason_puma")
Z9 = np.zeros(9)


@pytest.mark.parametrize("call, match", [
    (lambda: m9.forward_dynamics(np.zeros(6), Z9, Z9), r"eta has shape \(6,\); shape \(9,\)"),
    (lambda: m9.forward_dynamics(Z9, np.zeros((9, 1)), Z9), r"zeta has shape \(9, 1\)"),
    (lambda: m9.forward_dynamics(Z9, Z9, "abc"), r"tau = 'abc' is not numeric"),
    (lambda: m9.forward_dynamics(Z9, Z9, Z9, np.zeros(3)), r"tau_ext has shape \(3,\)"),
    (lambda: m9.mass_matrix([0.0] * 8), r"eta has shape \(8,\)"),
    (lambda: m9.forward_dynamics(Z9, Z9, Z9, out=np.zeros(8)), r"out .* shape \(9,\)"),
    (lambda: m9.forward_dynamics(Z9, Z9, Z9, out=np.zeros(9, np.float32)), r"out .*float64"),
])
def test_wrong_shapes_and_types(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_any_float_vector_gives_the_fast_path_result():
    """Lists, read-only, strided and integer vectors take the checked path of
    forward_dynamics (the fast one is compiled for contiguous float64 only): same numbers."""
    eta = np.linspace(-0.5, 0.5, 9)
    ref = m9.forward_dynamics(eta, Z9 + 0.1, Z9 + 1.0)
    ro = eta.copy()
    ro.setflags(write=False)
    strided = np.repeat(eta, 2)[::2]
    for e in (list(eta), ro, strided):
        np.testing.assert_array_equal(m9.forward_dynamics(e, Z9 + 0.1, Z9 + 1.0), ref)
    np.testing.assert_array_equal(m9.forward_dynamics(Z9, Z9, np.ones(9, dtype=int)),
                                  m9.forward_dynamics(Z9, Z9, Z9 + 1.0))


@pytest.mark.parametrize("arg", ["eta", "zeta", "tau", "tau_ext"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_inputs_are_named(arg, bad):
    args = {"eta": Z9.copy(), "zeta": Z9.copy(), "tau": Z9.copy(), "tau_ext": Z9.copy()}
    args[arg][4] = bad
    with pytest.raises(ValueError, match=rf"{arg} has non-finite entries at index \[4\]"):
        m9.forward_dynamics(**args)


@pytest.mark.parametrize("method", ["mass_matrix", "bias", "kinematics", "energy", "drag",
                                    "earth_frame", "body_frames"])
def test_non_finite_eta_every_method(method):
    eta = Z9.copy()
    eta[7] = math.nan
    args = (eta,) if method in ("mass_matrix", "body_frames") else (eta, Z9)
    with pytest.raises(ValueError, match=r"eta.* non-finite"):
        getattr(m9, method)(*args)


@pytest.mark.parametrize("kwargs, match", [
    ({"rho": -1.0}, r"rho = -1.0 is not allowed: it must be >= 0"),
    ({"rho": math.nan}, r"rho = nan is not finite"),
    ({"g": -9.81}, r"g = -9.81 is not allowed"),
    ({"current": (0.0, 1.0)}, r"current has shape \(2,\); shape \(3,\)"),
    ({"drag": "yes"}, r"drag = 'yes' is not allowed: it must be True or False"),
    ({"mass_scale": 0.0}, r"mass_scale = 0.0 is not allowed: it must be > 0"),
    ({"mass_scale": -1.0}, r"mass_scale = -1.0 is not allowed: it must be > 0"),
    ({"rho_scale": 0.0}, r"rho_scale = 0.0 is not allowed: it must be > 0"),
    ({"drag_scale": -0.5}, r"drag_scale = -0.5 is not allowed: it must be >= 0"),
])
def test_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Model.from_preset("mares", **kwargs)


def test_unknown_preset_lists_allowed():
    with pytest.raises(ValueError, match=r"preset = 'remus' is unknown; allowed: "
                                         r"\['jason_puma', 'mares'\]"):
        Model.from_preset("remus")


def test_bad_link_mass_and_inertia():
    good = dict(d=0.0, a=0.0, alpha=0.0, mass=1.0, com=(0, 0, 0), inertia=np.eye(3),
                cyl_axis=(0, 0, 1), cyl_length=0.5, cyl_radius=0.05, buoyancy_ratio=0.99,
                C_D=1.1, C_a=1.0)
    Link(**good)
    with pytest.raises(ValueError, match=r"link.mass = -2.0 is not allowed: it must be > 0"):
        Link(**{**good, "mass": -2.0})
    with pytest.raises(ValueError, match=r"link.inertia has eigenvalues .* positive definite"):
        Link(**{**good, "inertia": np.diag([1.0, -1.0, 1.0])})
    with pytest.raises(ValueError, match=r"link.cyl_axis = .* is not a unit vector"):
        Link(**{**good, "cyl_axis": (0, 0, 2)})


@pytest.mark.parametrize("h", [0.0, -1e-3, math.nan, math.inf])
def test_bad_step_size(h):
    with pytest.raises(ValueError, match=r"h = .* the step size must be a finite real > 0"):
        m9.step(Z9, Z9, Z9, h)


def test_bad_nsteps():
    with pytest.raises(ValueError, match=r"nsteps = 0 is not allowed"):
        m9.step(Z9, Z9, Z9, 1e-3, nsteps=0)


@pytest.mark.parametrize("theta", [math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-3])
def test_attitude_singularity(theta):
    eta = Z9.copy()
    eta[4] = theta
    for call in (lambda: m9.kinematics(eta, Z9), lambda: m9.earth_frame(eta, Z9),
                 lambda: m9.step(eta, Z9, Z9, 1e-3)):
        with pytest.raises(AttitudeSingularityError, match=r"theta = .* Euler-angle singularity"):
            call()
    # an AttitudeSingularityError is a ValueError: generic handlers catch it too
    assert issubclass(AttitudeSingularityError, ValueError)


def test_integration_into_singularity_is_refused():
    """A pitch rate that drives theta through 90 deg stops with the dedicated error."""
    m = Model.from_preset("mares", drag=False)
    eta = np.zeros(6)
    eta[4] = 1.4
    zeta = np.array([0, 0, 0, 0, 5.0, 0])
    with pytest.raises(AttitudeSingularityError):
        m.step(eta, zeta, np.zeros(6), 1e-3, nsteps=1000)


def test_divergence_is_reported_not_returned():
    m = Model.from_preset("mares")
    with pytest.raises(FloatingPointError, match=r"not finite"):
        m.step(np.zeros(6), np.zeros(6), np.full(6, 1e300), 1.0, nsteps=50)


def test_environment_and_scaling_validate_directly():
    with pytest.raises(ValueError, match=r"rho = -3 is not allowed"):
        Environment(rho=-3)
    with pytest.raises(ValueError, match=r"mass_scale = 'x' is not a number"):
        Scaling(mass="x")


def test_core_has_no_fmi_or_control_imports():
    """The core imports numpy/scipy/numba only: no FMI, fmpy, pythonfmu, libcosim or
    python-control (checked in a fresh interpreter, and in the source text)."""
    code = ("import sys, uvms, uvms.model, uvms.dynamics, uvms.hydro, uvms.presets;"
            "bad = [m for m in sys.modules if m.split('.')[0] in "
            "('fmpy', 'pythonfmu', 'libcosimpy', 'control', 'dask', 'distributed')];"
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    import pathlib
    import re
    core = pathlib.Path(__file__).resolve().parents[2] / "uvms"
    pattern = re.compile(r"^\s*(from|import)\s+(fmpy|pythonfmu|libcosimpy|control)\b", re.M)
    offenders = [p.name for p in core.rglob("*.py") if pattern.search(p.read_text())]
    assert offenders == []
