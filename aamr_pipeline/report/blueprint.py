"""The layout the report's recording opens in (its default blueprint).

Left: a tab per controller, each a 3D view of the terrain with that controller's robot
and its coincident points only (the robots drive the same lane: drawn together they
hide each other), its camera behind the robot at the event; under it, Table 1. Right:
the time series, one unit per panel. The viewer opens on the ``event`` timeline, which
holds the moving rows within the event (std's beta minimum) +- EVENT_WINDOW_S again
(recording.py): a blueprint cannot place the time cursor, and the viewer starts at the
active timeline's first time, so the robots are in frame when it opens. Every panel
shows that window; the time panel loops over it. The ``time`` and ``distance``
timelines hold the whole run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..frames import euler_to_matrix
from ..table1 import display_name

# (entity under plots/, panel title, legend shown): one unit per panel. The legs' panels
# hold two series per controller, ten names that their panel cannot show whole: they
# have no legend, their colours are the controllers' of the other panels.
PLOT_PANELS = (
    ("roll", "roll (deg)", True),
    ("beta", "beta (deg)", True),
    ("dgamma", "dgamma (deg)", True),
    ("cost", "cost J", True),
    ("legs/d", "legs d (m): d1 thin, d2 thick", False),
    ("legs/u", "legs u (m/s): u1 thin, u2 thick", False),
)
EVENT_WINDOW_S = 1.5  # the event timeline holds the event +- this
EVENT_TIMELINE = "event"
# The plots' time axis runs this far past the event's window (a fraction of it): the
# legends, a third of a panel wide, sit in that margin, over no curve.
LEGEND_MARGIN = 0.5
# Where the camera sits relative to the robot at the event, in its heading frame
# (forward, left, up; m): behind and to the left, above, so that the bank's roll shows,
# and far enough behind that the robot is in frame from the window's start (some 2 m
# behind the event at the sample's 1.5 m/s).
EYE_OFFSET = (-5.0, 2.2, 2.0)


@dataclass(frozen=True)
class Event:
    """The moment the viewer opens on: ``t`` on the ``time`` timeline (s since the first
    INS record), and each controller's body position and heading (yaw, rad) then."""

    t: float
    positions: dict[str, np.ndarray]
    yaws: dict[str, float]


def find_event(ts: pd.DataFrame, controllers: list[str], t_ref: float) -> Event:
    """The time of std's beta minimum (the first controller's, without std), and every
    controller's simulated pose at the step nearest it."""
    ref = "std" if "std" in controllers else controllers[0]
    s = ts[ts.controller == ref]
    t = float(s.t.to_numpy()[int(np.nanargmin(s.beta.to_numpy()))])
    positions, yaws = {}, {}
    for name in controllers:
        c = ts[ts.controller == name]
        i = int(np.argmin(np.abs(c.t.to_numpy() - t)))
        positions[name] = c[["x", "y", "z"]].to_numpy()[i]
        yaws[name] = float(c.yaw.to_numpy()[i])
    return Event(t - t_ref, positions, yaws)


def eye_position(target: np.ndarray, yaw: float) -> np.ndarray:
    """The camera's position for a robot at ``target`` heading ``yaw``."""
    R = euler_to_matrix(np.zeros(1), np.zeros(1), np.array([yaw]))[0]
    return np.asarray(target, float) + R @ np.asarray(EYE_OFFSET)


def robot_view(name: str, event: Event):
    """The 3D tab of one controller: the terrain, its robot and its coincident points."""
    import rerun.blueprint as rrb

    target = event.positions[name]
    return rrb.Spatial3DView(
        origin="world",
        name=display_name(name),
        contents=[
            "+ /world/**",
            "- /world/robot/**",
            "- /world/coincident/**",
            f"+ /world/robot/{name}/**",
            f"+ /world/coincident/{name}/**",
        ],
        eye_controls=rrb.EyeControls3D(
            position=eye_position(target, event.yaws[name]),
            look_target=target,
            eye_up=(0.0, 0.0, 1.0),
        ),
    )


def _plot(origin: str, title: str, legend: bool, t0: float, t1: float):
    import rerun as rr
    import rerun.blueprint as rrb

    end = t1 + LEGEND_MARGIN * (t1 - t0)
    return rrb.TimeSeriesView(
        origin=f"plots/{origin}",
        name=title,
        axis_x=rrb.TimeAxis(
            view_range=rr.TimeRange(
                start=rr.TimeRangeBoundary.absolute(seconds=t0),
                end=rr.TimeRangeBoundary.absolute(seconds=end),
            ),
        ),
        plot_legend=rrb.PlotLegend(corner=rrb.components.Corner2D.RightTop, visible=legend),
    )


def event_span(event: Event, t0: float, t1: float) -> tuple[float, float]:
    """The event's window on ``time`` (s), within the simulated interval [t0, t1]."""
    return max(t0, event.t - EVENT_WINDOW_S), min(t1, event.t + EVENT_WINDOW_S)


def blueprint(controllers: list[str], event: Event, t0: float, t1: float):
    """The default blueprint; ``t0``, ``t1``: the simulated interval on ``time``."""
    import rerun.blueprint as rrb

    lo, hi = event_span(event, t0, t1)
    robots = rrb.Tabs(*(robot_view(n, event) for n in controllers), active_tab=0)
    plots = rrb.Grid(*(_plot(*panel, lo, hi) for panel in PLOT_PANELS), grid_columns=2)
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                robots,
                rrb.TextDocumentView(origin="summary", name="Table 1"),
                row_shares=[1, 1],  # Table 1 whole, on a 1000-pixel-high window
            ),
            plots,
            column_shares=[1, 1],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(
            state="collapsed",
            timeline=EVENT_TIMELINE,
            play_state="playing",
            loop_mode="selection",
            time_selection=rrb.components.AbsoluteTimeRange(min=_seconds(lo), max=_seconds(hi)),
        ),
    )


def _seconds(t: float):
    import rerun as rr

    return rr.TimeInt(seconds=t)
