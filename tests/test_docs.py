"""The README and docs/: every relative link points to a file that exists (and to a
heading that exists, where it names one); the README stays a reference of at most 200
lines, none longer than 300 characters."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)
HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*#*\s*$", re.M)


def slug(heading: str) -> str:
    """A heading's anchor as GitHub makes it: lower case, punctuation but `-` and `_`
    dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for h in HEADING.findall(FENCE.sub("", page.read_text())):
        s = slug(h)
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return out


def links(page: Path) -> list[str]:
    return LINK.findall(FENCE.sub("", page.read_text()))


def broken(page: Path) -> list[str]:
    bad = []
    for target in links(page):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http(s), mailto, ...
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(f"{target}: no such heading in {dest.name}")
    return bad


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page):
    assert broken(page) == []


def test_a_broken_link_is_found(tmp_path):
    (tmp_path / "there.md").write_text("# A heading\n")
    page = tmp_path / "page.md"
    page.write_text(
        "[ok](there.md) [ok](there.md#a-heading) [web](https://example.org/x)\n"
        "[gone](missing.md) [no anchor](there.md#elsewhere)\n"
        "```\n[in code](ignored.md)\n```\n"
    )
    assert broken(page) == [
        "missing.md: no such file",
        "there.md#elsewhere: no such heading in there.md",
    ]


def test_slug_is_githubs():
    assert slug("The ground model's process: a fixed latency") == (
        "the-ground-models-process-a-fixed-latency"
    )
    assert slug("Export outputs (`RUN/export/`, `aamr export` or `aamr run --export`)") == (
        "export-outputs-runexport-aamr-export-or-aamr-run---export"
    )


def test_the_readme_is_a_reference():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines"
    long = [i + 1 for i, line in enumerate(lines) if len(line) > 300]
    assert long == [], f"README.md lines longer than 300 characters: {long}"


def python_blocks(page: Path) -> list[str]:
    """The ```python blocks of a page, in order."""
    return re.findall(r"^```python\n(.*?)^```$", page.read_text(), flags=re.S | re.M)


def test_the_api_examples_run(tmp_path):
    """docs/api.md's examples, run in order as one script from a checkout's root (the
    bundled sample's path made absolute, the run written under a temporary folder); the
    last one asserts that the core reproduces the simulate stage's std column."""
    import subprocess
    import sys

    blocks = python_blocks(ROOT / "docs" / "api.md")
    assert len(blocks) >= 4
    script = "\n".join(blocks).replace(
        '"data/soergel-sim"', repr(str(ROOT / "data" / "soergel-sim"))
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "std: beta min" in proc.stdout and (tmp_path / "runs" / "api" / "simulate").is_dir()
