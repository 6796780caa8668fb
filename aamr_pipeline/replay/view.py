"""The replay as a Rerun recording, written as it plays: RUN/replay/recording.rrd, and
streamed live to a viewer with ``--view`` (a native viewer spawned) or ``--web`` (the
web viewer served on 127.0.0.1).

What it holds, on the report's timelines (``time`` from the log's start, ``distance``
in mm of l) and in the report's layout (a 3D view beside the time series): the cloud
as it grows (a layer per second of scans, every third return), the ground grid of the
last update (every other node), the planes known ahead of the robot, the robot on the
plane known under it (body and legs; the body's motion on its tyres is
simulate.evaluate's, in timeseries.parquet), the PFC's coincident points, and the
latency of every step (plots/latency: the loop's; plots/ground: the ground model's
updates, 50-100 times longer, on a plot of their own).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..control.registry import REGISTRY

WEB_PORT = 9090  # the web viewer's, as `aamr view --web` serves it
SERIES_EVERY = 10  # control steps whose values (series and 3D) go in one call (0.2 s)


def check_live(live: str | None) -> None:
    """A native viewer (``live`` "view") needs a display."""
    import os

    if live == "view" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        from ..errors import DataError

        raise DataError(
            "--view: no display to open the Rerun viewer on (DISPLAY and "
            "WAYLAND_DISPLAY unset); use --web on a headless machine"
        )


_FRAMES = ("robot", "legs", "planes", "coincident")  # ReplayView._flush_frames


def _colour(name: str):
    return REGISTRY[name].colour if name in REGISTRY else (200, 200, 200)


def _layout(rrb):
    """The recording's layout: the 3D view and the summary beside the time series."""
    plots = [
        rrb.TimeSeriesView(origin="plots/latency", name="the loop's latency (ms)"),
        rrb.TimeSeriesView(
            origin="plots/ground", name="the ground model's update, in its process (ms)"
        ),
        rrb.TimeSeriesView(origin="plots/roll", name="body roll on the plane known (deg)"),
        rrb.TimeSeriesView(origin="plots/legs", name="legs d (m)"),
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="ground and robot, online"),
                rrb.TextDocumentView(origin="summary", name="replay"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(*plots),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class ReplayView:
    """One replay's recording: ``path`` (the .rrd written), ``live`` None, "view" or
    "web"."""

    def __init__(self, path: Path, name: str, live: str | None, width_m: float, t_ref: float):
        import rerun as rr
        import rerun.blueprint as rrb
        from scipy.spatial.transform import Rotation

        from ..report.recording import height_colours

        self.rr, self._heights, self._rotation = rr, height_colours, Rotation
        self.rec = rr.RecordingStream("aamr-pipeline", recording_id=f"replay:{name}")
        self.blueprint = _layout(rrb)
        self._connect(path, live)
        self.width_m, self.t_ref = width_m, t_ref
        self.viewer_lost = False
        self._layer = -1
        self._layer_pts: list[np.ndarray] = []
        self._t, self._l_mm = 0.0, 0
        self._series: dict[str, list] = {}
        self._frames: dict[str, list] = {k: [] for k in _FRAMES}
        self._steps = 0
        self._log_looks(name, width_m)
        self.name = name

    def _connect(self, path: Path, live: str | None) -> None:
        """The recording's sinks: the file at ``path``, and the native viewer spawned
        (``live`` "view") or the web viewer served (``live`` "web", at ``web_url``)."""
        import rerun as rr

        sinks: list[rr.FileSink | rr.GrpcSink | rr.GrpcServerSink] = [rr.FileSink(str(path))]
        self.url: str | None = None
        if live == "view":
            check_live(live)
            self.rec.spawn(connect=False, default_blueprint=self.blueprint)
            sinks.append(rr.GrpcSink())
        elif live == "web":
            server = rr.GrpcServerSink(bind_ip="127.0.0.1")
            sinks.append(server)
            self.url = server.uri
        self.rec.set_sinks(*sinks, default_blueprint=self.blueprint)
        if live == "web":
            from urllib.parse import quote

            assert self.url is not None  # the server sink's, above
            rr.serve_web_viewer(web_port=WEB_PORT, connect_to=self.url, open_browser=False)
            self.web_url = f"http://127.0.0.1:{WEB_PORT}/?url={quote(self.url, safe='')}"

    def _log_looks(self, name: str, width_m: float) -> None:
        """The static entities: the world's axes, the plots' series, the robot's body
        and the looks of the frames each step sends."""
        rr, rec = self.rr, self.rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for step, rgb in (
            ("registration", (31, 119, 180)),
            ("theta", (44, 160, 44)),
            ("controller", (214, 39, 40)),
        ):
            rec.log(f"plots/latency/{step}", rr.SeriesLines(colors=rgb, names=step), static=True)
        rec.log(
            "plots/ground/update",
            rr.SeriesPoints(colors=(140, 86, 75), names="grid + planes refitted"),
            static=True,
        )
        rgb = _colour(name)
        rec.log(f"plots/roll/{name}", rr.SeriesLines(colors=rgb, names=f"{name} roll"), static=True)
        for leg in ("d1", "d2"):
            rec.log(f"plots/legs/{leg}", rr.SeriesLines(names=leg), static=True)
        rec.log(
            "world/robot/body",
            rr.Boxes3D(half_sizes=[[0.35, width_m / 2, 0.08]], colors=rgb),
            static=True,
        )
        # The frames' constant looks, once: each step sends its geometry alone.
        rec.log("world/robot/legs", rr.LineStrips3D.from_fields(colors=rgb), static=True)
        rec.log(
            "world/planes_ahead", rr.LineStrips3D.from_fields(colors=(255, 200, 0)), static=True
        )
        rec.log("world/coincident", rr.Points3D.from_fields(radii=0.05, colors=rgb), static=True)

    def at(self, t: float, l: float) -> None:
        self._t, self._l_mm = t - self.t_ref, int(round(l * 1000))
        self.rec.set_time("time", duration=self._t)
        self.rec.set_time("distance", sequence=self._l_mm)

    def _scalar(self, entity: str, value: float) -> None:
        """A time series' value at the current time, sent with the next SERIES_EVERY
        steps' in one call (send_columns): one log call per value cost the loop more
        than its controller step."""
        self._series.setdefault(entity, []).append((self._t, self._l_mm, value))

    def _flush_series(self) -> None:
        rr = self.rr
        for entity, rows in self._series.items():
            if rows:
                t, l, v = zip(*rows, strict=True)
                self.rec.send_columns(
                    entity, indexes=self._indexes(t, l), columns=rr.Scalars.columns(scalars=v)
                )
        self._series = {}
        self._flush_frames()
        self._steps = 0

    def _indexes(self, t, l) -> list:
        rr = self.rr
        return [rr.TimeColumn("time", duration=t), rr.TimeColumn("distance", sequence=l)]

    def _flush_frames(self) -> None:
        """The robot, its legs, the planes ahead and the coincident points of the steps
        since the last flush, an entity at a time (send_columns): logged one by one they
        cost a step 1.9 ms, the robot's pose from its matrix 1.2 ms of it."""
        rr, rec, f, Rotation = self.rr, self.rec, self._frames, self._rotation
        if rows := f["robot"]:
            t, l, p, R = zip(*rows, strict=True)
            rec.send_columns(
                "world/robot",
                indexes=self._indexes(t, l),
                columns=rr.Transform3D.columns(
                    translation=np.stack(p), quaternion=Rotation.from_matrix(np.stack(R)).as_quat()
                ),
            )
        for key, entity in (("legs", "world/robot/legs"), ("planes", "world/planes_ahead")):
            if rows := f[key]:
                t, l, strip = zip(*rows, strict=True)
                columns = rr.LineStrips3D.columns(strips=list(strip)).partition([1] * len(strip))
                rec.send_columns(entity, indexes=self._indexes(t, l), columns=columns)
        if rows := f["coincident"]:
            t, l, pts = zip(*rows, strict=True)
            columns = rr.Points3D.columns(positions=np.concatenate(pts)).partition(
                [len(q) for q in pts]
            )
            rec.send_columns("world/coincident", indexes=self._indexes(t, l), columns=columns)
        self._frames = {k: [] for k in _FRAMES}

    def scans(self, t: float, points: dict) -> None:
        """Registered returns: one layer of the cloud per second of log."""
        layer = int(np.floor(t - self.t_ref))
        self._layer_pts.append(
            np.column_stack([points["x"][::3], points["y"][::3], points["z"][::3]])
        )
        if layer != self._layer:
            self._flush_layer()
            self._layer = layer

    def _flush_layer(self) -> None:
        if not self._layer_pts:
            return
        p = np.concatenate(self._layer_pts)
        self._layer_pts = []
        if p.size:
            self.rec.log(
                f"world/cloud/{max(self._layer, 0):05d}",
                self.rr.Points3D(p, colors=self._heights(p[:, 2]), radii=0.01),
            )

    def ground(self, g) -> None:
        """The grid of the last update (a HeightGrid, replay.worker.view_grid: every
        other node), its valid nodes as points coloured by height."""
        X, Y = g.node_xy()
        ok = g.valid_mask()
        if ok.any():
            z = g.heights[ok]
            self.rec.log(
                "world/ground",
                self.rr.Points3D(
                    np.column_stack([X[ok], Y[ok], z]),
                    colors=self._heights(z),
                    radii=0.4 * g.cell_m,
                ),
            )

    def step(self, k, pose, d, planes_ahead, coincident, latency: dict) -> None:
        """One control step: the robot, the planes ahead, the coincident points and the
        latencies (ms)."""
        at, f = (self._t, self._l_mm), self._frames
        p, R = pose
        f["robot"].append((*at, np.array(p, dtype=float), np.array(R, dtype=float)))
        L = self.width_m
        legs = np.array([[0, L / 2, 0], [0, L / 2, -d[0]], [0, -L / 2, -d[1]], [0, -L / 2, 0]])
        f["legs"].append((*at, legs))
        if planes_ahead is not None and len(planes_ahead):
            f["planes"].append((*at, np.array(planes_ahead, dtype=float)))
        if coincident is not None and len(coincident):
            f["coincident"].append((*at, np.array(coincident, dtype=float).reshape(-1, 3)))
        for s, v in latency.items():
            if s != "ground":
                self._scalar(f"plots/latency/{s}", v * 1e3)
            elif v > 0:  # at the steps an update is used from, on a scale of its own
                self._scalar("plots/ground/update", v * 1e3)
        self._steps += 1
        if self._steps >= SERIES_EVERY:
            self._flush_series()

    def series(self, roll_deg: float, d) -> None:
        self._scalar(f"plots/roll/{self.name}", float(roll_deg))
        self._scalar("plots/legs/d1", float(d[0]))
        self._scalar("plots/legs/d2", float(d[1]))

    def close(self, summary_md: str, disconnect: bool = True) -> None:
        """The last layer and the summary; the recording complete (and, with
        ``disconnect`` False, still served until :meth:`disconnect`)."""
        self._flush_layer()
        self._flush_series()
        self.rec.log(
            "summary", self.rr.TextDocument(summary_md, media_type="text/markdown"), static=True
        )
        try:
            self.rec.flush()
        except RuntimeError:  # a viewer closed while it played; the file sink is whole
            self.viewer_lost = True
        if disconnect:
            self.disconnect()

    def disconnect(self) -> None:
        try:
            self.rec.disconnect()
        except RuntimeError:
            self.viewer_lost = True
