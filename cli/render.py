"""What the commands print: a synthesised dataset, a calibration, an ingest, a model,
Table 1, a replay's latency, a batch, the body's modes."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from aamr_pipeline.results import (
        CalibrationResult,
        IngestResult,
        ModelResult,
        ReplayResult,
        SynthResult,
    )


def render_synth(out: Path, summary: SynthResult):
    from rich.table import Table

    table = Table(title=f"aamr synth -> {out}", show_header=False)
    for key in (
        "scenario",
        "seed",
        "noise",
        "duration_s",
        "path_length_m",
        "scans",
        "returns",
        "roll_peak_deg",
        "roll_peak_l_m",
        "ground_ahead_of_laser_m",
    ):
        v = getattr(summary, key)
        table.add_row(key, f"{v:.3f}" if isinstance(v, float) else str(v))
    table.add_row("labels", ", ".join(f"{k} {v}" for k, v in summary.labels.items()))
    table.add_row("time", f"{summary.timings['total_s']:.1f} s")
    return table


CALIBRATED = (  # calibration.json's entries: their rows' labels, unit and scale
    ("time_offset_s", ("clock offset",), "ms", 1e3),
    ("mount_rpy_deg", ("roll", "pitch", "yaw"), "deg", 1.0),
    ("mount_xyz_m", ("lever x", "lever y", "lever z"), "mm", 1e3),
)


def _listed(v) -> list:
    return v if isinstance(v, list) else [v]


def render_calibration(title: str, r: CalibrationResult):
    """Each parameter: stated, estimated, 1 sigma and whether the log constrains it."""
    from rich.table import Table

    table = Table(title=title)
    for col in ("parameter", "stated", "estimate", "1 sigma", "constrained"):
        table.add_column(col)
    for key, labels, unit, f in CALIBRATED:
        e = getattr(r, key)
        rows = zip(
            *(_listed(v) for v in (e["value"], e["stated"], e["sigma"])),
            _listed(e["estimated"]),
            _listed(e["constrained"]),
            strict=True,
        )
        for label, (v, st, sg, est, ok) in zip(labels, rows, strict=True):
            table.add_row(
                f"{label} ({unit})",
                f"{st * f:.4f}",
                f"{v * f:.4f}" if ok else "(stated)",
                f"{sg * f:.4f}" if sg is not None else "-",
                "yes" if ok else ("not estimated" if not est else "no"),
            )
    return table


def calibration_lines(r: CalibrationResult) -> list[str]:
    """The measure before and after, and the parameters the log does not constrain."""
    lines = []
    m = r.measure
    for when in ("before", "after"):
        v = m[when]["median_point_to_plane_m"]
        lines.append(
            f"{when}: median point-to-plane {v * 1e3:.2f} mm over {m[when]['pairs']} pairs"
            if v is not None
            else f"{when}: no pairs"
        )
    for w in r.unconstrained:
        why = w.get("reason", "the log does not constrain them")
        lines.append(
            f"unconstrained: {', '.join(w['parameters'])} ({why}; left at their stated values)"
        )
    return lines


def render_ingest(title: str, m: IngestResult):
    """The counts, the passes' agreement, the time and the warnings of an ingest."""
    from rich.table import Table

    table = Table(title=title, show_header=False)
    c = m.counts
    table.add_row("scans / beams", f"{c['scans']} / {c['beams']}")
    table.add_row("points", str(c["points"]))
    table.add_row("dropped", ", ".join(f"{k} {v}" for k, v in c["dropped"].items() if v) or "none")
    agree = m.consistency
    table.add_row(
        "consistency",
        f"median point-to-plane {agree['median_point_to_plane_m'] * 1e3:.1f} mm between "
        f"passes ({agree['pairs']} pairs)"
        if agree["median_point_to_plane_m"] is not None
        else "no overlapping passes to compare",
    )
    table.add_row(
        "time",
        f"{m.timings['total_s']:.1f} s "
        f"({m.throughput['end_to_end_points_per_s'] / 1e6:.2f} M points/s)",
    )
    for w in m.warnings:
        table.add_row("warning", w)
    return table


def render_model(title: str, m: ModelResult):
    """The ground model's cells, the mesh, the planes, the time and the warnings."""
    from rich.table import Table

    table = Table(title=title, show_header=False)
    table.add_row("ground cells", ", ".join(f"{k} {v}" for k, v in m.dem["cells"].items()))
    me = m.mesh
    table.add_row(
        "mesh",
        f"{me['triangles_full']} -> {me['triangles_simplified']} triangles, "
        f"vertical RMS {me['vertical_rms_m'] * 100:.2f} cm, "
        f"max {me['vertical_max_m'] * 100:.1f} cm",
    )
    table.add_row("planes", f"{m.planes['valid']} valid of {m.planes['count']}")
    table.add_row("time", f"{m.timings['total_s']:.1f} s")
    for w in m.warnings:
        table.add_row("warning", w)
    return table


def render_table1(console, controllers: dict, title: str, paper: bool):
    """Table 1 in the paper's columns as one rich renderable laid out for ``console``'s
    width. With ``paper`` (the dataset reproduces the paper's experiment): ours beside
    the paper's, cells on one line where they fit, else ours over the paper's, so that
    the columns' names are never cut, and the shape ratios against the paper's. Without:
    ours, and each controller's change against std."""
    from rich.console import Group
    from rich.measure import Measurement

    from aamr_pipeline import table1 as t1

    names, rows = t1.table1_cells(controllers, paper=paper)

    def width(renderable, room: int) -> int:
        return Measurement.get(console, console.options.update_width(room), renderable).maximum

    sep = " " if width(_table1_cells(title, names, rows, " "), 10_000) <= console.width else "\n"
    room = min(console.width, width(_table1_cells(title, names, rows, sep), console.width))
    table = _table1_cells(title, names, rows, sep, _table1_caption(names, paper, room))
    if paper:
        return Group(table, _ratios_table(controllers))
    against = _changes_table(controllers)
    return table if against is None else Group(table, against)


def _table1_cells(title: str, names, rows, sep: str, caption: str | None = None):
    """Table 1's table: ours, and the paper's beside it (``sep`` " ") or under it ("\n")."""
    from rich.table import Table
    from rich.text import Text

    from aamr_pipeline import table1 as t1

    def cell(ours: str, paper: str | None) -> Text:
        text = Text(ours)
        if paper is not None:
            text.append(f"{sep}({paper})", style="dim")
        return text

    table = Table(title=title, caption=caption)
    # Only the row labels may wrap: a controller column is never narrower than its name.
    table.add_column("", overflow="fold")
    for n in names:
        name = t1.display_name(n)
        table.add_column(name, justify="right", no_wrap=True, min_width=len(name))
    for label, cells in rows:
        table.add_row(label, *(cell(o, p) for o, p in cells))
    return table


def _table1_caption(names, paper: bool, room: int) -> str:
    """The caption says which --controllers name each column is; packed here, a pair per
    piece, in lines of ``room`` characters, because rich would wrap it at any space,
    inside "P stability" too."""
    from aamr_pipeline import table1 as t1

    first = "ours (the paper's)" if paper else "this run's controllers"
    pieces = [first] + [p for p in t1.legend(names).split("; ") if p]
    lines = [pieces[0]]
    for p in pieces[1:]:
        if len(lines[-1]) + 2 + len(p) + 1 <= room:  # with the ";" a next line adds
            lines[-1] += f"; {p}"
        else:
            lines[-1] += ";"
            lines.append(p)
    return "\n".join(lines)


def _ratios_table(controllers: dict):
    """The shape of Table 1: its ratios, ours and the paper's."""
    from rich.table import Table

    from aamr_pipeline import table1 as t1

    ratios = Table(title="shape of Table 1 (ratios)")
    ratios.add_column("", overflow="fold")
    ratios.add_column("ours", justify="right", no_wrap=True)
    ratios.add_column("paper", justify="right", no_wrap=True)
    for r in t1.shape_ratios(controllers):
        ratios.add_row(r.label, t1.ratio_text(r.ours), t1.ratio_text(r.paper))
    return ratios


def _changes_table(controllers: dict):
    """Each controller's change against std (None without another controller)."""
    from rich.table import Table

    from aamr_pipeline import table1 as t1

    others, changes = t1.changes(controllers)
    if not others:
        return None
    against = Table(
        title="change against std (%)",
        caption="beta min's is the stability increment",
    )
    against.add_column("", overflow="fold")
    for n in others:
        name = t1.display_name(n)
        against.add_column(name, justify="right", no_wrap=True, min_width=len(name))
    for label, cells in changes:
        against.add_row(label, *cells)
    return against


def render_latency(s: ReplayResult, title: str):
    """Each step of the replay's loop: its cycles and latencies."""
    from rich.table import Table

    from aamr_pipeline.replay.run import REPORTED

    table = Table(title=title)
    for col in ("step", "cycles", "median ms", "p99 ms", "max ms"):
        table.add_column(col, justify="left" if col == "step" else "right")
    for step in REPORTED:
        v = s.latency[step]
        if v["n"]:
            table.add_row(
                step.replace("_", " "),
                str(v["n"]),
                f"{v['median_ms']:.2f}",
                f"{v['p99_ms']:.2f}",
                f"{v['max_ms']:.2f}",
            )
    return table


def replay_line(s: ReplayResult) -> str:
    """The deadlines missed, the ground model's updates, the real-time factor, the memory."""
    lat = s.latency
    return (
        f"cycles past the {lat['deadline_ms']:.0f} ms deadline: {lat['cycles_past_deadline']} "
        f"of {lat['cycles']}; ground updates {s.counts['ground_updates']} "
        f"({s.ground_processes} process{'es' if s.ground_processes > 1 else ''}), "
        f"{s.counts['updates_waited_for']} waited for; "
        f"real-time factor {s.real_time_factor:.1f}"
        + (f" (the loop alone {s.loop_real_time_factor:.1f})" if s.loop_real_time_factor else "")
        + f"; peak memory {s.peak_rss_mb:.0f} MB"
        + ("; the loop ran at real-time priority" if s.loop_scheduling == "fifo" else "")
    )


def render_batch(out: Path, rows: list[dict]):
    """One row per dataset: its status, time and three of Table 1's cells."""
    from rich.table import Table

    table = Table(title=f"aamr batch -> {out} (batch.csv)")
    for col in (
        "dataset",
        "status",
        "seconds",
        "std roll max",
        "pfc-orient. roll max",
        "pfc-stab. beta min",
        "error",
    ):
        table.add_column(col)
    for r in rows:
        c = r.get("controllers", {})
        f = lambda n, k, c=c: f"{c[n][k]:.1f}" if n in c else "–"  # noqa: E731
        table.add_row(
            Path(r["dataset"]).name,
            r["status"],
            f"{r['seconds']:.1f}",
            f("std", "roll_max_deg"),
            f("pfc-orientation", "roll_max_deg"),
            f("pfc-stability", "beta_min_deg"),
            r["error"].splitlines()[0] if r["error"] else "",
        )
    return table


def render_body_modes(cfg) -> str:
    """The body's modes as the contact model uses them, and those [tyres] gives (as TOML
    comments): derived natural frequencies and damping ratios."""
    from aamr_pipeline.robot.tyres import TyreError, describe, tyre_modes

    lines = [f"# the body's modes (contact.model = {cfg.contact.model!r}):"]
    for m in ("heave", "roll", "pitch"):
        f, z, gain, _ = cfg.contact.mode_terms(m)
        lean = f", static gain {gain:.3g}" if m != "heave" and cfg.contact.model == "tyres" else ""
        lines.append(f"#   {m}: {f:.3g} Hz, damping ratio {z:.3g}{lean}")
    lines.append(f"#   contact patch {cfg.contact.patch_m():.3g} m")
    if cfg.contact.model != "tyres":
        try:
            tm = tyre_modes(cfg.robot, cfg.footprint, cfg.tyres)
        except TyreError as err:
            lines.append(f"# [tyres] would not carry the body: {err}")
        else:
            lines.append("# [tyres] would give (contact.model = 'tyres'):")
            lines += [f"#   {s}" for s in describe(tm)]
    else:
        lines += [f"#   {s}" for s in describe(cfg.contact.tyres)[3:]]
    return "\n".join(lines) + "\n"
