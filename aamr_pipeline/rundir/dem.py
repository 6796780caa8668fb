"""dem.npz, the ground grid of the model stage: one schema for one grid or many tiles."""

from __future__ import annotations

import contextlib
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..io import npz_writer
from .contract import DEM_LAYERS


def save_dem(path: Path, tiles: list[dict[str, np.ndarray]], cell_m: float, l_ranges) -> None:
    """dem.npz: ``tiles`` (count), ``cell`` (m), ``tile_l_range`` (tiles, 2; NaN for a
    single grid over the whole run) and per tile k the layers DEM_LAYERS as
    ``NAME_kkk``: heights (float64, NaN where no ground), counts (int32 returns per
    cell), spread (float32 highest minus lowest return), valid (bool), label (uint8,
    model.ground.LABEL_NAMES), origin (x0, y0 of cell (0, 0)'s centre, m)."""
    with dem_writer(path, cell_m, l_ranges) as add:
        for k, t in enumerate(tiles):
            add(k, t)


@contextlib.contextmanager
def dem_writer(path: Path, cell_m: float, l_ranges) -> Iterator:
    """:func:`save_dem` tile by tile, the same bytes: yields ``add(k, layers)`` for the
    tiles k = 0, 1, ... in order (one l range each in ``l_ranges``)."""
    n = len(l_ranges)
    with npz_writer(path) as put:
        put("tiles", np.array(n))
        put("cell", np.array(float(cell_m)))
        put("tile_l_range", np.array(l_ranges, dtype=float).reshape(n, 2))

        def add(k: int, layers: dict[str, np.ndarray]) -> None:
            for name in DEM_LAYERS:
                put(f"{name}_{k:03d}", np.asarray(layers[name]))

        yield add


def load_dem(path: Path) -> list[dict[str, np.ndarray | float]]:
    """The tiles of a dem.npz (:func:`save_dem`), each a dict of DEM_LAYERS plus
    ``cell``."""
    try:
        with np.load(path, allow_pickle=False) as z:
            n, cell = int(z["tiles"]), float(z["cell"])
            return [
                {name: z[f"{name}_{k:03d}"] for name in DEM_LAYERS} | {"cell": cell}
                for k in range(n)
            ]
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise DataError(f"{path}: not a ground grid of this pipeline ({err})") from None
