"""A topic's serialised messages from a ROS bag opened by ``rosbags.highlevel``.

They are read a chunk at a time where the bag is laid out as its writers make it
(:func:`_chunk_raws`: a ROS 1 chunk's records at its index's offsets, an MCAP chunk's
through its message index, both gathered with NumPy), else message by message through
rosbags; a ROS 2 sqlite3 bag is always read through rosbags.
"""

from __future__ import annotations

from collections.abc import Generator, Iterator
from pathlib import Path

import numpy as np

from ...errors import DataError
from .rosbag_open import _BAG_FAILURES, _one_line


def _raws(reader, path: Path, topic: str) -> Iterator[bytes]:
    """Serialised messages of one topic, in bag order; a damaged bag is a DataError.
    A ROS 1 bag's are read straight from its chunks (:func:`_chunk_raws`) as far as
    their records are laid out as expected; the rest through rosbags."""
    conns = [c for c in reader.connections if c.topic == topic]
    fast, done = _chunk_raws(reader, conns), 0
    while True:
        try:
            raw = next(fast)
        except StopIteration as end:
            if end.value:  # every message read from the chunks
                return
            break
        yield raw
        done += 1
    it = reader.messages(connections=conns)
    i = 0
    while True:
        # Only the library's reading is guarded; the consumer's code runs outside this
        # frame, so its own errors are not mistaken for a damaged bag.
        try:
            item = next(it, None)
        except _BAG_FAILURES as err:
            raise _unreadable(path, topic, i, err) from err
        if item is None:
            return
        if i >= done:
            yield item[2]
        i += 1


def _chunk_raws(reader, conns) -> Generator[bytes, None, bool]:
    """The messages of one connection of a ROS 1 bag, in rosbags' order (its index,
    sorted by time), read a whole chunk at a time: the chunk decompressed once, every
    message record's header length, header and data length gathered with NumPy at the
    index's offsets, the data sliced out. It stops (and :func:`_raws` goes on through
    rosbags from there) at the first chunk whose records differ from the first one's
    header layout (op 2, this connection, any time), at any other reader or any
    surprise: rosbags then reads, and reports damage, as it always does. Returns
    whether it read them all. An MCAP bag: :func:`_mcap_raws`."""
    if len(getattr(reader, "readers", ())) != 1 or len(conns) != 1:
        return False
    if reader.is2:
        return (yield from _mcap_raws(reader, conns[0]))
    return (yield from _ros1_raws(reader.readers[0], conns[0]))


def _ros1_raws(inner, conn) -> Generator[bytes, None, bool]:
    """:func:`_chunk_raws` for the one ROS 1 bag ``inner`` (rosbags' rosbag1 reader)."""
    try:
        index = np.array(inner.indexes[conn.id], dtype=np.int64).reshape(-1, 3)
        chunks, bio = inner.chunks, inner.bio
    except (AttributeError, KeyError, TypeError, ValueError):
        return False
    if index.size == 0:
        return False
    pos = index[:, 1]
    starts = np.flatnonzero(np.r_[True, pos[1:] != pos[:-1]])
    layout = None
    for a, b in zip(starts, np.r_[starts[1:], len(pos)], strict=True):
        try:
            chunk = chunks[int(pos[a])]
            bio.seek(chunk.datapos)
            raw = chunk.decompressor(bio.read(chunk.datasize))
            datas, layout = _records(raw, index[a:b, 2], conn.id, layout)
        except Exception:  # noqa: BLE001 - rosbags reads it again and reports what is wrong
            return False
        if datas is None:
            return False
        yield from datas
    return True


def _mcap_raws(reader, conn) -> Generator[bytes, None, bool]:
    """:func:`_chunk_raws` for a ROS 2 bag of one MCAP file: per chunk that holds the
    channel, its message index (log time, offset) read as one NumPy array, the chunk
    decompressed once (rosbags' own decompression and checks), each message record's
    length and channel gathered at the offsets, the data sliced out, in rosbags' order
    (by log time; chunks must follow one another in time, as writers make them)."""
    from rosbags.rosbag2.storage_mcap import McapReader, decompress

    try:
        folder = reader.readers[0].storage
        (mcap,) = folder.storages
        if not isinstance(mcap, McapReader) or folder.metadata.compression_mode == "message":
            return False
        (channel,) = [c.id for c in mcap.connections if c.topic == conn.topic]
        chunks = sorted(
            (c for c in mcap.chunks if c.channel_count.get(channel, 0)),
            key=lambda c: (c.message_start_time, c.chunk_start_offset),
        )
        bio = mcap.bio
    except (AttributeError, TypeError, ValueError):
        return False
    if not chunks:
        return False
    previous_end, previous_at = -(2**63), -1
    for chunk in chunks:
        if chunk.message_start_time < previous_end or chunk.chunk_start_offset < previous_at:
            return False  # overlapping chunks: rosbags merges them
        previous_end, previous_at = chunk.message_end_time, chunk.chunk_start_offset
        try:
            datas = _mcap_chunk(bio, chunk, channel, decompress)
        except Exception:  # noqa: BLE001 - rosbags reads it again and reports what is wrong
            return False
        if datas is None:
            return False
        yield from datas
    return True


def _mcap_chunk(bio, chunk, channel: int, decompress) -> list[bytes] | None:
    """The data of ``channel``'s messages in one MCAP chunk, by log time (ties in record
    order), or None where a record is not as the index says."""
    bio.seek(chunk.message_index_offsets[channel])
    head = bio.read(15)  # opcode, record length, channel id, records' byte length
    if head[0] != 0x07 or int.from_bytes(head[9:11], "little") != channel:
        return None
    n = int.from_bytes(head[11:15], "little")
    index = np.frombuffer(bio.read(n), dtype="<u8").reshape(-1, 2).astype(np.int64)
    order = np.lexsort((index[:, 1], index[:, 0]))
    offsets = index[order, 1]
    bio.seek(chunk.chunk_start_offset + 9 + 24)
    crc = int.from_bytes(bio.read(4), "little")
    bio.seek(chunk.chunk_start_offset + 9 + 40 + len(chunk.compression))
    raw = decompress(
        bio.read(chunk.compressed_size), chunk.compression, chunk.uncompressed_size, crc
    )
    buf = np.frombuffer(raw, dtype=np.uint8)
    if (offsets + 31 > len(raw)).any() or (buf[offsets] != 0x05).any():
        return None
    length = buf[offsets[:, None] + 1 + np.arange(8)].view("<u8").ravel().astype(np.int64)
    chan = buf[offsets[:, None] + 9 + np.arange(2)].view("<u2").ravel()
    if (chan != channel).any() or (length < 22).any() or (offsets + 9 + length > len(raw)).any():
        return None
    begin, end = (offsets + 31).tolist(), (offsets + 9 + length).tolist()
    return [raw[a:b] for a, b in zip(begin, end, strict=True)]


def _u32(buf: np.ndarray, at: np.ndarray) -> np.ndarray:
    return buf[at[:, None] + np.arange(4)].view("<u4").ravel().astype(np.int64)


def _records(raw: bytes, offsets: np.ndarray, conn: int, layout):
    """The data of the message records at ``offsets`` of a decompressed chunk, and the
    header layout they share (found in the first record: its length, and where the
    time field's value lies); (None, layout) if one record does not have it."""
    buf = np.frombuffer(raw, dtype=np.uint8)
    hl = _u32(buf, offsets)
    if layout is None:
        n = int(hl[0])
        head = bytes(raw[offsets[0] + 4 : offsets[0] + 4 + n])
        fields, at = {}, 0
        while at < n:
            size = int.from_bytes(head[at : at + 4], "little")
            name, _, value = head[at + 4 : at + 4 + size].partition(b"=")
            fields[name] = (at + 4 + len(name) + 1, value)
            at += 4 + size
        if (
            fields.get(b"op", (0, b""))[1] != b"\x02"
            or fields.get(b"conn", (0, b""))[1] != int(conn).to_bytes(4, "little")
            or len(fields.get(b"time", (0, b""))[1]) != 8
        ):
            return None, None
        keep = np.ones(n, dtype=bool)
        keep[fields[b"time"][0] : fields[b"time"][0] + 8] = False
        layout = (n, np.frombuffer(head, dtype=np.uint8), keep)
    n, ref, keep = layout
    if (hl != n).any():
        return None, layout
    headers = buf[offsets[:, None] + 4 + np.arange(n)]
    if not (headers[:, keep] == ref[keep]).all():
        return None, layout
    data_at = offsets + 8 + n
    lengths = _u32(buf, offsets + 4 + n)
    if (data_at + lengths > len(raw)).any():
        return None, layout
    return [raw[s : s + k] for s, k in zip(data_at.tolist(), lengths.tolist(), strict=True)], layout


def _unreadable(path: Path, topic: str, i: int, err: BaseException) -> DataError:
    return DataError(f"{path}: cannot read message {i} of topic {topic}: {_one_line(err)}")


def _chunks(reader, path: Path, topic: str, size: int) -> Iterator[tuple[int, list[bytes]]]:
    """(index of the first, serialised messages) of ``topic`` in runs of ``size``."""
    first, raws = 0, []
    for raw in _raws(reader, path, topic):
        raws.append(raw)
        if len(raws) == size:
            yield first, raws
            first, raws = first + size, []
    if raws:
        yield first, raws
