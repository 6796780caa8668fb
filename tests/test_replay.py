"""aamr replay, online registration: scans registered as the log plays, with the poses
received so far, against ingest's cloud of the same dataset."""

from __future__ import annotations

from collections import deque

import numpy as np
import pandas as pd
import pytest

from aamr_pipeline.config import load_named
from aamr_pipeline.ingest.run import (
    IngestOptions,
    open_sources,
    read_navigation,
    registration,
    run_ingest,
)
from aamr_pipeline.ingest.sources import iter_scans
from aamr_pipeline.replay.online import (
    POSE,
    OnlineRegistration,
    arrivals,
    scan_rows,
    scan_span,
)
from tests.conftest import BUNDLED

CFG = load_named("aamr")


def replay_cloud(dataset, keep: int = 4096) -> tuple[pd.DataFrame, dict]:
    """The dataset's cloud registered online: poses and scans in arrival order, each
    scan registered once a pose at or after its last beam has arrived."""
    opts = IngestOptions()
    src = open_sources(dataset, opts)
    nav = read_navigation(src, CFG.ingest)
    reg = registration(src, nav, CFG.ingest, opts)
    scans = [
        s
        for block in iter_scans(src.laser_path, src.spec.laser, src.laser_format, 500)
        for s in scan_rows(block)
    ]
    spans = [scan_span(s, reg) for s in scans]
    first, last = (np.concatenate(v) for v in zip(*spans, strict=True))
    online = OnlineRegistration(reg, keep=keep)
    waiting: deque[int] = deque()
    parts, waits = [], 0
    p = nav.poses

    def flush(final: bool = False) -> None:
        while waiting and (final or online.ready(last[waiting[0]])):
            k = waiting.popleft()
            parts.append(pd.DataFrame(online.register(scans[k], first[k]).points))

    for kind, i in arrivals(p.t, last):
        if kind == POSE:
            online.receive_pose(p.t[i], p.position[i], p.quat[i])
            flush()
        else:
            waiting.append(int(i))
            waits += not online.ready(last[i])
    flush(final=True)
    return pd.concat(parts, ignore_index=True), {"scans": len(scans), "waited": waits}


def test_online_registration_equals_ingest(tmp_path):
    """The bundled sample registered scan by scan as the log plays equals ingest's
    cloud: the same returns in the same order, coordinates and times to 1e-9, every
    other column exactly; most scans wait for the INS record after their last beam."""
    run_ingest(BUNDLED, tmp_path / "run", CFG, IngestOptions())
    want = pd.read_parquet(tmp_path / "run" / "ingest" / "points.parquet")
    got, info = replay_cloud(BUNDLED)
    assert len(got) == len(want) > 100_000 and list(got.columns) == list(want.columns)
    for c in want.columns:
        if c in ("t", "x", "y", "z"):
            np.testing.assert_allclose(got[c], want[c], rtol=0, atol=1e-9)
        else:
            np.testing.assert_array_equal(got[c].to_numpy(), want[c].to_numpy())
    assert info["waited"] > 0.9 * info["scans"]


def test_arrivals_put_a_pose_before_a_scan_known_at_the_same_time():
    order = arrivals(np.array([0.0, 1.0, 2.0]), np.array([1.0, 0.5, 2.5]))
    assert order.tolist() == [[0, 0], [1, 1], [0, 1], [1, 0], [0, 2], [1, 2]]


@pytest.mark.parametrize("keep", [2, 40])
def test_a_short_pose_window_drops_what_it_no_longer_holds(keep):
    """Poses held are bounded; with a window too short for the scans' wait the early
    beams of a scan fall outside it and are dropped as outside the span, never
    extrapolated."""
    got, _ = replay_cloud(BUNDLED, keep=keep)
    full, _ = replay_cloud(BUNDLED)
    if keep == 2:  # a scan's sweep and wait span more than one INS interval
        assert len(got) < len(full)
    else:  # 40 records, more than a scan's wait: nothing lost
        assert len(got) == len(full)


def test_a_late_pose_is_dropped_and_counted():
    """A pose that arrives after a newer one (out of order, or repeated) is dropped and
    counted: the scans registered afterwards are those of the log without it."""
    opts = IngestOptions()
    src = open_sources(BUNDLED, opts)
    nav = read_navigation(src, CFG.ingest)
    reg = registration(src, nav, CFG.ingest, opts)
    block = next(iter_scans(src.laser_path, src.spec.laser, src.laser_format, 20))
    scan = next(s for s in scan_rows(block) if scan_span(s, reg)[0][0] > nav.poses.t[0])
    first, last = (v[0] for v in scan_span(scan, reg))
    p = nav.poses
    k = int(np.searchsorted(p.t, first)) + 1  # a pose among the scan's beams
    stop = max(int(np.searchsorted(p.t, last)) + 2, k + 3)
    late, clean = OnlineRegistration(reg), OnlineRegistration(reg)
    for i in range(stop):
        if i == k:
            continue  # held back: it arrives after the next one
        assert late.receive_pose(p.t[i], p.position[i], p.quat[i])
        clean.receive_pose(p.t[i], p.position[i], p.quat[i])
        if i == k + 1:
            assert not late.receive_pose(p.t[k], p.position[k], p.quat[k])
            assert not late.receive_pose(p.t[i], p.position[i], p.quat[i])  # repeated
    assert late.late_poses == 2 and clean.late_poses == 0
    a, b = late.register(scan, first), clean.register(scan, first)
    assert a.n_points == b.n_points > 0
    for c in ("x", "y", "z", "t"):
        np.testing.assert_array_equal(a.points[c], b.points[c])
