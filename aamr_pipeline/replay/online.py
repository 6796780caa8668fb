"""Online registration: each laser scan registered as soon as the INS has reached its
last beam, with the poses received until then.

A live robot receives its INS records and laser scans interleaved in time: a record at
its time, a scan once its last beam has been measured. :func:`arrivals` puts a log's
poses and scans in that order; :class:`OnlineRegistration` keeps a bounded window of the
poses received and registers a scan with ingest's own core (ingest.register, its compiled
form: one kernel call a scan instead of some thirty NumPy calls, 0.09 against 0.27 ms)
once a pose at or after its last beam is in. Each beam's pose comes from the same two
records as in ingest, so the cloud equals ingest's (tests/test_replay.py).
"""

from __future__ import annotations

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
    compiled: bool = True  # ingest's compiled core ([compute] kernels), else NumPy's

    def __post_init__(self) -> None:
        # The poses received, in arrays of twice ``keep`` rows: appended in place, the
        # newest ``keep`` moved to the front when full (amortised, no copy per pose).
        cap = 2 * max(self.keep, 1)
        self._t, self._p, self._q = np.empty(cap), np.empty((cap, 3)), np.empty((cap, 4))
        self._n = 0
        self.late_poses = 0

    def receive_pose(self, t: float, position: np.ndarray, quat: np.ndarray) -> bool:
        """Hold a pose; False (and counted) when it is not newer than the newest."""
        n = self._n
        if n and not t > self._t[n - 1]:
            self.late_poses += 1
            return False
        if n == self._t.size:
            k = self.keep - 1
            for a in (self._t, self._p, self._q):
                a[:k] = a[n - k : n]
            n = k
        self._t[n], self._p[n], self._q[n] = t, position, quat
        self._n = n + 1
        return True

    def ready(self, last_beam_t: float) -> bool:
        """Whether a pose at or after ``last_beam_t`` has been received."""
        return self._n > 0 and self._t[self._n - 1] >= last_beam_t

    def register(self, block: ScanBlock, first_beam_t: float) -> RegisteredBlock:
        """Register ``block`` (scans whose beams start at ``first_beam_t``) with the
        poses held: the two around each beam, as ingest uses them. Beams before the
        first pose held or after the last one are dropped as outside the span."""
        base = max(self._n - self.keep, 0)
        t = self._t[base : self._n]
        lo = base + max(int(np.searchsorted(t, first_beam_t, side="right")) - 1, 0)
        t_w, p, q = (a[lo : self._n] for a in (self._t, self._p, self._q))
        if t_w.size == 1:  # one pose: an interval of none (every beam off it)
            t_w, p, q = np.repeat(t_w, 2), np.repeat(p, 2, axis=0), np.repeat(q, 2, axis=0)
        reg = replace(self.reg, pose_t=t_w.copy(), interp=PoseInterpolator(p, q))
        return register_block(block, reg, compiled=self.compiled)

    def warm_up(self) -> None:
        """The compiled core loaded (one beam registered on two poses, the result
        discarded) before the loop's first timed scan, as a robot does when it starts
        (nothing to load for the NumPy core)."""
        if not self.compiled:
            return
        one = np.ones(1)
        block = ScanBlock(
            stamps=np.zeros(1),
            ranges=np.full((1, 1), 5.0),
            intensities=np.zeros((1, 1)),
            angle_min=np.zeros(1),
            angle_increment=np.full(1, 0.01),
            time_increment=np.full(1, 1e-4),
            range_min=0.1 * one,
            range_max=80.0 * one,
            first_scan=0,
        )
        t = self.reg.clock.to_ins(np.zeros(1))[0] + np.array([-1.0, 1.0])
        quat = np.tile([1.0, 0.0, 0.0, 0.0], (2, 1))
        reg = replace(self.reg, pose_t=t, interp=PoseInterpolator(np.zeros((2, 3)), quat))
        register_block(block, reg, compiled=True)
