"""aamr replay's whole loop against the offline sensor preview, with a ground band that
does not depend on the data."""

from __future__ import annotations

from aamr_pipeline.config import load_named
from tests.replay_table1 import offline_and_replayed, table1_gap

CFG = load_named("aamr")


def test_replay_with_a_band_of_its_own_equals_the_offline_sensor_preview(tmp_path):
    """With a ground band that does not depend on the data (fit_band_sigma ~ 0: the
    least band, 5 mm, everywhere) the ground estimator is local, and the whole loop
    online (scans registered as they arrive, the grid and theta(l) rebuilt where new
    returns fell, spread over cycles, the PFC on the planes known at each step, the
    plant on the plane under the robot as known then) gives the offline run's Table 1
    with the sensor preview: measured 0.001 deg for PFC h&s, 0.000 for std (an update
    every 0.2 s, its planes used 0.4 s after it starts; docs/decisions/0003 gives other
    periods and latencies)."""
    terrain = CFG.terrain.model_copy(update={"fit_band_sigma": 1e-9})
    cfg = CFG.model_copy(update={"terrain": terrain})
    offline, replays = offline_and_replayed(tmp_path, cfg, ["pfc-stability"], record=False)
    _, s = replays["pfc-stability"]
    for name in ("pfc-stability", "std"):
        gap = table1_gap(offline, s, name)
        assert max(gap[m] for m in ("roll_max_deg", "dgamma_max_deg", "beta_min_deg")) <= 0.01, gap
        assert gap["dh_max_m"] <= 1e-4, gap
