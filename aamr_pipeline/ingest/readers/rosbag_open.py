"""Opening a ROS bag through ``rosbags.highlevel``, and keeping it open for several reads.

Every problem with opening a bag is a DataError naming the bag and the problem. rosbags
reads ROS 1 bags of format version 2.0 (``#ROSBAG V2.0``) with their index: an older
version (``#ROSRECORD V1.2``, 2010 and before), a bag without its index or with one
rosbags cannot read, and a ``.bag`` file that is no bag are each refused in one line with
the fix.
"""

from __future__ import annotations

import re
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from ...errors import DataError

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader

# A damaged file makes rosbags raise more than its own error classes (a corrupt MCAP
# record length surfaces as OverflowError, for one), so anything the library raises while
# opening or decoding is reported as a problem with the bag, with the exception's type
# kept in the message and as the cause.
_BAG_FAILURES = Exception


# The bags :func:`kept_open` holds open (path -> reader, None until first used).
_KEPT: dict[Path, AnyReader | None] = {}


@contextmanager
def kept_open(*paths: Path):
    """Within the block, every read of one of ``paths`` shares one open reader (opened
    on first use, closed at the end): a bag that holds both the INS and the scans is
    opened, and its index read, once (0.4 s of a 16-minute ROS 1 bag)."""
    keys = [Path(p).resolve() for p in paths if Path(p).resolve() not in _KEPT]
    _KEPT.update(dict.fromkeys(keys))
    try:
        yield
    finally:
        for k in keys:
            reader = _KEPT.pop(k, None)
            if reader is not None:
                reader.close()


def _opened(path: Path) -> AnyReader:
    from rosbags.highlevel import AnyReader

    if not path.exists():
        raise DataError(f"{path}: ROS bag does not exist")
    ros1 = _ros1_magic(path)
    try:
        reader = AnyReader([path])
        reader.open()
    except _BAG_FAILURES as err:
        problem = _ros1_index_problem(path) if ros1 else None
        raise problem or DataError(f"{path}: cannot open as a ROS bag: {_one_line(err)}") from err
    return reader


# The first line of a ROS 1 bag file: "#ROSBAG V2.0", the only format rosbags reads (ROS 1
# has written it since 2010); "#ROSRECORD V1.2" and "V1.1" before it.
_MAGIC = re.compile(rb"#(ROSBAG|ROSRECORD) V(\d+)\.(\d+)\n")
_ROS1 = b"#ROSBAG V2.0\n"


def _ros1_magic(path: Path) -> bool:
    """Whether ``path`` is a file that begins as a ROS 1 bag of version 2.0 (rosbags then
    opens it as one). A ``.bag`` file that does not begin with a bag's first line, a bag
    of an older version and a ROS 1 bag not named ``*.bag`` (rosbags goes by the name)
    are refused here, in one line, with what to do; anything else is left to rosbags."""
    if not path.is_file():
        return False  # a ROS 2 bag folder
    try:
        with path.open("rb") as f:
            head = f.read(64)
    except OSError:
        return False  # rosbags reports it
    line = head.partition(b"\n")[0] + b"\n"
    m = _MAGIC.match(line)
    if m is None:
        if path.suffix != ".bag":
            return False  # MCAP, sqlite3: rosbags
        if not head:
            raise DataError(f"{path}: not a ROS bag: the file is empty")
        raise DataError(
            f"{path}: not a ROS bag: it does not begin with a ROS 1 bag's first line "
            f"'#ROSBAG V2.0' (it begins {_shown(head)})"
        )
    if line != _ROS1:
        raise DataError(_old_version(path, m))
    if path.suffix != ".bag":
        raise DataError(
            f"{path}: a ROS 1 bag (#ROSBAG V2.0) not named *.bag; rosbags reads a file as "
            f"ROS 1 by that suffix: rename it to {path.stem}.bag (and its path in dataset.toml)"
        )
    return True


def _shown(head: bytes) -> str:
    text = head.partition(b"\n")[0][:24].decode("ascii", "backslashreplace")
    return repr(text) if text.isprintable() else "with binary data"


def _old_version(path: Path, m: re.Match) -> str:
    """The one line for a ROS 1 bag file of a version other than 2.0."""
    kind, major, minor = m.group(1).decode(), int(m.group(2)), int(m.group(3))
    found = f"#{kind} V{major}.{minor}"
    unread = (
        f"{path}: a ROS 1 bag of format version {major}.{minor} ({found}), which rosbags "
        f"(and so rosbags-convert) cannot read: it reads version 2.0 (#ROSBAG V2.0) only"
    )
    if (major, minor) == (1, 2):
        return (
            f"{unread}; rewrite it as version 2.0 with ROS 1's `rosbag reindex {path.name}` "
            f"(it keeps the original as {path.stem}.orig.bag), or record it again"
        )
    if (major, minor) == (1, 1):
        return (
            f"{unread}; rewrite it as version 2.0 with the rosbag of an early ROS 1 release "
            f"that still reads version 1.1 (`rosbag fix {path.name} NEW.bag`; today's "
            f"rosbag refuses it too), or record it again"
        )
    return f"{unread}; write it again as a version 2.0 bag, or record it again"


def _ros1_index_problem(path: Path) -> DataError | None:
    """After rosbags failed to open the ROS 1 (version 2.0) bag ``path``: the one line
    for a bag whose index rosbags cannot read (none: the recorder never closed it; or a
    damaged one, or one of another layout), with the fix; None when rosbags' ROS 1
    reader itself opens it (the failure lies elsewhere: message definitions) or fails
    for a reason no reindexing mends (encryption, an unknown chunk compression)."""
    from rosbags.rosbag1 import Reader

    try:
        with Reader(path):
            return None
    except _BAG_FAILURES as err:
        text = str(err)
        if text.startswith(("Bag encryption", "Compression")):
            return None
        fix = f"rebuild it with ROS 1's `rosbag reindex {path.name}`"
        if text.startswith("Bag is not indexed"):
            return DataError(
                f"{path}: a ROS 1 bag (#ROSBAG V2.0) without its index (the recording was "
                f"never closed: the recorder was killed or is still running); {fix}"
            )
        why = _index_entries(path) or f"rosbags: {_one_line(err)}"
        return DataError(
            f"{path}: a ROS 1 bag (#ROSBAG V2.0) whose index rosbags cannot read (damaged, "
            f"cut short or laid out otherwise; {why}); {fix}"
        )


def _index_entries(path: Path) -> str | None:
    """What is wrong with the first index data record of a ROS 1 bag (the one after its
    first chunk) when its length is not 12 bytes an entry, as rosbags requires (written
    so by some 2010 recorders); None if it is, or cannot be found."""

    def record(f):
        head = f.read(int.from_bytes(f.read(4), "little"))
        fields, at = {}, 0
        while at + 4 <= len(head):
            size = int.from_bytes(head[at : at + 4], "little")
            name, _, value = head[at + 4 : at + 4 + size].partition(b"=")
            fields[name], at = value, at + 4 + size
        return fields, int.from_bytes(f.read(4), "little")

    try:
        with path.open("rb") as f:
            f.readline()
            header, _ = record(f)
            f.seek(int.from_bytes(header[b"index_pos"], "little"))
            while True:  # connection records (op 7), then chunk infos (op 6)
                fields, size = record(f)
                if fields[b"op"] == b"\x06":
                    break
                f.seek(size, 1)
            f.seek(int.from_bytes(fields[b"chunk_pos"], "little"))
            _, size = record(f)  # the chunk
            f.seek(size, 1)
            fields, size = record(f)
            count = int.from_bytes(fields[b"count"], "little")
            if fields[b"op"] != b"\x04" or size == 12 * count:
                return None
    except (OSError, KeyError, ValueError):
        return None
    return f"an index record of {count} entries is {size} bytes long, not 12 bytes an entry"


@contextmanager
def _open(path: Path):
    """An open AnyReader; a bag that cannot be opened is a DataError. The one reader of
    :func:`kept_open` for a bag it keeps."""
    path = Path(path)
    key = path.resolve()
    if key in _KEPT:
        if _KEPT[key] is None:
            _KEPT[key] = _opened(path)
        yield _KEPT[key]
        return
    reader = _opened(path)
    try:
        yield reader
    finally:
        reader.close()


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return f"{type(err).__name__}: {text}" if text else type(err).__name__
