"""Online registration: each laser scan registered as soon as the INS has reached its
last beam, with the poses received until then.

A live robot receives its INS records and laser scans interleaved in time: a record at
its time, a scan once its last beam has been measured. :func:`arrivals` puts a log's
poses and scans in that order; :class:`OnlineRegistration` keeps a bounded window of the
poses received and registers a scan with ingest's own core (ingest.register) once a pose
at or after its last beam is in. Each beam's pose comes from the same two records as in
ingest, so the cloud equals ingest's (tests/test_replay.py).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, fields, replace

import numpy as np

from ..ingest.register import (
    PoseInterpolator,
    RegisteredBlock,
    Registration,
    beam_times,
    register_block,
)
from ..ingest.types import ScanBlock

POSE, SCAN = 0, 1  # arrival kinds; a pose before a scan known at the same instant


def scan_rows(block: ScanBlock):
    """The scans of a block one by one, each as a block of one scan."""
    for k in range(len(block)):
        yield replace(
            block,
            **{
                f.name: getattr(block, f.name)[k : k + 1]
                for f in fields(block)
                if f.name != "first_scan"
            },
            first_scan=block.first_scan + k,
        )


def scan_span(block: ScanBlock, reg: Registration) -> tuple[np.ndarray, np.ndarray]:
    """First and last beam time of every scan of ``block`` in the INS time base."""
    tb = beam_times(
        reg.clock.to_ins(block.stamps),
        block.time_increment,
        block.ranges.shape[1],
        reg.interlace,
        reg.mirror_period_s,
    )
    return tb.min(axis=1), tb.max(axis=1)


def arrivals(pose_t: np.ndarray, scan_done_t: np.ndarray) -> np.ndarray:
    """(kind, index) rows in the order a robot receives them: poses at their times,
    scans at the time of their last beam; at equal times a pose first, then in log
    order."""
    t = np.concatenate([pose_t, scan_done_t])
    kind = np.concatenate([np.full(pose_t.size, POSE), np.full(scan_done_t.size, SCAN)])
    index = np.concatenate([np.arange(pose_t.size), np.arange(scan_done_t.size)])
    order = np.lexsort((index, kind, t))
    return np.column_stack([kind[order], index[order]])


@dataclass
class OnlineRegistration:
    """Ingest's registration, fed pose by pose: ``reg`` gives the laser's mount, clock
    and limits (its own poses are not used), ``keep`` bounds the poses held.

    Faults, by rule: a pose that arrives at or before the newest one held (late, out of
    order, repeated) is dropped and counted in ``late_poses`` (scans already registered
    cannot be redone, and the window stays in time order); a scan that arrives after
    the poses of its first beams have left the window loses those beams as outside the
    span; beams inside an INS gap are dropped as ingest drops them."""

    reg: Registration
    keep: int = 4096

    def __post_init__(self) -> None:
        self._t: deque[float] = deque(maxlen=self.keep)
        self._p: deque[np.ndarray] = deque(maxlen=self.keep)
        self._q: deque[np.ndarray] = deque(maxlen=self.keep)
        self.late_poses = 0

    def receive_pose(self, t: float, position: np.ndarray, quat: np.ndarray) -> bool:
        """Hold a pose; False (and counted) when it is not newer than the newest."""
        if self._t and not t > self._t[-1]:
            self.late_poses += 1
            return False
        self._t.append(float(t))
        self._p.append(np.asarray(position, dtype=float))
        self._q.append(np.asarray(quat, dtype=float))
        return True

    def ready(self, last_beam_t: float) -> bool:
        """Whether a pose at or after ``last_beam_t`` has been received."""
        return bool(self._t) and self._t[-1] >= last_beam_t

    def register(self, block: ScanBlock, first_beam_t: float) -> RegisteredBlock:
        """Register ``block`` (scans whose beams start at ``first_beam_t``) with the
        poses received: the two around each beam, as ingest uses them. Beams before
        the first pose held or after the last one are dropped as outside the span."""
        t = np.fromiter(self._t, dtype=float, count=len(self._t))
        lo = max(int(np.searchsorted(t, first_beam_t, side="right")) - 1, 0)
        window = slice(lo, t.size)
        p = np.array(list(self._p)[window])
        q = np.array(list(self._q)[window])
        if t[window].size == 1:  # one pose: an interval of none (every beam off it)
            t_w, p, q = np.repeat(t[window], 2), np.repeat(p, 2, axis=0), np.repeat(q, 2, axis=0)
        else:
            t_w = t[window]
        reg = replace(self.reg, pose_t=t_w, interp=PoseInterpolator(p, q))
        return register_block(block, reg)
