"""docs/performance.md is the render of bench/results/*.json (bench/performance.py), so a
hand edit fails here; benchkit.record refuses a malformed figure, writes nothing under
--quick and its file whole otherwise."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

import benchkit  # noqa: E402
import performance  # noqa: E402

GOOD = {"what": "a figure", "value": 1.5, "unit": "s", "baseline": "the other", "ratio": 2.0}


def test_the_page_is_the_render_of_the_results():
    text = performance.render(performance.load(benchkit.RESULTS))
    assert performance.DOC.read_text(encoding="utf-8") == text, (
        "docs/performance.md differs from bench/results/*.json: run python bench/performance.py"
    )


def test_every_result_names_its_bench_and_machine():
    for doc in performance.load(benchkit.RESULTS):
        assert doc["figures"], doc["bench"]
        assert doc["machine"], doc["bench"]
        if doc["carried"]:
            assert doc["revision"] == "b3839f3 or earlier"


@pytest.mark.parametrize(
    "row",
    [
        "not a dict",
        {"value": 1.0, "unit": "s"},  # no what
        {"what": "x", "unit": "s"},  # no value
        {"what": "x", "value": 1.0},  # no unit
        {"what": " ", "value": 1.0, "unit": "s"},
        {**GOOD, "value": True},
        {**GOOD, "value": float("nan")},
        {**GOOD, "ratio": "2x"},
        {**GOOD, "note": "a paragraph " * 20},
        {**GOOD, "note": "a | pipe"},
        {**GOOD, "what": "two\nlines"},
        {**GOOD, "figure": 3.0},  # unknown field
    ],
)
def test_record_refuses_a_malformed_row(row, tmp_path):
    with pytest.raises(ValueError):
        benchkit.record("bench_x", [GOOD, row], quick=True, results=tmp_path)
    with pytest.raises(ValueError):
        benchkit.record("bench_x", [row], results=tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_record_writes_nothing_when_quick(tmp_path):
    assert benchkit.record("bench_x", [GOOD], quick=True, results=tmp_path) is None
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError):
        benchkit.record("bench_x", [], quick=True, results=tmp_path)


def test_record_writes_the_figures_with_the_machine(tmp_path):
    import numpy as np

    row = {**GOOD, "value": np.float64(1.5), "note": None}
    path = benchkit.record("bench_x", [row], results=tmp_path, command="bench/bench_x.py --y")
    assert [p.name for p in tmp_path.iterdir()] == ["bench_x.json"]  # no temporary file left
    doc = json.loads(path.read_text())
    assert doc["figures"] == [GOOD]
    assert doc["carried"] is False
    assert doc["command"] == "bench/bench_x.py --y"
    assert {"cpu", "cores", "ram_gb", "os", "python"} <= set(doc["machine"])
    assert doc["revision"] != ""
    page = performance.render(performance.load(tmp_path))
    row_line = next(line for line in page.splitlines() if line.startswith("| a figure |"))
    assert "1.5 s (against the other: 2x)" in row_line
    assert "`bench/bench_x.py --y` | M1 |" in row_line


def test_check_fails_on_a_hand_edit(tmp_path):
    page = tmp_path / "performance.md"
    script = str(ROOT / "bench" / "performance.py")
    run = [sys.executable, script, "--out", str(page)]
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    subprocess.run(run, check=True, capture_output=True, env=env)
    ok = subprocess.run([*run, "--check"], capture_output=True, env=env)
    assert ok.returncode == 0, ok.stderr
    page.write_text(page.read_text() + "a hand edit\n")
    bad = subprocess.run([*run, "--check"], capture_output=True, env=env)
    assert bad.returncode == 1
