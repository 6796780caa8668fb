"""The values `aamr init` chooses for dataset.toml, and the file's text."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from ..timebase import GPS_EPOCH_UNIX_S, SECONDS_PER_WEEK, leap_seconds_at
from .init_logs import Found


@dataclass
class Choice:
    """The topics and values chosen for dataset.toml, each with where it came from."""

    values: dict = field(default_factory=dict)  # (section, key) -> value
    notes: dict = field(default_factory=dict)  # (section, key) -> comment
    missing: dict = field(default_factory=dict)  # (section, key) -> why it is needed
    messages: list[str] = field(default_factory=list)

    def set(self, section: str, key: str, value, note: str = "") -> None:
        self.values[(section, key)] = value
        if note:
            self.notes[(section, key)] = note


def _week(c: Choice, t0: float, what: str) -> None:
    """[time] gps_week and leap_seconds_s at a UNIX stamp."""
    leap = leap_seconds_at(t0)
    week = int((t0 - GPS_EPOCH_UNIX_S + leap) // SECONDS_PER_WEEK)
    c.set("time", "gps_week", week, f"read: the week of {what}")
    c.set("time", "leap_seconds_s", leap, "read: GPS - UTC at that date")


def _fov(d: dict) -> float:
    """The field of view of a scan's beams: (n - 1) steps, or a whole turn when n steps
    make one (a 360 deg scanner's last beam is not its first again)."""
    inc = abs(d["angle_increment_deg"])
    span = (d["beams"] - 1) * inc
    return 360.0 if span + inc >= 360.0 - 1e-3 else round(span, 4)


# --------------------------------------------------------------------------- writing
SECTIONS = (
    "dataset",
    "frame.enu_origin",
    "time",
    "ins",
    "laser",
    "analysis",
    "sensors.vehicle",
    "sensors.ins",
    "sensors.laser",
)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(v)


def render(c: Choice, found: Found, root: Path) -> str:
    """dataset.toml's text: every value with where it came from, the values no log
    states left commented out with what they are."""
    lines = [
        "# Written by `aamr init` from the logs of this folder. A value marked",
        '# "assumption" was not read from the data: check it. A key left commented out',
        "# is one no log states: ingest refuses the dataset until it is given.",
        "# The topics found:",
    ]
    lines += [f"#   {t.line()}" for t in found.topics.values()]
    rel = found.path.relative_to(root).as_posix()
    c.values.setdefault(("ins", "path"), rel)
    c.values.setdefault(("laser", "path"), rel)
    c.set("dataset", "name", root.resolve().name)
    for section in SECTIONS:
        keys = [k for s, k in c.values if s == section]
        absent = [k for s, k in c.missing if s == section]
        if not keys and not absent:
            continue
        lines += ["", f"[{section}]"]
        for k in keys:
            note = c.notes.get((section, k))
            lines.append(
                f"{k} = {_value(c.values[(section, k)])}" + (f"  # {note}" if note else "")
            )
        for k in absent:
            lines.append(f"# {k} = ...  # not stated: {c.missing[(section, k)]}")
    return "\n".join(lines) + "\n"
