"""`aamr replay` from the command line and in the web viewer, and how its loop is
scheduled: real-time priority, the collector frozen, what the view is sent."""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from aamr_pipeline.config import load_named
from tests.conftest import BUNDLED

CFG = load_named("aamr")


def test_aamr_replay_from_the_command_line(tmp_path):
    """`aamr replay` as a user runs it: the latency table, the real-time factor and
    Table 1 on the console, RUN/replay/ complete; bad options refused with exit 2 and
    one line, before any work and without a folder."""
    from tests.conftest import aamr

    refusals = (
        (("--rate", "fast"), "--rate"),
        (("--rate", "-1"), "--rate"),
        (("--controller", "pid"), "--controller"),
        (("--ground-period", "0"), "--ground-period"),
        (("--ground-period", "nan"), "--ground-period"),
        (("--ground-latency", "0.1"), "--ground-latency"),
        (("--ground-processes", "0"), "--ground-processes"),
    )
    out, slow = tmp_path / "run", tmp_path / "slow"

    def bad_out(i: int):
        return tmp_path / f"bad-{i}"

    # The commands are independent of each other (each its own folder): they run at once.
    with ThreadPoolExecutor(max_workers=3) as pool:
        full = pool.submit(aamr, "replay", str(BUNDLED), "--out", str(out), "--rate", "max")
        # The ground model's period and latency, as a slower robot computer would have
        # them, in one process; without the recording.
        slowed = pool.submit(
            aamr, "replay", str(BUNDLED), "--out", str(slow), "--rate", "max",
            "--ground-period", "0.4", "--ground-latency", "0.8", "--ground-processes", "1",
            "--no-recording",
        )  # fmt: skip
        bads = [
            pool.submit(aamr, "replay", str(BUNDLED), "--out", str(bad_out(i)), *a, check=False)
            for i, (a, _) in enumerate(refusals)
        ]
        proc = full.result()
        slowed.result()
        bad_procs = [b.result() for b in bads]
    assert "cycles past the 20 ms deadline" in proc.stderr and "Table 1" in proc.stderr
    assert "as fast as it goes" in proc.stderr
    files = {p.name for p in (out / "replay").iterdir()}
    assert files == {
        "latency.parquet",
        "timeseries.parquet",
        "planes.parquet",
        "summary.json",
        "recording.rrd",
        "manifest.json",
    }
    for i, ((_, what), bad) in enumerate(zip(refusals, bad_procs, strict=True)):
        assert bad.returncode == 2 and what in bad.stderr and "Traceback" not in bad.stderr
        assert len(bad.stderr.strip().splitlines()) == 1, bad.stderr
        assert not bad_out(i).exists()
    assert {p.name for p in (slow / "replay").iterdir()} == files - {"recording.rrd"}
    a = json.loads((out / "replay" / "summary.json").read_text())
    b = json.loads((slow / "replay" / "summary.json").read_text())
    # The bundled sample reproduces the paper's experiment: its replay's Table 1 too.
    assert a["compare_with_paper"] is True and "shape of Table 1" in proc.stderr
    assert (a["ground_update_s"], a["ground_latency_s"]) == pytest.approx((0.2, 0.4))
    assert (b["ground_update_s"], b["ground_latency_s"]) == pytest.approx((0.4, 0.8))
    assert b["ground_processes"] == 1
    assert abs(b["counts"]["ground_updates"] - a["counts"]["ground_updates"] / 2) <= 2


def test_aamr_replay_streams_to_the_web_viewer_until_stopped(tmp_path, quick_bundled):
    """`--web` on a headless machine: the web viewer is served while the replay plays
    and after it, until Ctrl-C, which ends the command normally (exit 0, the outputs in
    place). `--view` without a display is refused with exit 2 before any work. On the
    bundled sample cut down (its 2.5 m window)."""
    import os
    import signal
    import subprocess
    import sys
    import time
    import urllib.request

    from tests.conftest import ROOT, aamr

    out = tmp_path / "web"
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cli",
            "replay",
            str(quick_bundled),
            "--out",
            str(out),
            "--rate",
            "max",
            "--web",
        ],
        cwd=ROOT,
        env=env,
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
    )
    lines = []
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            lines.append(line)
            if "stays at" in line or proc.poll() is not None:
                break
        assert "stays at" in lines[-1], "".join(lines)
        with urllib.request.urlopen("http://127.0.0.1:9090/", timeout=10) as page:
            assert page.status == 200
        proc.send_signal(signal.SIGINT)
        rest = proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, rest
    assert "stopped serving" in rest and "Traceback" not in rest
    assert (out / "replay" / "summary.json").is_file()
    # The recording's end, written when the viewer disconnects, is in its manifest.
    from aamr_pipeline.rundir import RunDir

    assert "recording.rrd" in RunDir(out).verified("replay")["outputs"]

    bad = aamr("replay", str(quick_bundled), "--out", str(tmp_path / "v"), "--view", check=False)
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        assert bad.returncode == 2 and "--web" in bad.stderr
        assert not (tmp_path / "v").exists()


def test_the_loop_plays_in_real_time_at_a_real_time_priority():
    """In real time the loop's thread runs under SCHED_FIFO where the system allows it
    (else it keeps its own policy and says so); a process it starts meanwhile does not
    inherit the priority; its policy is back as it was afterwards, and at --rate max it
    is never changed."""
    import os
    import subprocess
    import sys

    from aamr_pipeline.replay.run import LOOP_PRIORITY, loop_priority

    before = os.sched_getscheduler(0)
    with loop_priority(False) as policy:
        assert policy == "normal" and os.sched_getscheduler(0) == before
    with loop_priority(True) as policy:
        now = os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
        if policy == "fifo":
            assert now == os.SCHED_FIFO and os.sched_getparam(0).sched_priority == LOOP_PRIORITY
            child = subprocess.run(
                [sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                capture_output=True,
                text=True,
                check=True,
            )
            assert int(child.stdout) == before
        else:
            assert policy == "normal" and now == before
    assert os.sched_getscheduler(0) == before


def test_the_objects_made_before_the_loop_are_not_collected_again_while_it_runs():
    """gc.freeze over the loop: what exists when it starts is out of the collector's
    generations (a collection scans only what the loop makes), and back afterwards,
    also when the loop fails."""
    import gc

    from aamr_pipeline.replay.run import setup_frozen

    made = [[k] for k in range(1000)]
    with setup_frozen():
        assert gc.get_freeze_count() >= len(made)
    assert gc.get_freeze_count() == 0
    with pytest.raises(KeyError), setup_frozen():
        raise KeyError("a failing loop")
    assert gc.get_freeze_count() == 0


def test_the_view_is_sent_the_grid_heights_alone():
    """What the worker sends the view of an update's grid: the heights on every other
    node as float32 (NaN where the grid has none), its origin and the nodes' spacing;
    what the view draws (the valid nodes' positions and heights) as the whole grid gives
    them at those nodes."""
    from aamr_pipeline.model.ground import Dem
    from aamr_pipeline.replay.worker import VIEW_EVERY, view_grid

    assert VIEW_EVERY == 2
    rng = np.random.default_rng(3)
    h = rng.normal(0.0, 0.2, (41, 60))
    h[rng.random(h.shape) < 0.2] = np.nan
    z = np.zeros(h.shape)
    dem = Dem(h, z.astype(np.int32), z, z.astype(np.float32), z.astype(np.uint8), 5.0, -2.0, 0.05)
    g, whole = view_grid(dem), dem.grid()
    assert g.heights.dtype == np.float32 and (g.x0, g.y0, g.cell_m) == (5.0, -2.0, 0.10)
    assert g.heights.shape == (21, 30)
    X, Y = (a[::2, ::2] for a in whole.node_xy())
    ok = whole.valid_mask()[::2, ::2]
    np.testing.assert_array_equal(g.valid_mask(), ok)
    np.testing.assert_allclose(g.heights[ok], h[::2, ::2][ok], rtol=1e-6)
    gx, gy = g.node_xy()
    np.testing.assert_allclose(gx, X, atol=1e-12)
    np.testing.assert_allclose(gy, Y, atol=1e-12)


def test_a_replay_in_real_time_says_how_its_loop_was_scheduled(tmp_path, quick_bundled):
    """A replay with a rate runs its loop at SCHED_FIFO where the system allows it, and
    says so; with realtime off at its own priority (as fast as it goes, too: the
    summaries of the replays above). On the bundled sample cut down."""
    import os

    from aamr_pipeline.replay.run import loop_priority, run_replay

    with loop_priority(True) as allowed:
        pass
    ccfg = load_named("controllers")
    for realtime, want in ((True, allowed), (False, "normal")):
        # An update every 0.8 s: the scheduling does not depend on it, the test's time does.
        s = run_replay(quick_bundled, tmp_path / str(realtime), CFG, ccfg, rate=50.0,
                       ground_update_s=0.8, ground_latency_s=None,
                       realtime=realtime, record=False)  # fmt: skip
        assert s.loop_scheduling == want, realtime
        assert s.loop_real_time_factor is None  # the loop sleeps between cycles there
    assert os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0) == os.SCHED_OTHER


def test_the_ground_model_runs_below_the_loop_unless_told_otherwise():
    """The ground model's process lowers itself to SCHED_IDLE (else nice +10); with
    AAMR_REPLAY_GROUND_PRIORITY=normal it keeps the normal policy."""
    import os
    import subprocess
    import sys

    from tests.conftest import ROOT

    code = (
        "import os; from aamr_pipeline.replay.worker import _lower_priority; "
        "_lower_priority(); print(os.sched_getscheduler(0), os.nice(0))"
    )

    def policy(value: str | None) -> tuple[int, int]:
        env = {k: v for k, v in os.environ.items() if k != "AAMR_REPLAY_GROUND_PRIORITY"}
        if value is not None:
            env["AAMR_REPLAY_GROUND_PRIORITY"] = value
        env["PYTHONPATH"] = str(ROOT)
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, check=True)  # fmt: skip
        sched, nice = out.stdout.split()
        return int(sched), int(nice)

    before = (os.sched_getscheduler(0), os.nice(0))
    assert policy("normal") == before
    lowered = policy(None)
    assert lowered[0] == os.SCHED_IDLE or lowered[1] > before[1], lowered
