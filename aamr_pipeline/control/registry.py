"""The simulator's choices: the controllers it runs (one entry each, the one owner of
their names), what they preview and what the plant rides on.

An entry gives the controller's name (as ``--controllers`` and summary.json spell it),
the objective it serves (``orientation`` or ``stability``; ``std`` serves both as the
baseline), the name Table 1 prints, its colour in every view, and where its class lives
(imported only when the controller is made). The CLI's choices, the simulator's
validation, Table 1's columns, the recording's colours, the report's figure groups and
the batch's columns all read this table. Light to import: no numerics.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from enum import StrEnum


class Preview(StrEnum):
    """What terrain ahead a controller previews: all of it (``oracle``) or only what the
    laser had seen by each step (``sensor``: planes' ``observed_at``)."""

    oracle = "oracle"
    sensor = "sensor"


class Plant(StrEnum):
    """The terrain the robot is simulated on: the model's estimate of theta(l), or a
    synthetic dataset's true planes (the controllers still preview the estimate)."""

    estimate = "estimate"
    truth = "truth"


@dataclass(frozen=True)
class ControllerSpec:
    name: str
    objectives: tuple[str, ...]
    display: str
    colour: tuple[int, int, int]  # 0-255 RGB
    cls: str  # "module:Class", constructed as Class(objective, ControllersConfig, Preview)
    objective: str  # the objective the class is built for (its cost, eq 25 or eq 26)


# The paper's columns, left to right: each objective's P beside its PFC. Colours: hues at
# least 45 degrees apart (tests/test_table1.py: orange 28, blue 205, purple 271, green
# 120); std is the one without a hue, a mid grey that reads on the viewer's dark
# background and on white figures alike.
REGISTRY: dict[str, ControllerSpec] = {
    s.name: s
    for s in (
        ControllerSpec(
            "std",
            ("orientation", "stability"),
            "std",
            (140, 140, 140),
            "aamr_pipeline.control.controllers:Standard",
            "orientation",
        ),
        ControllerSpec(
            "p-orientation",
            ("orientation",),
            "P orientation",
            (255, 127, 14),
            "aamr_pipeline.control.controllers:Proportional",
            "orientation",
        ),
        ControllerSpec(
            "pfc-orientation",
            ("orientation",),
            "PFC h&o",
            (31, 119, 180),
            "aamr_pipeline.control.pfc:PFC",
            "orientation",
        ),
        ControllerSpec(
            "p-stability",
            ("stability",),
            "P stability",
            (148, 103, 189),
            "aamr_pipeline.control.controllers:Proportional",
            "stability",
        ),
        ControllerSpec(
            "pfc-stability",
            ("stability",),
            "PFC h&s",
            (44, 160, 44),
            "aamr_pipeline.control.pfc:PFC",
            "stability",
        ),
    )
}
CONTROLLERS = tuple(REGISTRY)


def check_names(names) -> list[str]:
    """``names`` (all controllers when empty or None), each checked against the
    registry; ValueError names the unknown one and the choices."""
    if names is None:
        return list(CONTROLLERS)
    names = [n.strip() for n in names]
    if not names or any(not n for n in names):
        raise ValueError(f"an empty controller name; choose from {', '.join(CONTROLLERS)}")
    for n in names:
        if n not in REGISTRY:
            raise ValueError(f"unknown controller {n!r}; choose from {', '.join(CONTROLLERS)}")
    return list(dict.fromkeys(names))


def make(name: str, cfg, preview: Preview | str = Preview.oracle):
    """A new controller ``name`` configured by ``cfg`` (ControllersConfig)."""
    spec = REGISTRY[check_names([name])[0]]
    module, cls = spec.cls.split(":")
    return getattr(importlib.import_module(module), cls)(spec.objective, cfg, Preview(preview))


def serving(objective: str) -> list[str]:
    """The controllers shown for ``objective`` (the report's figure groups)."""
    return [n for n, s in REGISTRY.items() if objective in s.objectives]
