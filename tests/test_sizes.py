"""The modules' and functions' sizes: no module of the package or the CLI over 450 lines,
no function over 60 outside the compiled (numba) kernels, whose loops are kept whole so
that they compile to one routine."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = ("aamr_pipeline", "cli")
MODULE_LINES = 450
FUNCTION_LINES = 60


def _sources():
    for folder in FOLDERS:
        yield from sorted((ROOT / folder).rglob("*.py"))


def _compiled(node: ast.FunctionDef | ast.AsyncFunctionDef, jit_names: set[str]) -> bool:
    """Whether a decorator compiles the function with numba (numba.njit, njit(...), or a
    module-level alias of one)."""
    for d in node.decorator_list:
        target = d.func if isinstance(d, ast.Call) else d
        name = ast.unparse(target)
        if name.split(".")[-1] in ("njit", "jit") or name in jit_names:
            return True
    return False


def _jit_aliases(tree: ast.Module) -> set[str]:
    """Module-level names bound to a numba decorator (``_jit = numba.njit(...)``, or such a
    name imported from a sibling module)."""
    out = set()
    for node in tree.body:
        if isinstance(node, ast.Assign) and "jit" in ast.unparse(node.value):
            out |= {t.id for t in node.targets if isinstance(t, ast.Name)}
        elif isinstance(node, ast.ImportFrom):
            out |= {a.asname or a.name for a in node.names if "jit" in a.name}
    return out


def long_functions(source: str) -> list[tuple[str, int, int]]:
    """(name, first line, length) of every function over FUNCTION_LINES lines that is not
    a compiled kernel."""
    tree = ast.parse(source)
    jit = _jit_aliases(tree)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and not _compiled(node, jit):
            n = (node.end_lineno or node.lineno) - node.lineno + 1
            if n > FUNCTION_LINES:
                out.append((node.name, node.lineno, n))
    return out


def test_no_module_over_450_lines():
    big = []
    for f in _sources():
        n = len(f.read_text().splitlines())
        if n > MODULE_LINES:
            big.append(f"{f.relative_to(ROOT)}: {n} lines")
    assert not big, "\n".join(big)


def test_no_function_over_60_lines_outside_compiled_kernels():
    long = [
        f"{f.relative_to(ROOT)}:{line}: {name} ({n} lines)"
        for f in _sources()
        for name, line, n in long_functions(f.read_text())
    ]
    assert not long, "\n".join(long)


def test_the_size_check_can_fail():
    """A long plain function is found; the same body compiled is not."""
    body = "".join(f"    x{i} = {i}\n" for i in range(FUNCTION_LINES + 1))
    plain = f"def f():\n{body}"
    assert [(n, line) for n, line, _ in long_functions(plain)] == [("f", 1)]
    compiled = f"import numba\n\n@numba.njit(cache=True)\ndef f():\n{body}"
    aliased = f"import numba\n_jit = numba.njit(cache=True)\n\n@_jit\ndef f():\n{body}"
    assert long_functions(compiled) == [] and long_functions(aliased) == []
