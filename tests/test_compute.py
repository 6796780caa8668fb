"""`[compute] kernels`: the one option that chooses the compiled kernels (numba) or the
NumPy code they are tested against, read by ingest's registration core, the ground
model's local planes and the PFC's step, in the stages and in the replay, and recorded
in the stages' manifests."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from aamr_pipeline.config import AamrConfig, ComputeConfig, load_named, validate_config
from aamr_pipeline.errors import ConfigError
from aamr_pipeline.ingest.run import run_ingest
from aamr_pipeline.model.core import ground_params
from aamr_pipeline.model.run import run_model
from aamr_pipeline.simulate.run import run_simulate
from tests.conftest import BUNDLED

CFG = load_named("aamr")
CCFG = load_named("controllers")


def with_kernels(kernels: str) -> AamrConfig:
    return CFG.model_copy(update={"compute": ComputeConfig(kernels=kernels)})


def test_the_default_is_compiled_and_the_option_is_checked():
    assert CFG.compute.kernels == "compiled" and AamrConfig().compute.kernels == "compiled"
    with pytest.raises(ConfigError, match="compute.kernels"):
        validate_config({"compute": {"kernels": "fast"}}, AamrConfig, "aamr.toml")


@pytest.mark.parametrize(("old", "kernels"), [(True, "compiled"), (False, "numpy")])
def test_the_deprecated_ingest_key_reads_as_the_option(old, kernels):
    with pytest.warns(DeprecationWarning, match="compute"):
        cfg = validate_config({"ingest": {"compiled_core": old}}, AamrConfig, "aamr.toml")
    assert cfg.compute.kernels == kernels
    with pytest.warns(DeprecationWarning):
        both = {"ingest": {"compiled_core": old}, "compute": {"kernels": "numpy"}}
        assert validate_config(both, AamrConfig, "aamr.toml").compute.kernels == "numpy"


def test_the_option_reaches_the_replay():
    """The replay's registration, ground model (its worker loads the compiled planes
    only with "compiled") and PFC read the config's option."""
    from aamr_pipeline.replay.control import online_context, online_controller

    t = np.arange(0.0, 4.0, 0.02)
    path = (t, t, np.zeros_like(t), np.zeros_like(t))
    for kernels in ("numpy", "compiled"):
        cfg = with_kernels(kernels)
        assert ground_params(cfg).kernels == kernels
        ctx = online_context(t, *path, cfg)
        assert ctx.kernels == kernels
        pfc = online_controller("pfc-stability", CCFG)
        pfc.reset(ctx, np.asarray(cfg.robot.d0_m))
        assert pfc.kernels == kernels


def test_numpy_and_compiled_give_the_same_run(tmp_path, monkeypatch):
    """The bundled sample ingested, modelled and simulated (the PFC h&s) once with
    kernels = "numpy" and once with "compiled": each stage ran the implementation asked
    for and recorded the option in its manifest; the same points (to 1e-9 m), the same
    theta(l) (the grids' planes to rounding) and the same legs (to 1e-9 m)."""
    import aamr_pipeline.ingest.run as ingest_run
    import aamr_pipeline.model.ground as ground
    from aamr_pipeline.control import pfc as pfc_module

    seen: dict[str, set] = {"ingest": set(), "planes": set(), "pfc": set()}
    register, planes = ingest_run.register_block, ground._local_planes

    def spy_register(block, reg, compiled=False):
        seen["ingest"].add(compiled)
        return register(block, reg, compiled=compiled)

    def spy_planes(bands, pidx, dx, dy, z, w, p, compiled=None):
        seen["planes"].add(p.kernels if compiled is None else compiled)
        return planes(bands, pidx, dx, dy, z, w, p, compiled)

    class SpyPFC(pfc_module.PFC):
        def solve(self, prob, u0=None):
            seen["pfc"].add(self.kernels)
            return super().solve(prob, u0)

    monkeypatch.setattr(ingest_run, "register_block", spy_register)
    monkeypatch.setattr(ground, "_local_planes", spy_planes)
    monkeypatch.setattr(pfc_module, "PFC", SpyPFC)
    out = {}
    for kernels in ("numpy", "compiled"):
        for v in seen.values():
            v.clear()
        cfg, run = with_kernels(kernels), tmp_path / kernels
        run_ingest(BUNDLED, run, cfg)
        run_model(run, cfg)
        run_simulate(run, cfg, CCFG, ["pfc-stability"])
        assert seen == {
            "ingest": {kernels == "compiled"},
            "planes": {kernels},
            "pfc": {kernels},
        }
        for stage in ("ingest", "model", "simulate"):
            man = json.loads((run / stage / "manifest.json").read_text())
            assert man["config"]["sections"]["compute"] == {"kernels": kernels}, stage
        out[kernels] = {
            "points": pd.read_parquet(run / "ingest" / "points.parquet"),
            "planes": pd.read_parquet(run / "model" / "planes.parquet"),
            "legs": pd.read_parquet(run / "simulate" / "timeseries.parquet"),
        }
    a, b = out["numpy"], out["compiled"]
    assert len(a["points"]) > 100_000
    for c in ("x", "y", "z", "t"):
        np.testing.assert_allclose(b["points"][c], a["points"][c], rtol=0, atol=1e-9)
    assert a["planes"].l.equals(b["planes"].l) and a["planes"].valid.equals(b["planes"].valid)
    for c in ("h", "roll", "pitch"):
        np.testing.assert_allclose(b["planes"][c], a["planes"][c], rtol=0, atol=1e-9)
    pa, pb = (x["legs"][x["legs"].controller == "pfc-stability"] for x in (a, b))
    assert len(pa) > 100 and len(pa) == len(pb)
    for c in ("d1", "d2"):
        np.testing.assert_allclose(pb[c], pa[c], rtol=0, atol=1e-9)
