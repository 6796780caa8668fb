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
from tests.replay_table1 import REPLAY_CONTROLLERS, offline_and_replayed, table1_gap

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


def test_the_planes_known_are_enveloped_once_an_update_and_sliced_at_each_cycle():
    """KnownPlanes.enveloped_at slices an envelope taken once per update: on the stretch
    a cycle samples (its window less a patch at either end) it equals the envelope of
    the window's valid planes alone to rounding, as the robot moves on and as updates
    change the planes (one with a gap of invalid planes)."""
    from aamr_pipeline.replay.worker import KnownPlanes
    from aamr_pipeline.robot.contact import enveloped

    patch = 0.08
    l = np.arange(0.0, 12.0, 0.02)
    known = KnownPlanes(l)
    rng = np.random.default_rng(3)
    checked = 0
    for update in range(4):
        n = 150 + 100 * update  # the planes known reach further at each update
        values = {
            "h": 0.05 * np.sin(l[:n] * (1 + update)),
            "roll": 0.02 * rng.standard_normal(n),
            "pitch": 0.01 * np.cos(3 * l[:n]) + 0.001 * update,
            "valid": np.ones(n, dtype=bool),
            "observed_at": l[:n] / 1.5,
        }
        if update == 2:
            values["valid"][200:230] = False  # a gap the window spans
        known.apply(0, values)
        for lo in range(25 * update, 25 * update + 25, 3):  # the cycles until the next
            hi = min(lo + 120, n + 10)
            got = known.enveloped_at(lo, hi, patch)
            ok = np.flatnonzero(known.valid[lo:hi]) + lo
            want = enveloped(
                l[ok], np.column_stack([known.h[ok], known.roll[ok], known.pitch[ok]]), patch
            )
            np.testing.assert_array_equal(got["l"], l[ok])
            np.testing.assert_array_equal(got["observed_at"], known.observed_at[ok])
            inner = (l[ok] >= l[ok][0] + patch) & (l[ok] <= l[ok][-1] - patch)
            for i, c in enumerate(("h", "roll", "pitch")):
                np.testing.assert_allclose(got[c][inner], want[inner, i], rtol=0, atol=1e-15)
            checked += int(inner.sum())
    assert checked > 3000


# ---------------------------------------------------------------------- the whole loop
@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    return offline_and_replayed(tmp_path_factory.mktemp("replay"), CFG, REPLAY_CONTROLLERS)


@pytest.mark.parametrize("name", REPLAY_CONTROLLERS)
def test_replay_table1_beside_the_offline_sensor_preview(replayed, name):
    """With the model's data-driven band (the robust sigma of each group of 120 scan
    lines, a 2.4 m strip here) a plane near the laser's line is fitted with its group's
    sigma as far as the group has come, and refitted when the group is complete, so
    over the far end of its horizon the PFC sees planes that differ a little from the
    final ones the offline sensor preview shows: Table 1 within 0.1 deg (measured
    0.035 for PFC h&s, 0.016 for PFC h&o), the plant's (std) within 0.05 (measured
    0.016)."""
    offline, replays = replayed
    _, s = replays[name]
    for ctrl, tol in ((name, 0.1), ("std", 0.05)):
        gap = table1_gap(offline, s, ctrl)
        assert max(gap[m] for m in ("roll_max_deg", "dgamma_max_deg", "beta_min_deg")) <= tol, gap
        assert gap["dh_max_m"] <= 1e-3, gap
    assert s.counts["late_poses"] == 0 and s.counts["steps_without_laser"] == 0


def test_replay_writes_its_latency_and_recording(replayed):
    """RUN/replay/: one latency row per cycle of T over the log, each step timed where
    it ran; the controller timed at every control step; the summary's figures are the
    file's; the recording and theta(l) as known at the end."""
    run, s = replayed[1]["pfc-stability"]
    folder = run / "replay"
    lat = pd.read_parquet(folder / "latency.parquet")
    assert np.allclose(np.diff(lat.t), CFG.simulation.step_s)
    steps = lat[lat.step >= 0]
    assert steps.step.tolist() == list(range(s.counts["steps"]))
    assert (steps.controller_s > 0).all() and (lat[lat.step < 0].controller_s == 0).all()
    assert lat.scans.sum() == s.counts["scans"] == 1125
    assert (
        lat.cycle_s >= lat.registration_s + lat.wait_s + lat.theta_s + lat.controller_s - 1e-12
    ).all()
    # The ground model's updates, in its own process: one used every 0.2 s of log from
    # the cycle 0.4 s after it started, each timed there (the grid, the planes refitted).
    used = lat[lat.update_s > 0]
    assert len(used) == s.counts["ground_updates"] > 0.9 * len(lat) * 0.02 / 0.2
    assert (used.update_s >= used.ground_s + used.refit_s).all() and (used.ground_s > 0).all()
    assert (np.diff(used.t) >= 0.2 - 1e-9).all()
    assert s.latency["ground"]["n"] == len(used)
    assert s.latency["controller"]["median_ms"] == pytest.approx(
        np.median(steps.controller_s) * 1e3
    )
    assert s.latency["cycles_past_deadline"] == int((lat.cycle_s > 0.02).sum())
    assert s.real_time_factor > 0 and s.peak_rss_mb > 0
    assert s.rate == "max" and s.loop_scheduling == "normal"  # no deadline there
    # The loop alone: the wall time less its waits for the ground model holds at least
    # every cycle's own work, and goes faster than the replay with its waits.
    own = s.log_s / s.loop_real_time_factor
    assert (lat.cycle_s - lat.wait_s).sum() <= own + 1e-9 <= s.wall_s - lat.wait_s.sum() + 1e-9
    assert s.loop_real_time_factor > s.real_time_factor
    assert (folder / "recording.rrd").stat().st_size > 100_000
    # The recording drawn after each cycle's work, timed apart from it: at every
    # control step (the robot) and at every update used (its grid).
    drawn = lat.view_s > 0
    assert drawn[lat.step >= 0].all() and drawn[lat.update_s > 0].all()
    assert s.latency["view"]["n"] == int(drawn.sum())
    # The time series, sent a few steps at a time, hold one value per control step.
    import re
    import subprocess

    from tests.test_report import rerun_exe

    printed = subprocess.run(
        [rerun_exe(), "rrd", "print", str(folder / "recording.rrd")],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    for entity in ("/plots/latency/controller", "/plots/legs/d1", "/plots/roll/pfc-stability"):
        chunks = re.findall(rf"with (\d+) rows .* - {entity} - data columns: \[Scalars", printed)
        assert sum(map(int, chunks)) == s.counts["steps"], entity
    # The robot and its legs, sent a few steps at a time too: one pose and one pair of
    # legs per control step; the planes ahead and the coincident points where there were.
    for entity, kind, most in (
        ("/world/robot", "Transform3D:quaternion", True),
        ("/world/robot/legs", "LineStrips3D:strips", True),
        ("/world/planes_ahead", "LineStrips3D:strips", False),
        ("/world/coincident", "Points3D:positions", False),
    ):
        rows = sum(
            map(
                int, re.findall(rf"with (\d+) rows .* - {entity} - data columns: \[{kind}", printed)
            )
        )
        assert rows == s.counts["steps"] if most else 0 < rows <= s.counts["steps"], entity
    # The ground model's updates on a plot of their own: one value per update used at a
    # control step.
    chunks = re.findall(r"with (\d+) rows .* - /plots/ground/update - data columns: \[Sc", printed)
    assert sum(map(int, chunks)) == int(((lat.step >= 0) & (lat.update_s > 0)).sum()) > 0
    planes = pd.read_parquet(folder / "planes.parquet")
    w = s.window_l_m
    inside = planes[(planes.l >= w[0]) & (planes.l <= w[1])]
    assert inside.valid.all() and (inside.observed_at <= lat.t.iloc[-1]).all()
    # The returns held stay bounded: the window around the robot, not the run.
    assert lat.returns_held.max() < 0.8 * s.counts["points"]
    # Each process's resident set at every cycle, within its own peak.
    assert (lat.rss_mb > 50).all() and lat.rss_mb.max() <= s.peak_rss_mb_loop + 1e-9
    reported = lat.ground_rss_mb.dropna()
    assert len(reported) >= len(lat) - len(lat[lat.t < used.t.iloc[0]])
    assert (reported > 50).all() and reported.max() <= s.peak_rss_mb_ground + 1e-9


def test_replay_is_the_same_at_any_rate_and_with_any_number_of_ground_processes(
    quick_bundled, tmp_path, monkeypatch
):
    """The planes an update publishes are used a fixed 0.4 s of log after it starts,
    whatever the machine's speed, and every update redoes what it does in one process:
    with the ground model made slow (every update 0.3 s longer in its process, so that
    the loop waits for most of them) and run in three processes, each running every
    third update (the replays above: two on two processors, one on one), the replay's
    Table 1, its controller's legs and the planes known at the end are those of the
    replay at full speed, to the last digit. Each process holds every return, so memory
    is theirs together. On the bundled sample cut down (its 2.5 m window)."""
    from aamr_pipeline.replay.run import run_replay
    from aamr_pipeline.replay.worker import ground_processes

    ccfg = load_named("controllers")
    run = tmp_path / "fast"
    fast = run_replay(quick_bundled, run, CFG, ccfg, record=False)
    assert fast.ground_processes == ground_processes()
    monkeypatch.setenv("AAMR_REPLAY_GROUND_DELAY_S", "0.3")
    slow = run_replay(quick_bundled, tmp_path / "slow", CFG, ccfg, record=False, ground_processes=3)
    assert slow.ground_processes == 3
    waits = [
        pd.read_parquet(r / "replay" / "latency.parquet").wait_s for r in (run, tmp_path / "slow")
    ]
    n = slow.counts["ground_updates"]
    assert n == fast.counts["ground_updates"] and slow.counts["updates_waited_for"] > 0
    # The loop waited for the workers: two updates in flight at most, each 0.3 s longer
    # (a bound the delays themselves guarantee; how long the full-speed replay waited
    # depends on the host's load, so the two are not compared: bench/bench_replay.py).
    assert slow.wall_s > n * 0.3 / 2 and waits[1].sum() > 0
    assert slow.latency["wait"]["max_ms"] == pytest.approx(waits[1].max() * 1e3)
    for name in ("pfc-stability", "std"):
        table1 = {k: v for k, v in fast.controllers[name].items() if not k.startswith("solve")}
        assert table1 == {k: slow.controllers[name][k] for k in table1}
    for table in ("timeseries.parquet", "planes.parquet"):
        a, b = (pd.read_parquet(r / "replay" / table) for r in (run, tmp_path / "slow"))
        cols = [c for c in a.columns if c != "solve_s"]
        pd.testing.assert_frame_equal(a[cols], b[cols])
    per_process = fast.peak_rss_mb_ground / fast.ground_processes
    assert slow.peak_rss_mb_ground > 2.0 * per_process


def _copy_dataset(dst):
    import shutil

    shutil.copytree(BUNDLED, dst, ignore=shutil.ignore_patterns("truth"))
    return dst


def test_replay_goes_on_when_the_laser_stops_for_a_second(tmp_path):
    """The laser silent for a second inside the window: the loop goes on with the planes
    known (the last one held beyond them, the sensor preview's rule), counts the
    control steps without a scan for a second, and still writes Table 1."""
    from aamr_pipeline.replay.run import run_replay

    ds = _copy_dataset(tmp_path / "ds")
    scans = pd.read_parquet(ds / "scans.parquet")
    t0 = scans.stamp.iloc[len(scans) // 2]
    keep = (scans.stamp < t0) | (scans.stamp >= t0 + 1.5)
    scans[keep].reset_index(drop=True).to_parquet(ds / "scans.parquet")
    s = run_replay(
        ds, tmp_path / "run", CFG, load_named("controllers"), "pfc-stability", record=False
    )
    assert s.counts["scans"] == int(keep.sum())
    assert 0 < s.counts["steps_without_laser"] <= 0.5 / CFG.simulation.step_s + 1
    c = s.controllers["pfc-stability"]
    assert np.isfinite([c["roll_max_deg"], c["beta_min_deg"]]).all()


def test_a_replay_that_fails_while_it_plays_leaves_the_earlier_outputs_as_they_were(
    replayed, tmp_path
):
    """The laser's first scans missing, the robot reaches the analysed window with no
    ground known around it: one message naming the laser file, l and t, while the loop
    plays (its recording begun). An earlier replay's folder stays byte-identical, and a
    run directory the failed replay made is not left behind."""
    import hashlib
    import shutil

    from aamr_pipeline.errors import DataError
    from aamr_pipeline.replay.run import run_replay

    ds = _copy_dataset(tmp_path / "ds")
    scans = pd.read_parquet(ds / "scans.parquet")
    scans.iloc[int(0.6 * len(scans)) :].reset_index(drop=True).to_parquet(ds / "scans.parquet")
    run = tmp_path / "run"
    shutil.copytree(replayed[1]["pfc-stability"][0], run)

    def digest(folder):
        return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}

    before = digest(run / "replay")
    for target in (run, tmp_path / "new" / "run"):
        with pytest.raises(
            DataError, match=r"scans\.parquet: no ground is known around the robot at l = "
        ):
            run_replay(ds, target, CFG, load_named("controllers"), rate=None)
    assert digest(run / "replay") == before
    assert sorted(p.name for p in run.iterdir()) == sorted(
        p.name for p in replayed[1]["pfc-stability"][0].iterdir()
    )
    assert not (tmp_path / "new").exists()


def test_replay_writes_its_manifest_and_a_second_replay_replaces_the_folder_whole(
    replayed, tmp_path
):
    """RUN/replay/ is a stage folder of the contract: its manifest lists each output
    with its hash, the dataset's files as ingest records them and the config; a second
    replay into the same run directory (without the recording) replaces the folder
    whole, its manifest listing what it wrote; an edited output, or a recording its
    manifest does not list, is refused."""
    import hashlib
    import shutil

    from aamr_pipeline.errors import DataError
    from aamr_pipeline.replay.run import run_replay
    from aamr_pipeline.rundir import STAGES, RunDir

    def hashes(folder):
        return {
            p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in folder.iterdir()
            if p.name != "manifest.json"
        }

    run = tmp_path / "run"
    shutil.copytree(replayed[1]["pfc-orientation"][0], run)
    man = RunDir(run).verified("replay")
    assert man["stage"] == "replay" and set(man["outputs"]) == set(STAGES["replay"].outputs)
    assert man["outputs"] == hashes(run / "replay")
    src = open_sources(BUNDLED, IngestOptions())
    assert {k: v["sha256"] for k, v in man["inputs"].items()} == {
        k: v["sha256"] for k, v in src.records().items()
    }
    assert man["config"]["options"]["controller"] == "pfc-orientation"
    assert man["config"]["sections"]["robot"]["width_m"] == CFG.robot.width_m
    assert man["counts"]["steps"] == replayed[1]["pfc-orientation"][1].counts["steps"]
    run_replay(BUNDLED, run, CFG, load_named("controllers"), rate=None, record=False)
    second = RunDir(run).verified("replay")
    assert sorted(p.name for p in (run / "replay").iterdir()) == sorted(
        {*STAGES["replay"].outputs, "manifest.json"} - {"recording.rrd"}
    )
    assert second["outputs"] == hashes(run / "replay")
    assert second["config"]["options"]["controller"] == "pfc-stability"
    assert sorted(p.name for p in run.iterdir()) == ["replay"]  # nothing left beside it
    shutil.copy(replayed[1]["pfc-orientation"][0] / "replay" / "recording.rrd", run / "replay")
    with pytest.raises(DataError, match=r"recording\.rrd: does not match"):
        RunDir(run).verified("replay")
    (run / "replay" / "recording.rrd").unlink()
    (run / "replay" / "summary.json").write_text("{}")
    with pytest.raises(DataError, match=r"summary\.json: does not match"):
        RunDir(run).verified("replay")


def test_replay_of_a_bad_rate_or_controller_is_refused(tmp_path):
    from aamr_pipeline.errors import DataError
    from aamr_pipeline.replay.run import run_replay

    with pytest.raises(DataError, match="--rate"):
        run_replay(BUNDLED, tmp_path / "r", CFG, load_named("controllers"), rate=0.0)
    with pytest.raises(DataError, match="--controller"):
        run_replay(BUNDLED, tmp_path / "r", CFG, load_named("controllers"), "pid")
    for n in (0, 9):
        with pytest.raises(DataError, match="--ground-processes"):
            run_replay(BUNDLED, tmp_path / "r", CFG, load_named("controllers"), ground_processes=n)
    assert not (tmp_path / "r" / "replay").exists()
