"""docs/performance.md from the benches' recorded figures (bench/results/*.json, written
by benchkit.record): a line per figure, the bench that makes it, the machine, the
revision and date. `make bench` runs it after the benches.

Usage: python bench/performance.py [--check] [--results DIR] [--out FILE]
(--check: write nothing, exit 1 when FILE differs from the render)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from benchkit import RESULTS, ROOT, check_figure

DOC = ROOT / "docs" / "performance.md"
# What `make bench` leaves out: a bench that needs an argument naming data of its own.
BY_HAND = [
    ("bench/bench_export.py --run RUN", "a finished run directory (e.g. the 1 km run)"),
    ("bench/bench_replay.py --long DATASET", "a long dataset (e.g. the 1 km run)"),
    ("bench/bench_rosbag.py --bag DATASET", "ROS bags of your own (e.g. 10-minute ones)"),
]
# Units written against their number.
TIGHT = ("x", "%", "°")
INTRO = """\
# Performance

<!-- Written by bench/performance.py from bench/results/*.json: do not edit by hand. -->

A row is one figure: what was measured, the figure (beside the baseline it is compared
with in the same bench run, and their ratio, where it has one), the bench that measures
it, the machine it ran on (keys under the table) and the revision and date of the run.
Each bench records its figures in bench/results/<bench>.json; `make bench` runs the
benches and then `python bench/performance.py`, which writes this page from those files
(`--check` exits 1 where the page differs from them). A bench's `--quick` checks that it
runs and records nothing. Rows whose revision says *carried* were carried over from the
earlier hand-kept table; the bench's next run replaces its file with measured ones.
The 1 km run is `aamr synth --scenario random --seed 1 --length 1000` (11.2 M returns,
1013 m of ϑ(l)), the dataset bench/bench_ingest.py makes under runs/bench/.

`make bench` runs every bench in bench/ but these, which need data named on the command
line:
"""


def load(results: Path) -> list[dict]:
    """Every result file, in the order of their names, its figures checked."""
    out = []
    for path in sorted(results.glob("*.json")):
        doc = json.loads(path.read_text(encoding="utf-8"))
        for key in ("bench", "command", "machine", "date", "revision", "figures"):
            if key not in doc:
                raise ValueError(f"{path}: no {key}")
        doc["figures"] = [check_figure(f) for f in doc["figures"]]
        out.append(doc)
    return out


def number(v: int | float | str) -> str:
    """A figure's value as the table shows it: at most four significant digits, no
    exponent below a million."""
    if isinstance(v, str):
        return v
    if isinstance(v, int) or float(v).is_integer() and abs(v) >= 1000:
        return f"{int(v):,}".replace(",", " ")
    text = f"{v:.4g}"
    if "e" in text:
        text = f"{v:.4f}".rstrip("0").rstrip(".") if abs(v) < 1 else f"{v:.0f}"
    return text


def figure_cell(f: dict) -> str:
    """The figure, its baseline and ratio, and its note, in a few words."""
    gap = "" if f["unit"] in TIGHT else " "
    text = f"{number(f['value'])}{gap}{f['unit']}".rstrip()
    if "baseline" in f or "ratio" in f:
        against = [f"against {f['baseline']}"] if "baseline" in f else []
        if "ratio" in f:
            against.append(f"{number(f['ratio'])}x")
        text += f" ({': '.join(against)})"
    if "note" in f:
        text += f"; {f['note']}"
    return text


def machine_text(doc: dict) -> str:
    m = doc["machine"]
    if "description" in m:
        return m["description"]
    ram = f", {m['ram_gb']:g} GB RAM" if m.get("ram_gb") else ""
    return f"{m['cpu']}, {m['cores']} cores{ram}, {m['os']}, Python {m['python']}"


def render(docs: list[dict]) -> str:
    keys: dict[str, str] = {}  # a machine's text -> its key
    lines = [INTRO]
    lines += [f"- `{cmd}`: {why}" for cmd, why in BY_HAND]
    lines += ["", "| what | figure | bench | machine | revision, date |", "|---|---|---|---|---|"]
    for doc in docs:
        key = keys.setdefault(machine_text(doc), f"M{len(keys) + 1}")
        when = (
            f"{doc['revision']} (*carried*)"
            if doc.get("carried")
            else f"{doc['revision']}, {doc['date']}"
        )
        for f in doc["figures"]:
            lines.append(
                f"| {f['what']} | {figure_cell(f)} | `{doc['command']}` | {key} | {when} |"
            )
    lines += ["", "Machines:", ""]
    lines += [f"- {key}: {text}" for text, key in keys.items()]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--check", action="store_true", help="exit 1 if the page differs")
    ap.add_argument("--results", type=Path, default=RESULTS)
    ap.add_argument("--out", type=Path, default=DOC)
    args = ap.parse_args()
    text = render(load(args.results))
    if args.check:
        if not args.out.is_file() or args.out.read_text(encoding="utf-8") != text:
            sys.exit(f"{args.out}: differs from the render of {args.results}/*.json")
        return
    args.out.write_text(text, encoding="utf-8")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
