"""`aamr run` killed with SIGKILL at every step of its commit: the next command finds
the transaction's journal and restores a consistent run directory — the old stages
byte-identical before the commit point, the new ones complete after it."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from tests import cli_server
from tests.conftest import ROOT, aamr

# Runs the CLI with every rename or removal of an entry of the run directory itself
# (the stage folders' swaps, the journal's writes, the old folders' removal) counted;
# at the K-th the process kills itself with SIGKILL, as a power cut or the OOM killer
# would end it. K = 0 only counts (written to COUNT at exit).
WRAPPER = r"""
import atexit, os, runpy, shutil, signal, sys
from pathlib import Path
k, count_file, run = int(sys.argv[1]), sys.argv[2], Path(sys.argv[3]).resolve()
sys.argv = ["aamr", *sys.argv[4:]]
steps = []
def step(name, path):
    p = Path(os.fspath(path))
    p = p if p.is_absolute() else Path.cwd() / p
    if p.parent.resolve() != run or not (p.exists() or p.is_symlink()):
        return
    steps.append(f"{name} {p.name}")
    if len(steps) == k:
        os.kill(os.getpid(), signal.SIGKILL)
def patched(name, f):
    def g(src, *a, **kw):
        step(name, src)
        return f(src, *a, **kw)
    return g
os.replace = patched("replace", os.replace)
os.rename = patched("rename", os.rename)
os.unlink = patched("unlink", os.unlink)
shutil.rmtree = patched("rmtree", shutil.rmtree)
atexit.register(lambda: Path(count_file).write_text("\n".join(steps)))
runpy.run_module("cli", run_name="__main__")
"""


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _killed_run(k: int, count: Path, run: Path, *args: str) -> subprocess.CompletedProcess:
    """``aamr run ARGS`` under WRAPPER, forked from the tests' server (its libraries
    loaded: the pipeline's modules call os.replace, shutil.rmtree and the others through
    their modules, so the patches reach them)."""
    wrapper = count.with_name("killed_run.py")
    if not wrapper.exists():
        wrapper.write_text(WRAPPER)
    return cli_server.run_script(wrapper, [str(k), str(count), str(run), "run", *args], ROOT, ROOT)


@pytest.fixture(scope="module")
def setup(small_native, tmp_path_factory):
    """A complete run, and a controllers config under which `aamr run` redoes
    simulate/ and report/ (two stage swaps, then the commit)."""
    base = tmp_path_factory.mktemp("crash")
    run = base / "run"
    aamr("run", str(small_native), "--out", str(run))
    ctrl = base / "controllers.toml"
    text, n = re.subn(
        r"kp_1_s = [0-9.]+", "kp_1_s = 10.0", (ROOT / "configs" / "controllers.toml").read_text()
    )
    assert n == 1
    ctrl.write_text(text)
    # The steps of a rerun under the new config, counted on a copy that is not killed.
    probe, count = base / "probe", base / "steps.txt"
    shutil.copytree(run, probe)
    args = (str(small_native), "--out", str(probe), "--controllers-config", str(ctrl))
    proc = _killed_run(0, count, probe, *args)
    assert proc.returncode == 0, proc.stderr
    steps = count.read_text().splitlines()
    return run, ctrl, steps


def test_the_commit_has_the_steps_it_should(setup):
    """Each stage swap journalled before its two renames, the commit mark, the old
    folders' removal, the journal's removal: the steps the next test kills at."""
    _, _, steps = setup
    tmp = re.compile(r"\.tmp-[^.]+")
    assert [tmp.sub(".tmp", s) for s in steps] == [
        "replace ..aamr-transaction.tmp.json",  # simulate/'s entry
        "replace simulate",  # the old simulate/ kept aside
        "replace .simulate.tmp",  # the new one in its place
        "replace ..aamr-transaction.tmp.json",
        "replace report",
        "replace .report.tmp",
        "replace ..aamr-transaction.tmp.json",  # the commit mark
        "rmtree .simulate.tmp",
        "rmtree .report.tmp",
        "unlink .aamr-transaction.json",
    ], steps


def test_a_run_killed_at_any_step_of_its_commit_is_restored(setup, small_native, tmp_path):
    run0, ctrl, steps = setup
    before = _snapshot(run0)
    commit_mark = [i for i, s in enumerate(steps, 1) if "transaction.tmp-" in s][-1]
    for k in range(1, len(steps) + 1):
        run = tmp_path / f"run-{k}"
        shutil.copytree(run0, run)
        args = (str(small_native), "--out", str(run), "--controllers-config", str(ctrl))
        killed = _killed_run(k, tmp_path / "count.txt", run, *args)
        assert killed.returncode == -9, (k, steps[k - 1], killed.stderr)
        committed = k > commit_mark  # killed after the commit mark was on disk
        # The next command: `aamr run` with the config the run directory should hold.
        nxt = aamr("run", *(args if committed else args[:3]))
        where = f"killed before step {k} ({steps[k - 1]})"
        stages = re.findall(r"^(\w+) +(skipped|ran)", nxt.stderr, re.M)
        assert stages == [(s, "skipped") for s in ("ingest", "model", "simulate", "report")], (
            where,
            nxt.stderr,
        )
        if committed:
            assert "finished the commit of an interrupted run" in nxt.stderr, (where, nxt.stderr)
            hidden = [p.name for p in run.iterdir() if p.name.startswith(".")]
            assert hidden == [], (where, hidden)
        else:
            if k > 1:  # the journal was on disk
                assert "rolled back an interrupted run" in nxt.stderr, (where, nxt.stderr)
            assert _snapshot(run) == before, where
        shutil.rmtree(run)


@pytest.mark.parametrize(
    "journal, problem",
    [
        ("{", "unreadable"),
        (
            '{"committed": false, "entries": [{"folder": "simulate", "old": null, '
            '"new": ".simulate.tmp-x/../../../elsewhere"}]}',
            "not a stage folder",
        ),
        (
            '{"committed": true, "entries": [{"folder": "../x", "old": null, "new": "y"}]}',
            "not a stage folder",
        ),
    ],
)
def test_a_damaged_journal_is_refused_and_nothing_is_moved(setup, tmp_path, journal, problem):
    """A journal that cannot be read, or that names anything but the run directory's
    own stage folders, moves nothing: one line, exit 2, the run directory as it was."""
    run0, _, _ = setup
    run = tmp_path / "run"
    shutil.copytree(run0, run)
    (run / ".aamr-transaction.json").write_text(journal)
    before = _snapshot(run)
    proc = aamr("report", str(run), check=False)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(run / ".aamr-transaction.json") in lines[0], proc.stderr
    assert problem in lines[0] or "unreadable" in lines[0], lines[0]
    assert _snapshot(run) == before


@pytest.mark.parametrize("kind", ["link", "folder"])
def test_a_journal_that_is_not_a_file_is_refused(setup, tmp_path, kind):
    """A link (here to a journal that would move stage folders) or a folder where the
    journal goes: one line, exit 2, nothing followed or moved."""
    run0, _, _ = setup
    run = tmp_path / "run"
    shutil.copytree(run0, run)
    f = run / ".aamr-transaction.json"
    if kind == "link":
        target = tmp_path / "elsewhere.json"
        target.write_text('{"committed": true, "entries": []}')
        f.symlink_to(target)
    else:
        f.mkdir()
    before = _snapshot(run)
    proc = aamr("report", str(run), check=False)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(f) in lines[0], proc.stderr
    assert ("a link" if kind == "link" else "not a regular file") in lines[0], lines[0]
    assert _snapshot(run) == before and (f.is_symlink() or f.is_dir())
