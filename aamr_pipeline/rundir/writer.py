"""Writing a stage's folder: its outputs in their schemas, then its manifest, and what
may stand in a stage folder that is replaced whole."""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pyarrow as pa

if TYPE_CHECKING:  # pandas is imported by whoever reads a table: not by every command
    import pandas as pd

from ..errors import DataError
from ..io import json_text, package_versions, write_json
from .contract import MANIFEST, SCHEMAS, STAGES
from .manifest import _file_hashes, fingerprint, seal
from .tables import conform


def check_own_folder(stage: str, folder: Path) -> None:
    """A stage folder is replaced whole, so it may hold only what the stage writes (its
    outputs, the manifest; a folder output with what is in it): anything else there is
    refused, never deleted with it."""
    own = {*STAGES[stage].outputs, MANIFEST}
    for entry in sorted(folder.iterdir()):
        if entry.name not in own or entry.is_symlink():
            what = "a link" if entry.is_symlink() else f"not a file of the {stage} stage"
            raise DataError(
                f"{entry}: {what}, and {folder} is replaced whole when {stage} runs; "
                f"move it out of {folder} first"
            )


class StageWriter:
    """Writes one stage's outputs into its temporary folder, then its manifest."""

    def __init__(self, stage: str, folder: Path):
        self.stage = stage
        self.folder = folder
        self.finished = False
        self._t0 = time.perf_counter()

    def path(self, name: str) -> Path:
        if name not in STAGES[self.stage].outputs:
            raise KeyError(f"{self.stage}/{name} is not a file of the contract")
        return self.folder / name

    def table(self, name: str, df: pd.DataFrame | pa.Table) -> None:
        """Write a Parquet output in its declared schema (columns and types)."""
        from ..io import write_parquet

        write_parquet(self.path(name), conform(df, SCHEMAS[f"{self.stage}/{name}"]))

    def json(self, name: str, data: Any) -> None:
        write_json(self.path(name), data)

    def finish(
        self,
        inputs: Mapping[str, Mapping],
        config: Any,
        counts: Mapping,
        timings: Mapping,
        warnings: list[str] | None = None,
        **details: Any,
    ) -> dict:
        """Hash the outputs, write the manifest last; returns it. An optional output
        not written is left out of it."""
        spec = STAGES[self.stage]
        missing = [n for n in spec.outputs if not (self.folder / n).exists()]
        outputs = [n for n in spec.outputs if n not in missing]
        missing = [n for n in missing if n not in spec.optional]
        if missing:
            raise RuntimeError(f"{self.stage}: outputs not written: {', '.join(missing)}")
        man = {
            "stage": self.stage,
            "fingerprint": fingerprint(inputs, config),
            "inputs": dict(inputs),
            "config": config,
            "outputs": dict(
                zip(outputs, _file_hashes([self.folder / n for n in outputs]), strict=True)
            ),
            "counts": dict(counts),
            "timings": {"total_s": time.perf_counter() - self._t0, **timings},
            "warnings": list(warnings or []),
            "packages": package_versions(),
            **details,
        }
        man = seal(json.loads(json_text(man)))  # sealed as it reads back
        write_json(self.folder / MANIFEST, man)
        self.finished = True
        return man
