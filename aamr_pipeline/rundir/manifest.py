"""Manifests: their seal, the digests and fingerprints of what a stage's result depends
on, the hashes of the outputs they record, and the strict reading of the JSON files the
pipeline wrote, checked for the shapes the stages read."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import DataError
from ..io import input_record, sha256_file, sha256_files
from .contract import SEAL, STAGES


def seal(man: dict) -> dict:
    """``man`` with its ``manifest_sha256``: the SHA-256 of the rest of it (``digest``:
    ``json.dumps(m, sort_keys=True)`` of the manifest without that key, as UTF-8)."""
    body = {k: v for k, v in man.items() if k != SEAL}
    return {**body, SEAL: digest(body)}


def digest(obj: Any) -> str:
    """SHA-256 of a JSON-able object in canonical form."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def fingerprint(inputs: Mapping[str, Mapping], config: Any) -> str:
    """What a stage's result depends on: its inputs' content and its resolved config."""
    return digest({"inputs": {k: v["sha256"] for k, v in inputs.items()}, "config": config})


def stage_config(stage: str, aamr: Mapping, ccfg: Mapping | None = None, **options):
    """The config a stage records (and its fingerprint covers): the sections of the
    resolved configs it depends on (``aamr`` and the controllers' ``ccfg``, as plain
    dicts) and the stage's own options."""
    spec = STAGES[stage]
    sections = {k: aamr[k] for k in spec.config if k in aamr}
    if "controllers" in spec.config:
        sections["controllers"] = dict(ccfg or {})
    return {"sections": sections, "options": dict(sorted(options.items()))}


def _file_hash(path: Path) -> str:
    return input_record(path)["sha256"] if path.is_dir() else sha256_file(path)


def _file_hashes(paths: list[Path]) -> list[str]:
    """:func:`_file_hash` of each path, the files hashed two at a time."""
    files = [p for p in paths if not p.is_dir()]
    known = dict(zip(files, sha256_files(files), strict=True))
    return [known[p] if p in known else _file_hash(p) for p in paths]


def _rerun(stage: str) -> str:
    return f"rerun `aamr {stage}`"


def _not_strict(constant: str):
    raise ValueError(f"{constant} is not a JSON number")


def load_strict_json(f: Path, stage: str) -> Any:
    """A JSON file the pipeline wrote (strict JSON: no NaN or Infinity), refused with its
    name when it is not one."""
    if f.exists() and not f.is_file():
        raise DataError(f"{f}: not a regular file (a folder, FIFO or device?); {_rerun(stage)}")
    if not f.is_file():
        raise DataError(f"{f}: missing — run `aamr {stage}` first")
    try:
        return json.loads(f.read_text(encoding="utf-8"), parse_constant=_not_strict)
    except (UnicodeDecodeError, ValueError) as err:
        raise DataError(f"{f}: not valid JSON ({err}); {_rerun(stage)}") from None


def check_shape(f: Path, data: Any, shape: Mapping[tuple[str, ...], Any], stage: str) -> None:
    """Every key path of ``shape`` is in ``data`` and holds its type (bool is no number)."""
    for path, types in shape.items():
        for where, value in _at(data, path):
            ok = isinstance(value, types) and not (
                isinstance(value, bool) and bool not in _as_tuple(types)
            )
            if not ok:
                want = " or ".join(
                    "null" if t is type(None) else t.__name__ for t in _as_tuple(types)
                )
                got = "missing" if value is _MISSING else f"{type(value).__name__} {value!r:.40}"
                raise DataError(
                    f"{f}: {'.'.join(where)} should be {want}, is {got}; {_rerun(stage)}"
                )


_MISSING = object()


def _as_tuple(types) -> tuple:
    return types if isinstance(types, tuple) else (types,)


def _at(data: Any, path: tuple[str, ...], where: tuple[str, ...] = ()):
    """(key path, value) of every entry ``path`` names; _MISSING where one is absent."""
    if not path:
        yield where, data
        return
    head, rest = path[0], path[1:]
    if head == "*":
        if isinstance(data, dict) and data:
            for k, v in data.items():
                yield from _at(v, rest, (*where, str(k)))
        elif isinstance(data, list) and data:
            for i, v in enumerate(data):
                yield from _at(v, rest, (*where, str(i)))
        else:
            yield (*where, *path), _MISSING
        return
    if isinstance(data, dict) and head in data:
        yield from _at(data[head], rest, (*where, head))
    else:
        yield (*where, *path), _MISSING
