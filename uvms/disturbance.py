"""Seeded, reproducible disturbance on the generalised forces (docs/fmus.md, "Disturbance").

``d_i(t) = gain_i (mu + sigma_d w_i(t))``, with, by ``mode`` (code: name, MODES):
  0 off (default, ``DEFAULT_MODE``): d = 0, whatever the other parameters say;
  1 filtered (the project's model of the thesis's disturbance, the one the thesis
    scenarios use for §6.4's: docs/thesis.md): w_i is Gaussian white noise sampled at
    ``sample_rate`` (100 Hz) through a 2nd-order Butterworth low-pass at ``cutoff``
    (0.1 Hz), rescaled to unit variance. The filter starts in its stationary distribution,
    so the variance is the same from t = 0 on;
  2 held (the thesis's text taken literally, docs/thesis.md):
    w_i is a standard Gaussian sample held for ``hold_time`` (10 s);
  3 constant (thesis chapter 7): d_i = gain_i mu.
Samples live on a fixed grid (k = floor(t * sample_rate)) and are drawn from one seeded
PCG64 stream in grid order, held between grid points: the same seed gives the same d(t)
whatever the communication step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._jit import njit
from .checks import ParameterError, check_code, check_scalar, fields_from_mapping
from .parameter_table import param

#: the mode's names, in code order (mode = 1 is filtered)
MODES = ("off", "filtered", "held", "constant")
#: The default mode, off, for every host (an FMU's start value, a scenario's default): a
#: disturbance is a condition of the experiment, not a property of the vehicle. The
#: thesis's values (mean 1, variance 0.3 on every channel: docs/thesis.md), switched on
#: by default, put 1 N m on MARES's roll, whose restoring moment is about 1.4 N m/rad
#: (I_x = 0.16 kg m2): FBL capsizes it (attitude error RMS 1.8 rad after 60 s, issue 27).
#: The other parameters keep the thesis's values for when a mode is chosen; with mode off
#: they (seed and gain too) change nothing.
DEFAULT_MODE = MODES.index("off")
#: largest sample_rate / cutoff: the stationary-covariance solve's condition number grows as
#: (sample_rate / cutoff)^3 (3e10 at 1e4); beyond, the unit-variance scaling loses digits
#: (0.3 % at 1e5, a factor 100 off at 1e7, "Singular matrix" at 1e10). The default is 1e3.
MAX_RATE_RATIO = 1e4
#: most noise samples drawn per communication step (sample_rate * h in mode 1, h /
#: hold_time in mode 2): each is a Python-level draw (~2 us), and samples between two
#: communication points are never seen, so more only cost time
MAX_SAMPLES_PER_STEP = 1000

# ---- the compiled sample (uvms.steps' disturbance_step and DisturbanceGenerator run it) --
# enumeration codes the kernels compare with
_OFF, _FILTERED, _HELD, _CONSTANT = (float(MODES.index(m)) for m in
                                     ("off", "filtered", "held", "constant"))
# params layout (Disturbance._kernel_arrays): mode, mean, sigma, rate, grid_eps, then the
# filter (A row-major (4), B (2), C (2), D) and the per-channel gain (N)
D_MODE, D_MEAN, D_SIGMA, D_RATE, D_EPS, D_A, D_B, D_C, D_D, D_GAIN = 0, 1, 2, 3, 4, 5, 9, 11, 13, 14
# state layout: the current sample index k, the next unread row of ``noise``, the rows
# in it, then w (N) and the filter state x (2 N, row-major (2, N))
S_K, S_ROW, S_ROWS, S_W = 0, 1, 2, 3


@njit
def disturbance_advance(p, state, noise, k):
    """Advance the sample index towards k, consuming one row of pre-drawn unit normals
    per sample and stopping at the last row drawn (the callers check there are enough:
    the compiled step defers, the generator refills; tests/oracles.py has the array
    form)."""
    N = (state.shape[0] - S_W) // 3
    w, x = state[S_W:S_W + N], state[S_W + N:S_W + 3 * N]
    mode = p[D_MODE]
    A00, A01, A10, A11 = p[D_A], p[D_A + 1], p[D_A + 2], p[D_A + 3]
    B0, B1, C0, C1, D = p[D_B], p[D_B + 1], p[D_C], p[D_C + 1], p[D_D]
    row = int(state[S_ROW])
    while state[S_K] < k and row < state[S_ROWS]:      # never past the rows drawn
        state[S_K] += 1.0
        e = noise[row * N:(row + 1) * N]
        row += 1
        if mode == _FILTERED:
            for i in range(N):
                x0, x1 = x[i], x[N + i]
                w[i] = (C0 * x0 + C1 * x1) + D * e[i]
                x[i] = (A00 * x0 + A01 * x1) + B0 * e[i]
                x[N + i] = (A10 * x0 + A11 * x1) + B1 * e[i]
        else:
            for i in range(N):
                w[i] = e[i]
    state[S_ROW] = row


@njit
def disturbance_value(p, state, out):
    N = out.shape[0]
    mode = p[D_MODE]
    if mode == _OFF:
        for i in range(N):
            out[i] = 0.0
    elif mode == _CONSTANT:
        for i in range(N):
            out[i] = p[D_GAIN + i] * p[D_MEAN]
    else:
        for i in range(N):
            out[i] = p[D_GAIN + i] * (p[D_MEAN] + p[D_SIGMA] * state[S_W + i])
#: largest seed: an FMI 2.0 Integer is a 32-bit signed int
MAX_SEED = 2**31 - 1
_GRID_EPS = 1e-6   # fraction of a sample: t within 1e-8 s of a grid point counts as on it


@dataclass(frozen=True)
class DisturbanceParams:
    mode: int = param("disturbance mode (off: none, the other parameters unused; "
                      "filtered: the model the thesis scenarios use; held: the "
                      "thesis's text taken literally; constant: thesis ch. 7)",
                      default=DEFAULT_MODE, integer=True, choices=MODES)
    mean: float = param("mean mu (N on forces, N m on moments and joints)", "N", default=1.0)
    variance: float = param("variance sigma_d^2 (N^2 or (N m)^2, >= 0)", default=0.3)
    cutoff: float = param(f"Butterworth low-pass cut-off (sample_rate / {MAX_RATE_RATIO:g} "
                          "<= cutoff < sample_rate / 2)", "Hz", default=0.1)
    sample_rate: float = param(f"white-noise sample rate (> 0, at most "
                               f"{MAX_SAMPLES_PER_STEP} samples per step)", "Hz",
                               default=100.0)
    hold_time: float = param(f"hold time of a sample in mode held (> 0, at least step / "
                             f"{MAX_SAMPLES_PER_STEP})", "s", default=10.0)
    seed: int = param(f"seed of the PCG64 random stream (0 to {MAX_SEED})", default=0,
                      integer=True)
    gain: tuple = param("per-channel gain (1 on, 0 off)", default=(), size="N", value=1.0)

    def __post_init__(self):
        check_code("mode", self.mode, MODES)
        check_scalar("mean", self.mean)
        check_scalar("variance", self.variance, nonnegative=True)
        check_scalar("sample_rate", self.sample_rate, positive=True)
        check_scalar("hold_time", self.hold_time, positive=True)
        fc = check_scalar("cutoff", self.cutoff, positive=True)
        if not fc < 0.5 * self.sample_rate:
            raise ParameterError("cutoff", fc, "Hz is not allowed: it must be below half the "
                                 f"sample rate ({0.5 * self.sample_rate} Hz)")
        if not fc * MAX_RATE_RATIO >= self.sample_rate:
            raise ValueError(f"parameters sample_rate = {self.sample_rate!r} Hz and cutoff = "
                             f"{fc!r} Hz are not allowed: sample_rate / cutoff <= "
                             f"{MAX_RATE_RATIO:g} is required (sample_rate <= "
                             f"{fc * MAX_RATE_RATIO:g} Hz or cutoff >= "
                             f"{self.sample_rate / MAX_RATE_RATIO:g} Hz: beyond, the filter's "
                             "variance cannot be computed accurately)")
        if int(self.seed) != self.seed or not 0 <= self.seed <= MAX_SEED:
            raise ParameterError("seed", self.seed, "is not allowed: a whole number from 0 "
                                 f"to {MAX_SEED} (32-bit) is required")
        if not np.all(np.isfinite(np.asarray(self.gain, dtype=float))):
            raise ParameterError("gain", list(self.gain), "has non-finite entries")

    def check_step(self, h: float) -> None:
        """Raise ValueError if the communication step ``h`` (s) would draw more than
        MAX_SAMPLES_PER_STEP noise samples per step in the current mode."""
        name, rate, unit = (("sample_rate", self.sample_rate, "Hz") if self.mode == 1 else
                            ("hold_time", 1.0 / self.hold_time, "s") if self.mode == 2 else
                            (None, 0.0, ""))
        if name and not rate * h <= MAX_SAMPLES_PER_STEP:
            limit = (MAX_SAMPLES_PER_STEP / h if name == "sample_rate"
                     else h / MAX_SAMPLES_PER_STEP)
            raise ValueError(f"parameter {name} = {getattr(self, name)!r} {unit} is not "
                             f"allowed with the communication step h = {h!r} s: at most "
                             f"{MAX_SAMPLES_PER_STEP} noise samples per step ({name} "
                             f"{'<=' if name == 'sample_rate' else '>='} {limit:g} {unit})")

    @classmethod
    def from_mapping(cls, values: dict, ndof: int) -> "DisturbanceParams":
        return fields_from_mapping(cls, values, vectors={"gain": ndof},
                                   integers={"mode", "seed"})


def butterworth2_state_space(cutoff: float, sample_rate: float):
    """2nd-order Butterworth low-pass by the bilinear transform (cut-off pre-warped), as a
    state-space filter x' = A x + B e, y = C x + D e (transposed direct form II).

    ``K = tan(pi fc / fs)``, ``b = K^2 [1, 2, 1] / n``, ``a = [1, 2 (K^2 - 1) / n,
    (1 - sqrt2 K + K^2) / n]`` with ``n = 1 + sqrt2 K + K^2`` (the same filter as
    ``scipy.signal.butter(2, fc, fs=fs)``; checked in the tests).
    """
    K = math.tan(math.pi * cutoff / sample_rate)
    n = 1.0 + math.sqrt(2.0) * K + K * K
    b0 = K * K / n
    b1, b2 = 2.0 * b0, b0
    a1 = 2.0 * (K * K - 1.0) / n
    a2 = (1.0 - math.sqrt(2.0) * K + K * K) / n
    A = np.array([[-a1, 1.0], [-a2, 0.0]])
    B = np.array([b1 - a1 * b0, b2 - a2 * b0])
    C = np.array([1.0, 0.0])
    return A, B, C, b0


def stationary_covariance(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """P = A P A^T + B B^T for unit white input (A stable): a 4x4 linear solve."""
    n = A.shape[0]
    vecP = np.linalg.solve(np.eye(n * n) - np.kron(A, A), np.outer(B, B).ravel())
    P = vecP.reshape(n, n)
    return 0.5 * (P + P.T)


#: rows of unit normals drawn ahead (one row per noise sample): more than the most
#: samples one step may take (MAX_SAMPLES_PER_STEP), so a compiled step never needs more
#: than one refill; a refill (Python) comes every NOISE_ROWS samples (~20 s at 100 Hz)
NOISE_ROWS = 2 * MAX_SAMPLES_PER_STEP


class DisturbanceGenerator:
    """Evaluates d(t) for non-decreasing t; state save/restore via get_state/set_state.

    Everything that evolves is in fixed arrays the compiled step (uvms.steps) shares:
    ``state`` (sample index, next unread noise row, rows drawn, w, filter state x) and
    ``noise`` (unit normals drawn ahead from the seeded PCG64 stream, one row of N per
    sample: the same numbers, in the same order, as one draw per sample); ``packed``
    holds the parameters. The sample arithmetic is uvms.steps' (``disturbance_advance``)
    on both paths; tests/oracles.py has its readable array form (the tests compare)."""

    def __init__(self, params: DisturbanceParams, ndof: int):
        self.p = params
        self.n = ndof
        self.gain = np.asarray(params.gain, dtype=float)
        self.sigma = math.sqrt(params.variance)
        self.rng = np.random.Generator(np.random.PCG64(params.seed))
        self.state = np.zeros(S_W + 3 * ndof)
        self.state[S_K] = -1.0          # index of the current sample (-1: none yet)
        self.noise = np.zeros(NOISE_ROWS * ndof)
        A, B, C, D = np.zeros((2, 2)), np.zeros(2), np.zeros(2), 0.0     # no filter
        if params.mode == 1:
            A, B, C, D = butterworth2_state_space(params.cutoff, params.sample_rate)
            P = stationary_covariance(A, B)
            var = float(C @ P @ C + D * D)
            C, D = C / math.sqrt(var), D / math.sqrt(var)
            L = np.linalg.cholesky(P)
            self.x[:] = L @ self.rng.standard_normal((2, ndof))   # (2, N), stationary
        rate = (params.sample_rate if params.mode == 1 else
                1.0 / params.hold_time if params.mode == 2 else 0.0)
        self.packed = np.concatenate([[params.mode, params.mean, self.sigma, rate, _GRID_EPS],
                                      np.ravel(A), B, C, [D], self.gain])

    @property
    def k(self) -> int:
        return int(self.state[S_K])

    @property
    def w(self) -> np.ndarray:
        """Unit-variance noise of the current sample (N,)."""
        return self.state[S_W:S_W + self.n]

    @property
    def x(self) -> np.ndarray:
        """The filter state (2, N) (mode filtered)."""
        n = self.n
        return self.state[S_W + n:S_W + 3 * n].reshape(2, n)

    def _refill(self) -> None:
        """Keep the unread rows, draw the rest of the buffer."""
        n = self.n
        row, rows = int(self.state[S_ROW]), int(self.state[S_ROWS])
        left = rows - row
        self.noise[:left * n] = self.noise[row * n:rows * n]
        self.noise[left * n:] = self.rng.standard_normal((NOISE_ROWS - left) * n)
        self.state[S_ROW], self.state[S_ROWS] = 0.0, NOISE_ROWS

    def _advance_to(self, k: int) -> None:
        """To sample k, refilling as often as the gap needs (a late start time or a jump
        forward can span more samples than the rows drawn ahead)."""
        while True:
            left = int(self.state[S_ROWS] - self.state[S_ROW])
            if k - self.k <= left:
                disturbance_advance(self.packed, self.state, self.noise, k)
                return
            disturbance_advance(self.packed, self.state, self.noise, self.k + left)
            self._refill()

    def value(self, t: float, out: np.ndarray) -> None:
        """Write d(t) into ``out`` (N,)."""
        p = self.p
        if p.mode in (1, 2):
            rate = p.sample_rate if p.mode == 1 else 1.0 / p.hold_time
            k = math.floor(t * rate + _GRID_EPS)
            if k < self.k:
                raise ValueError(f"disturbance asked for t = {t!r} s, before its current "
                                 "sample (time only moves forward; restore a saved state to "
                                 "go back)")
            if k > self.k:
                self._advance_to(k)
        disturbance_value(self.packed, self.state, out)

    def get_state(self):
        return {"state": self.state.copy(), "noise": self.noise.copy(),
                "rng": self.rng.bit_generator.state}

    def set_state(self, s) -> None:
        self.state[:] = s["state"]                  # in place: the compiled step's arrays
        self.noise[:] = s["noise"]
        self.rng.bit_generator.state = s["rng"]
