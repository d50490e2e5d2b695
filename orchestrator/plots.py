"""Figures of a run (PNG, matplotlib's non-interactive Agg backend).

* ``path.png``: 3-D path vs reference (NED: x north, y east, z down; the z axis is
  inverted so that depth increases downward);
* ``errors.png``: e = eta - eta_d per DOF (angles wrapped), grouped by unit;
* ``commands.png``: tau per input channel with the saturation limits +-tau_max;
* ``l1_estimates.png`` (L1 only): omega_hat, theta_hat, sigma_hat and ||x_tilde||_inf.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uvms.conventions import wrap_angle

_DOF = ["x", "y", "z", "phi", "theta", "psi"]


def _dof_names(n: int) -> list[str]:
    return _DOF[:min(n, 6)] + [f"q{i + 1}" for i in range(n - 6)]


#: the figure file formats every command offers (``--format``); the first is the default
FORMATS = ("png", "pdf", "svg")
DEFAULT_FORMAT = FORMATS[0]


def save(fig, path: Path, fmt: str = DEFAULT_FORMAT) -> str:
    """Write ``fig`` atomically as ``path`` with the suffix of ``fmt`` (one of FORMATS) and
    close it; returns the file name written. Every figure of the project is saved here."""
    import matplotlib.pyplot as plt

    from .results import atomic_write
    if fmt not in FORMATS:
        raise ValueError(f"figure format {fmt!r} is not allowed; allowed: {', '.join(FORMATS)}")
    path = Path(path).with_suffix("." + fmt)
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=150, format=fmt,
                                                   bbox_inches="tight"))
    finally:
        plt.close(fig)
    return path.name


def _save(fig, path: Path) -> None:
    save(fig, path)


def figures(out: Path, data: np.ndarray, signals: dict, tau_max, title: str) -> list[str]:
    """Write the figures of a run into ``out``; returns the file names written."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    if len(data) < 2:
        return written
    t = data[:, 0]
    eta, eta_d = data[:, signals["eta"]], data[:, signals["eta_d"]]
    n = eta.shape[1]
    names = _dof_names(n)

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(eta_d[:, 0], eta_d[:, 1], eta_d[:, 2], "k--", lw=1, label="reference")
    ax.plot(eta[:, 0], eta[:, 1], eta[:, 2], "C0", lw=1.5, label="vehicle")
    ax.set_xlabel("x north (m)")
    ax.set_ylabel("y east (m)")
    ax.set_zlabel("z down (m)")
    ax.invert_zaxis()
    ax.legend()
    ax.set_title(title)
    _save(fig, out / "path.png")
    plt.close(fig)
    written.append("path.png")

    e = eta - eta_d
    e[:, 3:] = wrap_angle(e[:, 3:])
    groups = [("position error (m)", range(0, 3)), ("attitude error (rad)", range(3, 6))]
    if n > 6:
        groups.append(("joint error (rad)", range(6, n)))
    fig, axes = plt.subplots(len(groups), 1, figsize=(8, 2.4 * len(groups)), sharex=True)
    for ax, (label, idx) in zip(np.atleast_1d(axes), groups):
        for i in idx:
            ax.plot(t, e[:, i], lw=1, label=names[i])
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=3)
    np.atleast_1d(axes)[-1].set_xlabel("t (s)")
    fig.suptitle(f"{title}: tracking errors")
    fig.tight_layout()
    _save(fig, out / "errors.png")
    plt.close(fig)
    written.append("errors.png")

    tau = data[:, signals["tau"]]
    tau_max = np.asarray(tau_max, dtype=float)
    cols = 3
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(10, 2.2 * rows), sharex=True)
    for i, ax in enumerate(np.ravel(axes)):
        if i >= n:
            ax.set_visible(False)
            continue
        ax.plot(t, tau[:, i], lw=0.8)
        ax.axhline(tau_max[i], color="r", ls=":", lw=1)
        ax.axhline(-tau_max[i], color="r", ls=":", lw=1)
        unit = "N" if i < 3 else "N m"
        ax.set_title(f"tau {names[i]} ({unit})", fontsize=9)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{title}: commands (dotted: saturation limits)")
    fig.tight_layout()
    _save(fig, out / "commands.png")
    plt.close(fig)
    written.append("commands.png")

    if "omega_hat" in signals:
        fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
        for ax, (sig, label) in zip(axes, [("omega_hat", "omega_hat"),
                                           ("theta_hat", "theta_hat (1/s2)"),
                                           ("sigma_hat", "sigma_hat"),
                                           ("x_tilde_norm", "||x_tilde||_inf")]):
            v = data[:, signals[sig]]
            for i in range(v.shape[1]):
                ax.plot(t, v[:, i], lw=0.8, label=names[i] if v.shape[1] == n else None)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[0].legend(loc="upper right", fontsize=7, ncol=5)
        axes[-1].set_xlabel("t (s)")
        fig.suptitle(f"{title}: L1 estimates")
        fig.tight_layout()
        _save(fig, out / "l1_estimates.png")
        plt.close(fig)
        written.append("l1_estimates.png")
    return written
