"""How close the controllers come to the best stability any controller could reach on the
bundled sample (aamr_pipeline.simulate.ceiling): the ceiling on beta_min for clearance
bands of 1, 2 and 5 cm, with the assumed leg stroke and a longer one, for the model's
estimate and for the true terrain; each controller's beta_min beside it, and what the
ceiling's model leaves out (the legs' own accelerations) on the simulated runs.

Usage: python bench/bench_stability_ceiling.py [SPEED_M_S]
(with a speed, the bundled lane is generated again at that speed, same seed)
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from aamr_pipeline.config import load_named
from aamr_pipeline.ingest.run import run_ingest
from aamr_pipeline.model.run import run_model
from aamr_pipeline.simulate import run as sim
from aamr_pipeline.simulate.ceiling import predicted_beta, stability_ceiling

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    cfg, ccfg = load_named("aamr"), load_named("controllers")
    T = cfg.simulation.step_s
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        dataset = ROOT / "data" / "soergel-sim"
        if len(sys.argv) > 1:
            from aamr_pipeline.synth.generate import run_synth
            from aamr_pipeline.synth.scenarios import SynthOptions

            dataset = Path(tmp) / "ds"
            opts = SynthOptions(scenario="soergel", seed=7, speed_m_s=float(sys.argv[1]))
            run_synth(dataset, opts, load_named("laurel"), cfg)
        run_ingest(dataset, run, cfg)
        run_model(run, cfg)
        for plant in ("estimate", "truth"):
            out = sim.run_simulate(run, cfg, ccfg, plant=plant)["controllers"]
            traj, planes, truth, _ = sim._load(run, plant)
            ts = pd.read_parquet(run / "simulate" / "timeseries.parquet")
            t = ts[ts.controller == "std"].t.to_numpy()
            terrain = sim._along(t, traj, truth if truth is not None else planes)
            print(f"plant: {plant}")
            for name, s in out.items():
                g = ts[ts.controller == name]
                pred = predicted_beta(terrain, T, cfg.robot, g.d1.to_numpy(), g.d2.to_numpy())
                gap = np.degrees(np.abs(pred - g.beta.to_numpy())[8:-8])
                print(
                    f"  {name:<16} beta min {s['beta_min_deg']:6.2f} deg, dh "
                    f"{s['dh_max_m'] * 100:5.2f} cm; terrain-wrench beta min "
                    f"{np.degrees(pred.min()):6.2f} (legs' own"
                    f" accelerations: |diff| median {np.median(gap):.2f}, max {gap.max():.2f} deg)"
                )
            print(f"  2 x std = {2 * out['std']['beta_min_deg']:.2f} deg")
            for stroke in ((cfg.robot.stroke_min_m, cfg.robot.stroke_max_m), (0.2, 1.1)):
                robot = cfg.robot.model_copy(
                    update={"stroke_min_m": stroke[0], "stroke_max_m": stroke[1]}
                )
                for dh in (0.01, 0.02, 0.05):
                    t0 = time.perf_counter()
                    c = stability_ceiling(terrain, T, robot, dh)
                    el = time.perf_counter() - t0
                    fine = stability_ceiling(terrain, T, robot, dh, cells_per_step=2)
                    print(
                        f"  stroke [{stroke[0]:.2f}, {stroke[1]:.2f}] m, |dh| <= {dh * 100:.0f} cm:"
                        f" ceiling {np.degrees(c['beta_min_rad']):6.2f} deg at l = "
                        f"{terrain['l'][c['k']]:.2f} m ({el:.2f} s; half lattice "
                        f"{np.degrees(fine['beta_min_rad']):6.2f})"
                    )


if __name__ == "__main__":
    main()
