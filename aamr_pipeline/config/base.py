"""The configuration's shared pieces: the folder of the default TOML files, the
annotated field types and the frozen, strict base model of every section."""

from __future__ import annotations

import importlib.resources
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field


def _config_dir() -> Path:
    """The folder of the default TOML files: the package data of ``aamr_pipeline.configs``
    (the repository's top-level configs/, installed under that name from a wheel and
    mapped to it by an editable install), or that configs/ itself when the source tree is
    imported without being installed. A source tree imported while another checkout is
    installed in editable mode (a second worktree on PYTHONPATH) reads its own configs/,
    never the other checkout's."""
    tree = Path(__file__).resolve().parent.parent.parent
    if (tree / "pyproject.toml").is_file() and (tree / "configs" / "aamr.toml").is_file():
        return tree / "configs"
    try:
        return Path(str(importlib.resources.files("aamr_pipeline.configs")))
    except ModuleNotFoundError:
        return tree / "configs"


CONFIG_DIR = _config_dir()

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
# A lever arm or mount offset on a vehicle: metres, within 20 m of its reference point
# (a value in millimetres is refused); boresight and mount angles in degrees.
Offset3 = Annotated[
    list[Annotated[float, Field(ge=-20.0, le=20.0)]], Field(min_length=3, max_length=3)
]
Angles3 = Annotated[
    list[Annotated[float, Field(ge=-180.0, le=180.0)]], Field(min_length=3, max_length=3)
]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
# A wheel of the robot's footprint: metres from the reference point, within 10 m.
Wheel2 = Annotated[
    list[Annotated[float, Field(ge=-10.0, le=10.0)]], Field(min_length=2, max_length=2)
]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
