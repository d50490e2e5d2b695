"""Recording a run and writing its folder, every file atomically.

``Recorder`` is the master's observer: after every base step it copies each unit's output
buffer into a preallocated chunk (one row per base step); a full chunk feeds the metrics
(every base step counts) and keeps the rows on the output grid (every ``interval``).

Files of a run folder (each written to a temporary name in the folder, then renamed):
``results.csv`` (``time`` and every output signal, one column per scalar, named as in the
FMUs: ``eta[1]`` .., ``energy``; 12 significant digits), ``results.mat`` (the same at full
precision: ``time`` and one matrix per signal, plus ``columns``), ``metrics.json``,
``run.json`` and the figures.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from uvms.signals import SIGNALS

from .metrics import Metrics

CHUNK = 1024
_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write(path: Path, write) -> None:
    """Call ``write(tmp_path)`` then rename tmp -> path (same folder: atomic on POSIX)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)        # mkstemp makes it private
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_json(path: Path, data: dict) -> None:
    def w(tmp):
        with open(tmp, "w") as fh:
            json.dump(data, fh, indent=2, allow_nan=True)
            fh.write("\n")
    atomic_write(path, w)


def scalar_names(signal: str, n: int) -> list[str]:
    return [signal] if SIGNALS[signal].size == 1 else [f"{signal}[{i + 1}]" for i in range(n)]


class Recorder:
    """Observer of a ``Master``: rows at every base step, kept on the output grid."""

    def __init__(self, master, metrics: Metrics | None = None):
        sc = master.scenario
        self.master = master
        self.units = list(master.units.values())
        self.every = round(sc.output_interval / sc.step)
        self.signals: dict[str, slice] = {}     # signal -> columns
        self.owner: dict[str, str] = {}         # signal -> instance
        self.columns = ["time"]
        self._unit_cols = []
        col = 1
        for u in self.units:
            start = col
            for name in u.output_names:
                sl = u.out_slices[name]
                n = sl.stop - sl.start
                self.signals[name] = slice(col, col + n)
                self.owner[name] = u.name
                self.columns += scalar_names(name, n)
                col += n
            self._unit_cols.append((u, slice(start, col)))
        self.ncols = col
        self.chunk = np.empty((CHUNK, col))
        self.chunk_m = np.empty(CHUNK, dtype=np.int64)
        self.fill = 0
        self.kept: list[np.ndarray] = []
        self.metrics = metrics
        self.last_m = -1
        self.last_row = None

    def __call__(self, m: int) -> None:
        row = self.chunk[self.fill]
        row[0] = self.master.time(m)
        for u, sl in self._unit_cols:
            row[sl] = u.outputs
        self.chunk_m[self.fill] = m
        self.fill += 1
        self.last_m = m
        if self.fill == CHUNK:
            self.flush()

    def flush(self) -> None:
        k = self.fill
        if not k:
            return
        rows, ms = self.chunk[:k], self.chunk_m[:k]
        if self.metrics is not None:
            sample = ms > 0
            if np.any(sample):
                self.metrics.update(*self._metric_columns(rows[sample]))
        keep = (ms % self.every == 0)
        if np.any(keep):
            self.kept.append(rows[keep].copy())
        self.last_row = None if keep[-1] else rows[-1].copy()
        self.fill = 0

    def _metric_columns(self, rows):
        s = self.signals
        x = rows[:, s["x_tilde_norm"]] if "x_tilde_norm" in s else None
        return (rows[:, 0], rows[:, s["eta"]], rows[:, s["eta_d"]], rows[:, s["tau"]],
                rows[:, s["tau_unsat"]], x)

    def data(self) -> np.ndarray:
        """The rows on the output grid, plus the last computed row if it is off the grid
        (the end of a failed or interrupted run)."""
        self.flush()
        parts = self.kept + ([self.last_row[None, :]] if self.last_row is not None else [])
        return np.vstack(parts) if parts else np.zeros((0, self.ncols))

    # ---- files ---------------------------------------------------------------------------
    def write_csv(self, path: Path, data: np.ndarray) -> None:
        def w(tmp):
            np.savetxt(tmp, data, delimiter=",", header=",".join(self.columns), comments="",
                       fmt="%.12g")
        atomic_write(path, w)

    def write_mat(self, path: Path, data: np.ndarray, meta: dict) -> None:
        from scipy.io import savemat
        content = {"time": data[:, 0].copy(),
                   "columns": np.array(self.columns, dtype=object)}
        for name, sl in self.signals.items():
            content[name] = data[:, sl].copy()
        content["meta"] = {k: (v if isinstance(v, (int, float, str)) else json.dumps(v))
                           for k, v in meta.items()}

        def w(tmp):
            savemat(tmp, content, appendmat=False, do_compression=True, oned_as="column")
        atomic_write(path, w)
