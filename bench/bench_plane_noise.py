"""How far Table 1 moves when theta(l) moves a little: what an online ground model has to
reproduce of the model stage's planes for the replay's Table 1 to stay within 0.1 deg of
the offline one.

The bundled sample is ingested and modelled once. Its planes' roll and pitch are then
perturbed, and PFC h&s, PFC h&o and std simulated with the sensor preview (the replay's
equivalence), on:

- ``both``: the planes the controllers preview and the plant rides (an estimator of its
  own, offline);
- ``plant``: only those the plant rides (the planes under the robot);
- ``preview``: only those the controllers preview (the plant on the model's planes: an
  online model whose planes ahead are not yet the final ones).

Two kinds of perturbation, each at a few sizes (the RMS, in degrees) and seeds: white
(every 2 cm plane on its own, like an estimator's noise) and smooth (white noise
Gaussian-filtered over 0.25 m of l, scaled to the same RMS, like a slightly different
fit). For each: the largest change, over the seeds, of roll max, dgamma max and beta
min (degrees) of each controller against the unperturbed planes.

--quick: one size and one seed over the quick window.

Usage: python bench/bench_plane_noise.py [--quick] [--work DIR]
"""

from __future__ import annotations

import numpy as np
from benchkit import QUICK_WINDOW, fig, parser, prepared, record, work_dir
from scipy.ndimage import gaussian_filter1d

from aamr_pipeline.along import enveloped_planes, terrain_along
from aamr_pipeline.config import load_named
from aamr_pipeline.rundir import RunDir
from aamr_pipeline.simulate.run import (
    Options,
    Terrain,
    load_terrain,
    make_context,
    simulate_one,
    summarise,
    time_grid,
)

NAMES = ("pfc-stability", "pfc-orientation", "std")
METRICS = ("roll_max_deg", "dgamma_max_deg", "beta_min_deg")
SMOOTH_M = 0.25  # the smooth perturbation's Gaussian (sigma, m of l)


def table1(terrain: Terrain, cfg, ccfg) -> dict:
    t_grid = time_grid(terrain.traj, terrain.window, cfg.simulation.step_s)
    ctx = make_context(t_grid, terrain, cfg)
    plant = terrain_along(t_grid, terrain.traj, terrain.plant)
    series = {n: simulate_one(n, ctx, plant, cfg.robot, ccfg, "sensor") for n in NAMES}
    return summarise(series, cfg.robot)


def perturbed(planes, kind: str, rms_deg: float, rng, step_m: float):
    """``planes`` with roll and pitch moved by a perturbation of ``rms_deg``."""
    out = planes.copy()
    for c in ("roll", "pitch"):
        e = rng.standard_normal(len(out))
        if kind == "smooth":
            e = gaussian_filter1d(e, SMOOTH_M / step_m, mode="nearest")
            e /= np.sqrt(np.mean(e**2))
        out[c] = out[c] + np.radians(rms_deg) * e
    return out


def main() -> None:
    args = parser(__doc__).parse_args()
    cfg, ccfg = load_named("aamr"), load_named("controllers")
    sizes, seeds = ((0.005,), 1) if args.quick else ((0.001, 0.005, 0.02, 0.1), 3)
    with work_dir(args.work) as tmp:
        run = RunDir(prepared(tmp / "run", cfg, quick=args.quick))
        opts = Options.checked(
            list(NAMES), window=QUICK_WINDOW if args.quick else None, preview="sensor"
        )
        base = load_terrain(run, cfg, opts)
        planes = run.read_table("model/planes.parquet")
        step = float(np.median(np.diff(planes.l)))
        patch = cfg.contact.patch_m()
        ref = table1(base, cfg, ccfg)
        print(
            "largest change of roll max, dgamma max, beta min (deg) over "
            f"{seeds} seed(s), sensor preview"
        )
        print(
            f"  {'planes moved':<9} {'kind':<7} {'RMS deg':>8}  "
            + "  ".join(f"{n:>15}" for n in NAMES)
        )
        rng = np.random.default_rng(1)
        figures = []
        for target in ("both", "plant", "preview"):
            for kind in ("white", "smooth"):
                for rms in sizes:
                    worst = dict.fromkeys(NAMES, 0.0)
                    for _ in range(seeds):
                        moved = enveloped_planes(perturbed(planes, kind, rms, rng, step), patch)
                        seen = base.seen if target == "plant" else moved
                        plant = base.plant if target == "preview" else moved
                        t = Terrain(base.traj, seen, plant, base.window, base.inputs)
                        got = table1(t, cfg, ccfg)
                        for n in NAMES:
                            d = max(abs(got[n][m] - ref[n][m]) for m in METRICS)
                            worst[n] = max(worst[n], d)
                    print(
                        f"  {target:<9} {kind:<7} {rms:>8.3f}  "
                        + "  ".join(f"{worst[n]:>15.4f}" for n in NAMES)
                    )
                    what = f"Table 1's largest change, {kind} {rms:g}° RMS on the planes ({target})"
                    top = max(NAMES, key=worst.get)
                    figures.append(fig(what, worst[top], "°", note=f"{top}; {seeds} seed(s)"))
    record("bench_plane_noise", figures, quick=args.quick)


if __name__ == "__main__":
    main()
