"""The bundled sample replayed beside the offline pipeline's run of it with the sensor
preview: shared by test_replay.py and test_replay_band.py (two files, so that their
replays run on two test workers)."""

from __future__ import annotations

from aamr_pipeline.config import load_named
from aamr_pipeline.ingest.run import run_ingest
from tests.conftest import BUNDLED

REPLAY_CONTROLLERS = ("pfc-stability", "pfc-orientation")


def offline_and_replayed(tmp, cfg, names, record=True):
    """The bundled sample through the offline pipeline's ingest and model, simulated with
    the sensor preview (only the planes the laser had seen), and replayed under each of
    ``names`` (with the recording or without: the planes and the loop are the same,
    test_replay_is_the_same_at_any_rate_and_with_any_number_of_ground_processes)."""
    from aamr_pipeline.model.run import run_model
    from aamr_pipeline.replay.run import run_replay
    from aamr_pipeline.simulate.run import run_simulate

    ccfg = load_named("controllers")
    run_ingest(BUNDLED, tmp / "offline", cfg)
    run_model(tmp / "offline", cfg)
    offline = run_simulate(tmp / "offline", cfg, ccfg, list(names) + ["std"], preview="sensor")
    replays = {
        n: (tmp / n, run_replay(BUNDLED, tmp / n, cfg, ccfg, n, record=record)) for n in names
    }
    return offline, replays


def table1_gap(offline, s, name) -> dict:
    want, got = offline.controllers[name], s.controllers[name]
    out = {m: abs(got[m] - want[m]) for m in ("roll_max_deg", "dgamma_max_deg", "beta_min_deg")}
    out["dh_max_m"] = abs(got["dh_max_m"] - want["dh_max_m"])
    return out
