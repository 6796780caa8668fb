"""Write the README's Table 1 on the bundled sample from a run of it: the block between
``<!-- table1:begin -->`` and ``<!-- table1:end -->`` becomes what report.md prints
(aamr_pipeline.table1.summary_markdown of RUN/simulate/summary.json).
tests/test_report.py checks that the README's block is what the pipeline makes today.

Usage: python docs/readme_table1.py [RUN] [README]   (defaults: runs/soergel-sim, README.md;
`make readme` runs the demo first)
"""

from __future__ import annotations

import sys
from pathlib import Path

from aamr_pipeline import table1 as t1
from aamr_pipeline.errors import AamrError
from aamr_pipeline.io import write_text
from aamr_pipeline.rundir import RunDir

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str]) -> int:
    run = Path(argv[0]) if argv else ROOT / "runs" / "soergel-sim"
    readme = Path(argv[1]) if len(argv) > 1 else ROOT / "README.md"
    try:
        summary = RunDir(run).read_json("simulate/summary.json")
        text = readme.read_text()
    except (AamrError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    try:
        text = t1.with_readme_block(text, t1.summary_markdown(summary))
    except ValueError as err:
        print(f"error: {readme}: {err}", file=sys.stderr)
        return 1
    write_text(readme, text)
    print(f"wrote the Table 1 block of {readme} from {run}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
