"""File I/O shared by the stages: atomic outputs, deterministic files, hashes.

Nothing is lost: every output is written under a temporary name beside its final one
and renamed when complete, so an interrupted run leaves either the old file or the new
one, never a torn one; what a killed process left half-written is swept away by the next
writer of the same output. Files that a seed determines are byte-for-byte reproducible
(fixed zip timestamps, no wall-clock metadata).

The atomic outputs are io.atomic's; ``.npz`` archives and Parquet io.tables', PLY files
io.ply's, strict JSON, hashes and input records io.records'. Every name is imported
from here.
"""

from .atomic import _HOST as _HOST
from .atomic import SwapJournal as SwapJournal
from .atomic import atomic_dir as atomic_dir
from .atomic import atomic_path as atomic_path
from .atomic import foreign_entry as foreign_entry
from .atomic import sweep_stale as sweep_stale
from .atomic import sync_dir as sync_dir
from .atomic import tmp_name as tmp_name
from .atomic import write_durable as write_durable
from .atomic import write_text as write_text
from .ply import PlyPointWriter as PlyPointWriter
from .ply import write_ply_mesh as write_ply_mesh
from .ply import write_ply_meshes as write_ply_meshes
from .records import input_record as input_record
from .records import json_text as json_text
from .records import package_versions as package_versions
from .records import sha256_file as sha256_file
from .records import sha256_files as sha256_files
from .records import write_json as write_json
from .tables import ChunkedParquetWriter as ChunkedParquetWriter
from .tables import npz_writer as npz_writer
from .tables import parquet_options as parquet_options
from .tables import save_npz as save_npz
from .tables import write_parquet as write_parquet
