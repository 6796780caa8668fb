"""The replay's timing: latency.parquet's rows as the loop writes them (CycleRows), and
the latency summary over them (median, p99 and max of each step, the cycles past their
deadline, the loop's own real-time factor)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..rundir import LATENCY

# The steps timed: in the loop (registration, theta, controller) and in the ground
# model's process, per update (ground, refit, update: the whole of it, wait: how long
# the loop waited for it when it was due).
STEPS = ("registration", "ground", "refit", "update", "wait", "theta", "controller")
REPORTED = STEPS + ("controller_cycle", "cycle", "view")  # the console's and the bench's rows
# latency.parquet's columns, as the contract declares them (rundir.LATENCY).
LATENCY_COLUMNS = tuple(LATENCY.names)
WAITED_S = 1e-3  # a wait longer than this counts (updates_waited_for)


class CycleRows:
    """latency.parquet's rows as the loop writes them, in blocks of float64 (8 bytes a
    figure: the record of a 1 km run is 6 MB, not the 30 MB of a tuple per cycle)."""

    BLOCK = 4096
    INTEGER = ("step", "scans", "returns_held")

    def __init__(self) -> None:
        self._blocks: list[np.ndarray] = []
        self._n = 0  # rows written in the last block

    def append(self, row: tuple) -> None:
        if not self._blocks or self._n == self.BLOCK:
            self._blocks.append(np.empty((self.BLOCK, len(LATENCY_COLUMNS))))
            self._n = 0
        self._blocks[-1][self._n] = row
        self._n += 1

    def __len__(self) -> int:
        return (len(self._blocks) - 1) * self.BLOCK + self._n if self._blocks else 0

    def frame(self) -> pd.DataFrame:
        width = len(LATENCY_COLUMNS)
        a = np.concatenate(self._blocks)[: len(self)] if self._blocks else np.empty((0, width))
        df = pd.DataFrame(a, columns=list(LATENCY_COLUMNS))
        return df.astype({c: np.int64 for c in self.INTEGER})


def loop_rtf(log_s: float, wall_s: float, lat: pd.DataFrame, tail_s: float, rate) -> float | None:
    """At ``--rate max``: the real-time factor of the loop's own work, its waits for
    the ground model taken out (those in the cycles and the last updates' after them):
    how fast the replay would go with a ground model that never kept it waiting. None
    at a finite rate (the loop sleeps between cycles there)."""
    own = wall_s - float(lat["wait_s"].sum()) - tail_s if len(lat) else 0.0
    return log_s / own if rate is None and own > 0 else None


def latency_summary(lat: pd.DataFrame, T: float) -> dict:
    """Median, p99 and max (ms) of each step over the cycles that ran it (the ground
    model's steps over the cycles an update was used from), and of the controller cycle
    (theta update + controller step) over the control steps; the cycles past their
    deadline T (a cycle's time includes its wait for the ground model)."""
    out: dict = {}
    used = lat.update_s > 0
    for s in STEPS:
        col = lat[f"{s}_s"]
        if s == "controller":
            ran = col[lat.step >= 0]
        elif s in ("ground", "refit", "update", "wait"):
            ran = col[used]
        else:
            ran = col[col > 0]
        out[s] = _stats(ran)
    ctl = lat[lat.step >= 0]
    out["controller_cycle"] = _stats(ctl.theta_s + ctl.controller_s)
    out["cycle"] = _stats(lat.cycle_s)
    out["view"] = _stats(lat.view_s[lat.view_s > 0])  # after the cycle (none without one)
    out["deadline_ms"] = T * 1e3
    out["cycles_past_deadline"] = int((lat.cycle_s > T).sum())
    out["cycles"] = len(lat)
    return out


def _stats(v: pd.Series) -> dict:
    a = v.to_numpy(float)
    if a.size == 0:
        return {"n": 0, "median_ms": None, "p99_ms": None, "max_ms": None}
    return {
        "n": int(a.size),
        "median_ms": float(np.median(a) * 1e3),
        "p99_ms": float(np.quantile(a, 0.99) * 1e3),
        "max_ms": float(a.max() * 1e3),
    }
