"""The second half of the benches in quick mode (tests/test_bench.py, which lists both
halves and checks that every bench is in one)."""

from __future__ import annotations

from tests.test_bench import BENCHES_MORE, check, run_bench, snapshot


def test_the_other_benches_run_quick(tmp_path):
    before = snapshot()
    results = [run_bench(a, tmp_path / "-".join(a).replace(".py", "")) for a in BENCHES_MORE]
    check(results)
    assert snapshot() == before, "a quick bench wrote into docs/"
