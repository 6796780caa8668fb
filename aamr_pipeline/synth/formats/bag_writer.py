"""One writer over the ROS1 and ROS2 bag writers of ``rosbags``: its connections, the
message headers (ROS1's with their per-topic sequence numbers) and serialisation."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rosbags.rosbag1 import Writer as Ros1Writer
    from rosbags.rosbag2 import Writer as Ros2Writer


class BagWriter:
    """One interface over the ROS1 and ROS2 writers of ``rosbags``."""

    def __init__(self, path: Path, version: int, storage: str):
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = version == 1
        self.writer: Ros1Writer | Ros2Writer
        if self.ros1:
            from rosbags.rosbag1 import Writer as Ros1Writer

            self.store = get_typestore(Stores.ROS1_NOETIC)
            self.writer = Ros1Writer(path)
        else:
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Ros2Writer

            plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
            self.store = get_typestore(Stores.ROS2_HUMBLE)
            self.writer = Ros2Writer(path, version=9, storage_plugin=plugin)
        self.types = self.store.types
        self.conns: dict[str, tuple[Any, str]] = {}
        self.seq: dict[str, int] = {}

    def __enter__(self) -> BagWriter:
        self.writer.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.writer.close()
        else:
            # Leave no half-written bag behind an error; the caller removes the staging dir.
            with contextlib.suppress(Exception):  # the original error is the one to report
                self.writer.abort()

    def add(self, topic: str, msgtype: str) -> None:
        conn = self.writer.add_connection(topic, msgtype, typestore=self.store)
        self.conns[topic] = (conn, msgtype)
        self.seq[topic] = 0

    def header(self, topic: str, sec: int, nsec: int, frame_id: str):
        stamp = self.types["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=int(nsec))
        Header = self.types["std_msgs/msg/Header"]
        if self.ros1:
            seq = self.seq[topic]
            self.seq[topic] = seq + 1
            return Header(seq=seq, stamp=stamp, frame_id=frame_id)
        return Header(stamp=stamp, frame_id=frame_id)

    def write(self, topic: str, timestamp_ns: int, msg: Any) -> None:
        conn, msgtype = self.conns[topic]
        if self.ros1:
            data = self.store.serialize_ros1(msg, msgtype)
        else:
            data = self.store.serialize_cdr(msg, msgtype)
        self.writer.write(conn, timestamp_ns, data)
