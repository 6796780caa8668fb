"""ROS bag round trip: native dataset -> bag (ROS1, ROS2 sqlite3, ROS2 MCAP) -> readers."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from scipy.spatial.transform import Rotation

from aamr_pipeline.errors import DataError
from aamr_pipeline.frames import euler_to_matrix, ned_frd_to_enu_flu
from aamr_pipeline.geodesy import EnuOrigin, LocalENU, local_level_to_enu
from aamr_pipeline.ingest.dataset import InsSource, LaserSource
from aamr_pipeline.ingest.readers.rosbag import decode_bulk, iter_scans_rosbag, read_ins_rosbag
from aamr_pipeline.synth.formats.rosbag import split_stamp, write_rosbag_sources
from aamr_pipeline.timebase import gps_sow_to_unix
from tests.conftest import aamr

KINDS = [(1, "sqlite3"), (2, "sqlite3"), (2, "mcap")]
KIND_IDS = ["ros1", "ros2-sqlite3", "ros2-mcap"]


@pytest.fixture(scope="session")
def native(small_native) -> Path:
    return small_native


@pytest.fixture(scope="session")
def native_data(native) -> dict:
    with (native / "dataset.toml").open("rb") as f:
        doc = tomllib.load(f)
    return {
        "doc": doc,
        "ins": pd.read_csv(native / "ins.csv"),
        "scans": pq.read_table(native / "scans.parquet").to_pandas(),
    }


@pytest.fixture(scope="session")
def bags(native, tmp_path_factory) -> dict:
    """(version, storage, ins_messages) -> (bag path, returned tables), written once."""
    out = {}
    for version, storage in KINDS:
        for ins_messages in ("navsat_imu", "odometry"):
            d = tmp_path_factory.mktemp(f"bag-{version}-{storage}-{ins_messages}")
            tables = write_rosbag_sources(native, d, version, storage, ins_messages)
            out[version, storage, ins_messages] = (d / tables["ins"]["path"], tables)
    return out


def _spec_ins(tables: dict) -> InsSource:
    return InsSource(**tables["ins"])


def _spec_laser(tables: dict) -> LaserSource:
    return LaserSource(**tables["laser"])


def _unix(native_data, sow) -> np.ndarray:
    tm = native_data["doc"]["time"]
    return gps_sow_to_unix(sow, tm["gps_week"], tm["leap_seconds_s"])


def _origin(native_data) -> EnuOrigin:
    o = native_data["doc"]["frame"]["enu_origin"]
    return EnuOrigin(o["lat_deg"], o["lon_deg"], o["h_m"])


def _native_R(ins: pd.DataFrame) -> np.ndarray:
    r, p, y = ned_frd_to_enu_flu(
        np.radians(ins.roll_deg), np.radians(ins.pitch_deg), np.radians(ins.heading_deg)
    )
    return euler_to_matrix(r, p, y)


def test_the_claim_to_reproduce_the_paper_is_carried_into_the_bag_dataset():
    from aamr_pipeline.synth.formats.rosbag import _analysis_table

    for claim in (True, False):
        doc = {"analysis": {"compare_with_paper": claim, "window_l_m": [0.0, 13.4]}}
        got = _analysis_table(Path("ds"), doc, lambda t: t)
        assert got == {"compare_with_paper": claim, "window_l_m": [0.0, 13.4]}
    assert "compare_with_paper" not in _analysis_table(Path("ds"), {"analysis": {}}, None)


def test_split_stamp_round_trip():
    t = np.array([1314194400.48, 1314194400.0, 1314194400.9999999999, 0.5, 1.7e9 + 1e-9])
    sec, nsec = split_stamp(t)
    assert np.all((nsec >= 0) & (nsec < 1_000_000_000))
    np.testing.assert_array_equal(sec + nsec * 1e-9, t)


@pytest.mark.parametrize(("version", "storage"), KINDS, ids=KIND_IDS)
def test_tables(bags, native_data, version, storage):
    _, tables = bags[version, storage, "navsat_imu"]
    name = "run.bag" if version == 1 else "run"
    assert tables["ins"] == {
        "format": "rosbag",
        "path": name,
        "time_base": "unix",
        "position": "geodetic",
        "attitude": "enu_flu",
        "fix_topic": "/gps/fix",
        "imu_topic": "/imu/data",
    }
    assert tables["laser"] == {
        "format": "rosbag",
        "path": name,
        "time_base": "unix",
        "topic": "/scan",
    }
    an = native_data["doc"]["analysis"]
    assert tables["analysis"]["window_l_m"] == an["window_l_m"]
    assert tables["analysis"]["compare_with_paper"] is an["compare_with_paper"] is False
    assert tables["analysis"]["l_origin_time_s"] == pytest.approx(
        float(_unix(native_data, an["l_origin_time_s"])), abs=1e-8
    )
    _, odo = bags[version, storage, "odometry"]
    assert odo["ins"]["topic"] == "/odom"
    assert odo["ins"]["position"] == "local_enu"
    assert odo["ins"]["attitude"] == "enu_flu"


@pytest.mark.parametrize(("version", "storage"), KINDS, ids=KIND_IDS)
@pytest.mark.parametrize("ins_messages", ["navsat_imu", "odometry"])
def test_scans_round_trip(bags, native_data, version, storage, ins_messages):
    path, tables = bags[version, storage, ins_messages]
    blocks = list(iter_scans_rosbag(path, _spec_laser(tables), chunk_scans=300))
    scans = native_data["scans"]
    assert [b.first_scan for b in blocks] == list(range(0, len(scans), 300))
    assert all(len(b) <= 300 for b in blocks)
    stamps = np.concatenate([b.stamps for b in blocks])
    assert stamps.dtype == np.float64
    np.testing.assert_allclose(stamps, scans.stamp.to_numpy(), rtol=0, atol=1e-8)
    ranges = np.concatenate([b.ranges for b in blocks])
    inten = np.concatenate([b.intensities for b in blocks])
    assert ranges.dtype == np.float64 and inten.dtype == np.float64
    np.testing.assert_array_equal(ranges, np.stack(scans.ranges.to_numpy()).astype(np.float64))
    np.testing.assert_array_equal(inten, np.stack(scans.intensities.to_numpy()).astype(np.float64))
    # LaserScan carries its angle and range fields as float32.
    for name in ("angle_min", "angle_increment", "time_increment", "range_min", "range_max"):
        got = np.concatenate([getattr(b, name) for b in blocks])
        want = scans[name].to_numpy().astype(np.float32).astype(np.float64)
        np.testing.assert_array_equal(got, want, err_msg=name)
    # Without a topic the reader takes the unique LaserScan topic.
    unnamed = LaserSource(format="rosbag", path=tables["laser"]["path"])
    first = next(iter_scans_rosbag(path, unnamed, chunk_scans=5))
    np.testing.assert_array_equal(first.stamps, blocks[0].stamps[:5])


@pytest.mark.parametrize(("version", "storage"), KINDS, ids=KIND_IDS)
def test_navsat_imu_round_trip(bags, native_data, version, storage):
    path, tables = bags[version, storage, "navsat_imu"]
    rec = read_ins_rosbag(path, _spec_ins(tables))
    ins = native_data["ins"]
    assert rec.kind == "geodetic_enu"
    assert len(rec) == len(ins)
    assert rec.t.dtype == np.float64
    np.testing.assert_allclose(rec.t, _unix(native_data, ins.time_sow_s), rtol=0, atol=1e-8)
    np.testing.assert_allclose(rec.lat_deg, ins.lat_deg, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec.lon_deg, ins.lon_deg, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec.h_m, ins.alt_m, rtol=0, atol=1e-6)
    # The attitude at its own rate (here the fixes' times, as synth writes both).
    np.testing.assert_allclose(rec.att_t, rec.t, rtol=0, atol=1e-8)
    R = Rotation.from_quat(rec.att_quat_xyzw).as_matrix()
    np.testing.assert_allclose(R, _native_R(ins), rtol=0, atol=1e-9)
    # Unnamed topics: the unique NavSatFix and Imu topics.
    again = read_ins_rosbag(path, InsSource(format="rosbag", path=tables["ins"]["path"]))
    np.testing.assert_array_equal(again.t, rec.t)


@pytest.mark.parametrize(("version", "storage"), KINDS, ids=KIND_IDS)
def test_odometry_round_trip(bags, native_data, version, storage):
    path, tables = bags[version, storage, "odometry"]
    rec = read_ins_rosbag(path, _spec_ins(tables))
    ins = native_data["ins"]
    origin = _origin(native_data)
    assert rec.kind == "local_enu"
    np.testing.assert_allclose(rec.t, _unix(native_data, ins.time_sow_s), rtol=0, atol=1e-8)
    e, n, u = LocalENU(origin).to_enu(ins.lat_deg, ins.lon_deg, ins.alt_m)
    np.testing.assert_allclose(rec.position_enu, np.column_stack([e, n, u]), rtol=0, atol=1e-6)
    want = local_level_to_enu(ins.lat_deg, ins.lon_deg, origin) @ _native_R(ins)
    R = Rotation.from_quat(rec.quat_xyzw).as_matrix()
    np.testing.assert_allclose(R, want, rtol=0, atol=1e-9)
    # position = "local_enu" with no topic named: the unique Odometry/PoseStamped topic.
    spec = InsSource(format="rosbag", path="run", position="local_enu", attitude="enu_flu")
    np.testing.assert_array_equal(read_ins_rosbag(path, spec).t, rec.t)


def _write_custom_bag(path: Path, version: int, messages: list[tuple[str, str, object]]):
    """A bag with the given (topic, msgtype, message) list, one message each, at t = 1 s."""
    from rosbags.typesys import Stores, get_typestore

    if version == 1:
        from rosbags.rosbag1 import Writer

        store = get_typestore(Stores.ROS1_NOETIC)
        writer, ser = Writer(path), store.serialize_ros1
    else:
        from rosbags.rosbag2 import Writer

        store = get_typestore(Stores.ROS2_HUMBLE)
        writer, ser = Writer(path, version=9), store.serialize_cdr
    with writer:
        for topic, msgtype, build in messages:
            conn = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conn, 1_000_000_000, ser(build(store.types), msgtype))


def _string(types):
    return types["std_msgs/msg/String"](data="not a scan")


@pytest.mark.parametrize("version", [1, 2], ids=["ros1", "ros2"])
def test_missing_laser_topic(bags, version):
    storage = "sqlite3"
    path, tables = bags[version, storage, "navsat_imu"]
    spec = LaserSource(format="rosbag", path="x", topic="/velodyne_scan")
    with pytest.raises(DataError) as err:
        next(iter_scans_rosbag(path, spec))
    msg = str(err.value)
    assert "\n" not in msg
    assert str(path) in msg and "/velodyne_scan" in msg and "/scan" in msg


@pytest.mark.parametrize("version", [1, 2], ids=["ros1", "ros2"])
def test_ins_only_bag_has_no_scans(tmp_path, version):
    def fix(types):
        T = types
        hdr = {"stamp": T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), "frame_id": "ins"}
        if version == 1:
            hdr["seq"] = 0
        return T["sensor_msgs/msg/NavSatFix"](
            header=T["std_msgs/msg/Header"](**hdr),
            status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
            latitude=40.0,
            longitude=-80.0,
            altitude=300.0,
            position_covariance=np.zeros(9),
            position_covariance_type=0,
        )

    path = tmp_path / ("ins.bag" if version == 1 else "ins")
    _write_custom_bag(path, version, [("/gps/fix", "sensor_msgs/msg/NavSatFix", fix)])
    with pytest.raises(DataError) as err:
        next(iter_scans_rosbag(path, LaserSource(format="rosbag", path="x", topic="/scan")))
    msg = str(err.value)
    assert str(path) in msg and "/scan" in msg and "/gps/fix" in msg
    with pytest.raises(DataError, match="no sensor_msgs/msg/LaserScan topic"):
        next(iter_scans_rosbag(path, LaserSource(format="rosbag", path="x")))
    # An Imu is needed as well as the fix.
    with pytest.raises(DataError, match="sensor_msgs/msg/Imu"):
        read_ins_rosbag(path, InsSource(format="rosbag", path="x"))


@pytest.mark.parametrize("version", [1, 2], ids=["ros1", "ros2"])
def test_unexpected_message_type(tmp_path, version):
    path = tmp_path / ("s.bag" if version == 1 else "s")
    _write_custom_bag(path, version, [("/scan", "std_msgs/msg/String", _string)])
    with pytest.raises(DataError) as err:
        next(iter_scans_rosbag(path, LaserSource(format="rosbag", path="x", topic="/scan")))
    msg = str(err.value)
    assert str(path) in msg and "std_msgs/msg/String" in msg
    assert "sensor_msgs/msg/LaserScan" in msg
    with pytest.raises(DataError, match="std_msgs/msg/String"):
        next(iter_scans_rosbag(path, LaserSource(format="rosbag", path="x")))
    with pytest.raises(DataError, match="std_msgs/msg/String"):
        read_ins_rosbag(path, InsSource(format="rosbag", path="x", topic="/scan"))


def test_several_candidate_topics(tmp_path):
    def scan(types):
        T = types
        return T["sensor_msgs/msg/LaserScan"](
            header=T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="laser"
            ),
            angle_min=0.0,
            angle_max=1.0,
            angle_increment=0.5,
            time_increment=0.0,
            scan_time=0.0,
            range_min=0.1,
            range_max=10.0,
            ranges=np.ones(3, dtype=np.float32),
            intensities=np.zeros(0, dtype=np.float32),
        )

    path = tmp_path / "two"
    msgtype = "sensor_msgs/msg/LaserScan"
    _write_custom_bag(path, 2, [("/front", msgtype, scan), ("/rear", msgtype, scan)])
    with pytest.raises(DataError) as err:
        next(iter_scans_rosbag(path, LaserSource(format="rosbag", path="x")))
    assert str(path) in str(err.value) and "/front" in str(err.value)
    assert "/rear" in str(err.value)
    block = next(iter_scans_rosbag(path, LaserSource(format="rosbag", path="x", topic="/rear")))
    assert block.ranges.shape == (1, 3)
    np.testing.assert_array_equal(block.intensities, 0.0)  # the message has none


def test_empty_topic_and_bad_bag(tmp_path):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    path = tmp_path / "empty"
    with Writer(path, version=9) as w:
        w.add_connection(
            "/scan", "sensor_msgs/msg/LaserScan", typestore=get_typestore(Stores.ROS2_HUMBLE)
        )
    with pytest.raises(DataError, match="no messages"):
        next(iter_scans_rosbag(path, LaserSource(format="rosbag", path="x")))

    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"this is not a bag\n")
    with pytest.raises(DataError, match="not a ROS bag") as err:
        read_ins_rosbag(junk, InsSource(format="rosbag", path="x"))
    assert str(junk) in str(err.value) and "\n" not in str(err.value)
    assert "'this is not a bag'" in str(err.value)
    junk.write_bytes(b"")
    with pytest.raises(DataError, match="not a ROS bag: the file is empty"):
        read_ins_rosbag(junk, InsSource(format="rosbag", path="x"))
    with pytest.raises(DataError, match="does not exist"):
        read_ins_rosbag(tmp_path / "nothing.bag", InsSource(format="rosbag", path="x"))


def _topic_messages(path: Path):
    """{topic: (msgtype, serialised messages, AnyReader's messages), is ROS2} of a bag."""
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        out = {}
        for name, info in reader.topics.items():
            conns = [c for c in reader.connections if c.topic == name]
            raws = [raw for _, _, raw in reader.messages(connections=conns)]
            out[name] = (info.msgtype, raws, [reader.deserialize(r, info.msgtype) for r in raws])
        return out, reader.is2


def _fields(msgtype: str, msgs) -> dict[str, np.ndarray]:
    """What the bulk decoder reads, taken from AnyReader's message objects."""
    col = lambda get: np.array([get(m) for m in msgs])  # noqa: E731
    out = {
        "sec": col(lambda m: m.header.stamp.sec),
        "nanosec": col(lambda m: m.header.stamp.nanosec),
    }
    quat = lambda q: (q.x, q.y, q.z, q.w)  # noqa: E731
    if msgtype.endswith("LaserScan"):
        for k in ("angle_min", "angle_max", "angle_increment", "time_increment", "scan_time"):
            out[k] = col(lambda m, k=k: getattr(m, k))
        out |= {k: col(lambda m, k=k: getattr(m, k)) for k in ("range_min", "range_max")}
        out["ranges"] = np.stack([m.ranges for m in msgs])
        out["intensities"] = np.stack([m.intensities for m in msgs])
    elif msgtype.endswith("NavSatFix"):
        out["status"] = col(lambda m: m.status.status)
        out["service"] = col(lambda m: m.status.service)
        out |= {k: col(lambda m, k=k: getattr(m, k)) for k in ("latitude", "longitude", "altitude")}
    elif msgtype.endswith("Imu"):
        out["orientation"] = col(lambda m: quat(m.orientation))
    else:  # Odometry
        out["position"] = col(
            lambda m: (m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z)
        )
        out["orientation"] = col(lambda m: quat(m.pose.pose.orientation))
    return out


@pytest.mark.parametrize(("version", "storage"), KINDS, ids=KIND_IDS)
@pytest.mark.parametrize("ins_messages", ["navsat_imu", "odometry"])
def test_bulk_decoding_equals_anyreader_field_by_field(bags, version, storage, ins_messages):
    """Every topic of the bags `aamr synth` writes (ROS1, ROS2 sqlite3 and MCAP) is
    decoded in bulk, each field equal to AnyReader's deserialisation of each message."""
    path, _ = bags[version, storage, ins_messages]
    topics, is2 = _topic_messages(path)
    assert is2 == (version == 2)
    assert len(topics) == (3 if ins_messages == "navsat_imu" else 2)
    for name, (msgtype, raws, msgs) in topics.items():
        got = decode_bulk(raws, msgtype, is2)
        assert got is not None, name
        want = _fields(msgtype, msgs)
        assert set(want) <= set(got), (name, set(want) - set(got))
        for k, v in want.items():
            assert got[k].shape == v.shape, (name, k)
            np.testing.assert_array_equal(got[k], v, err_msg=f"{name}.{k}")


@pytest.mark.parametrize("version", [1, 2], ids=["ros1", "ros2"])
def test_scans_of_several_layouts_are_read_one_by_one(bags, monkeypatch, version):
    """Messages that do not share one layout (here a longer frame_id in one of them) are
    not decoded in bulk; the message-by-message reader gives the blocks the bulk decoder
    gives."""
    import aamr_pipeline.ingest.readers.rosbag as rb

    path, tables = bags[version, "sqlite3", "navsat_imu"]
    topics, is2 = _topic_messages(path)
    msgtype, raws, msgs = next(v for v in topics.values() if v[0].endswith("LaserScan"))
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE if is2 else Stores.ROS1_NOETIC)
    ser = store.serialize_cdr if is2 else store.serialize_ros1
    msgs[1].header.frame_id = msgs[1].header.frame_id + "_rear"
    mixed = [raws[0], bytes(ser(msgs[1], msgtype)), *raws[2:]]
    assert decode_bulk(mixed, msgtype, is2) is None
    assert decode_bulk(mixed[1:2], msgtype, is2)["ranges"].shape == (1, len(msgs[1].ranges))

    spec = _spec_laser(tables)
    bulk = list(iter_scans_rosbag(path, spec, chunk_scans=300))
    ins_bulk = read_ins_rosbag(path, _spec_ins(tables))
    monkeypatch.setattr(rb, "decode_bulk", lambda *a: None)
    one_by_one = list(iter_scans_rosbag(path, spec, chunk_scans=300))
    ins_one = read_ins_rosbag(path, _spec_ins(tables))
    assert len(bulk) == len(one_by_one)
    for a, b in zip(bulk, one_by_one, strict=True):
        for k in ("stamps", "ranges", "intensities", "angle_min", "angle_increment"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
        for k in ("time_increment", "range_min", "range_max"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
        assert a.first_scan == b.first_scan
    np.testing.assert_array_equal(ins_bulk.t, ins_one.t)
    np.testing.assert_array_equal(ins_bulk.quat_xyzw, ins_one.quat_xyzw)
    np.testing.assert_array_equal(ins_bulk.lat_deg, ins_one.lat_deg)


@pytest.mark.parametrize(("version", "storage"), KINDS, ids=KIND_IDS)
def test_a_bag_with_the_ins_and_the_scans_is_opened_once(bags, monkeypatch, version, storage):
    """Within kept_open, reading the INS and then the scans of one bag opens it (and
    reads its index) once, and reads what two separate openings read."""
    from rosbags.highlevel import AnyReader

    from aamr_pipeline.ingest.readers import rosbag

    path, tables = bags[version, storage, "navsat_imu"]
    alone = rosbag.read_ins_rosbag(path, _spec_ins(tables))
    scans_alone = list(rosbag.iter_scans_rosbag(path, _spec_laser(tables), 50))
    opened = []
    real_open = AnyReader.open
    monkeypatch.setattr(AnyReader, "open", lambda self: (opened.append(1), real_open(self))[1])
    with rosbag.kept_open(path):
        ins = rosbag.read_ins_rosbag(path, _spec_ins(tables))
        scans = list(rosbag.iter_scans_rosbag(path, _spec_laser(tables), 50))
        assert len(opened) == 1
    assert not rosbag._KEPT
    np.testing.assert_array_equal(ins.t, alone.t)
    np.testing.assert_array_equal(ins.quat_xyzw, alone.quat_xyzw)
    assert len(scans) == len(scans_alone) > 1
    for a, b in zip(scans, scans_alone, strict=True):
        np.testing.assert_array_equal(a.ranges, b.ranges)
        np.testing.assert_array_equal(a.stamps, b.stamps)
    rosbag.read_ins_rosbag(path, _spec_ins(tables))
    assert len(opened) == 2  # outside the block, each read opens the bag again


def _rechunked(src: Path, dst: Path, threshold: int, compression: str | None) -> Path:
    """The messages of the ROS1 bag ``src`` written again in chunks of about
    ``threshold`` bytes (lz4 or none), with rosbags' own reader and writer."""
    from rosbags.rosbag1 import Reader, Writer

    writer = Writer(dst)
    writer.chunk_threshold = threshold
    if compression:
        writer.set_compression(Writer.CompressionFormat[compression])
    with Reader(src) as reader, writer:
        conns = {}
        for c in reader.connections:
            conns[c.id] = writer.add_connection(
                c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest
            )
        for c, t, raw in reader.messages():
            writer.write(conns[c.id], t, raw)
    return dst


@pytest.mark.parametrize("compression", [None, "BZ2", "LZ4"])
def test_ros1_messages_read_from_the_chunks_are_rosbags_own(bags, tmp_path, compression):
    """A ROS1 bag's messages are read a chunk at a time (records gathered with NumPy):
    byte for byte rosbags' own, in its order, over many chunks; when a chunk's records
    are not as expected, the rest comes through rosbags, still all of it in order."""
    from rosbags.highlevel import AnyReader

    import aamr_pipeline.ingest.readers.rosbag_chunks as rb

    src, _ = bags[1, "sqlite3", "navsat_imu"]
    path = _rechunked(src, tmp_path / "many.bag", 20_000, compression)
    with AnyReader([path]) as reader:
        assert len(reader.readers[0].chunks) > 5
        for topic in reader.topics:
            conns = [c for c in reader.connections if c.topic == topic]
            want = [raw for _, _, raw in reader.messages(connections=conns)]
            fast = rb._chunk_raws(reader, conns)
            got = []
            with pytest.raises(StopIteration) as end:
                while True:
                    got.append(next(fast))
            assert end.value.value is True and got == want, topic

            calls = {"n": 0}
            records = rb._records

            def refuse_third(raw, offsets, conn, layout, calls=calls, records=records):
                calls["n"] += 1
                return (None, layout) if calls["n"] == 3 else records(raw, offsets, conn, layout)

            rb._records = refuse_third
            try:
                assert list(rb._raws(reader, path, topic)) == want
            finally:
                rb._records = records
            assert calls["n"] == 3


def _mcap_bag(path: Path, compressed: bool) -> Path:
    """A ROS 2 MCAP bag of several chunks (rosbags closes one at 1 MiB): two String
    topics interleaved, 1 kB messages, stamps repeating in threes (ties in and across
    chunks)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compressed:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        conns = [writer.add_connection(t, "std_msgs/msg/String", typestore=store) for t in "ab"]
        for i in range(5000):
            text = f"{i:06d}" + "x" * (1000 + i % 7)
            msg = store.types["std_msgs/msg/String"](data=text)
            writer.write(
                conns[i % 2], 1_000_000 * (i // 3), store.serialize_cdr(msg, msg.__msgtype__)
            )
    return path


@pytest.mark.parametrize("compressed", [False, True], ids=["plain", "zstd"])
def test_mcap_messages_read_from_the_chunks_are_rosbags_own(tmp_path, compressed):
    """An MCAP bag's messages are read a chunk at a time through its message index: byte
    for byte rosbags' own, in its order (ties included), over many chunks; when a
    chunk's records are not as its index says, the rest comes through rosbags."""
    from rosbags.highlevel import AnyReader

    import aamr_pipeline.ingest.readers.rosbag_chunks as rb

    path = _mcap_bag(tmp_path / "many", compressed)
    with AnyReader([path]) as reader:
        assert len(reader.readers[0].storage.storages[0].chunks) > 3
        for topic in reader.topics:
            conns = [c for c in reader.connections if c.topic == topic]
            want = [raw for _, _, raw in reader.messages(connections=conns)]
            fast = rb._chunk_raws(reader, conns)
            got = []
            with pytest.raises(StopIteration) as end:
                while True:
                    got.append(next(fast))
            assert end.value.value is True and got == want, topic

            calls = {"n": 0}
            chunk = rb._mcap_chunk

            def refuse_second(*args, calls=calls, chunk=chunk):
                calls["n"] += 1
                return None if calls["n"] == 2 else chunk(*args)

            rb._mcap_chunk = refuse_second
            try:
                assert list(rb._raws(reader, path, topic)) == want
            finally:
                rb._mcap_chunk = chunk
            assert calls["n"] == 2


def test_sqlite3_bags_are_read_through_rosbags(bags):
    """ROS 2 sqlite3 bags are not read from chunks: rosbags reads them."""
    from rosbags.highlevel import AnyReader

    import aamr_pipeline.ingest.readers.rosbag_chunks as rb

    path, _ = bags[2, "sqlite3", "navsat_imu"]
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic == next(iter(reader.topics))]
        with pytest.raises(StopIteration) as end:
            next(rb._chunk_raws(reader, conns))
        assert end.value.value is False


# ------------------------------------------------------------- ROS 1 bags through `aamr`
# As a user runs it: `aamr synth --format rosbag1`, the bag rewritten or damaged, then
# `aamr ingest`.


@pytest.fixture(scope="module")
def ros1_dataset(tmp_path_factory) -> Path:
    ds = tmp_path_factory.mktemp("ros1") / "ds"
    aamr(
        "synth", str(ds), "--scenario", "flat", "--length", "0.5", "--noise", "0",
        "--format", "rosbag1",
    )  # fmt: skip
    assert (ds / "run.bag").is_file()
    return ds


@pytest.fixture(scope="module")
def ros1_ingested(ros1_dataset, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ros1-run") / "run"
    aamr("ingest", str(ros1_dataset), "--out", str(out))
    return out / "ingest"


def _with_bag(ros1_dataset: Path, tmp_path: Path, bag: bytes | None = None) -> Path:
    """A copy of the dataset's dataset.toml, beside ``bag`` as its run.bag (if given)."""
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "dataset.toml").write_bytes((ros1_dataset / "dataset.toml").read_bytes())
    if bag is not None:
        (ds / "run.bag").write_bytes(bag)
    return ds


def _refused_line(proc) -> str:
    """The one line `aamr` printed when it refused its input with exit status 2."""
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]


@pytest.mark.parametrize("compression", ["BZ2", "LZ4"])
def test_a_ros1_bag_of_compressed_chunks_gives_the_same_cloud(
    ros1_dataset, ros1_ingested, tmp_path, compression
):
    """A ROS 1 bag whose chunks are bz2 or lz4 compressed (as `rosbag record --bz2/--lz4`
    writes them) ingests to the cloud and trajectory of the uncompressed bag."""
    ds = _with_bag(ros1_dataset, tmp_path)
    _rechunked(ros1_dataset / "run.bag", ds / "run.bag", 200_000, compression)
    data = (ds / "run.bag").read_bytes()
    assert data.count(f"compression={compression.lower()}".encode()) > 3  # several chunks
    assert len(data) < 0.8 * (ros1_dataset / "run.bag").stat().st_size
    out = tmp_path / "run"
    aamr("ingest", str(ds), "--out", str(out))
    for name in ("points.parquet", "trajectory.parquet"):
        got = pq.read_table(out / "ingest" / name)
        want = pq.read_table(ros1_ingested / name)
        assert got.num_rows > 0 and got.equals(want), name


_OLD_V12 = (  # an indexed V1.2 bag begins so: its file header record, padded to 4 kB
    b"#ROSRECORD V1.2\n"
    + (30).to_bytes(4, "little")
    + (18).to_bytes(4, "little")
    + b"index_pos="
    + (280_763).to_bytes(8, "little")
    + (4).to_bytes(4, "little")
    + b"op=\x03"
    + (4066).to_bytes(4, "little")
    + b" " * 4066
)


@pytest.mark.parametrize(
    ("magic", "fragments"),
    [
        (b"#ROSRECORD V1.2\n", ("version 1.2", "#ROSRECORD V1.2", "`rosbag reindex run.bag`")),
        (b"#ROSRECORD V1.1\n", ("version 1.1", "#ROSRECORD V1.1", "`rosbag fix run.bag")),
        (b"#ROSBAG V3.0\n", ("version 3.0", "#ROSBAG V3.0", "reads version 2.0")),
    ],
    ids=["v1.2", "v1.1", "v3.0"],
)
def test_an_old_ros1_bag_version_is_refused_in_one_line(ros1_dataset, tmp_path, magic, fragments):
    """A bag of ROS 1's formats before 2.0 (or after it) was 'cannot open as a ROS bag:
    AnyReaderError: File magic is invalid.': one line naming the version found, that
    rosbags (and rosbags-convert) read 2.0 only, and how to rewrite the bag as 2.0."""
    ds = _with_bag(ros1_dataset, tmp_path, magic + _OLD_V12[16:])
    line = _refused_line(aamr("ingest", str(ds), "--out", str(tmp_path / "run"), check=False))
    for f in (str(ds / "run.bag"), "rosbags-convert", *fragments):
        assert f in line, line
    assert "magic" not in line
    assert not (tmp_path / "run").exists()


def _index_pos(bag: bytes) -> tuple[int, int]:
    """(where the bag header's index_pos value lies, the index's offset) of a ROS 1 bag."""
    at = bag.index(b"index_pos=", 0, 200) + len(b"index_pos=")
    return at, int.from_bytes(bag[at : at + 8], "little")


@pytest.mark.parametrize("cut", ["index-cut", "no-index", "unindexed", "entry-size"])
def test_a_ros1_bag_whose_index_rosbags_cannot_read(ros1_dataset, tmp_path, cut):
    """A version 2.0 bag with its index cut short or missing (a copy stopped early, a
    recorder killed before it wrote the index) or with index records of another entry
    size (CCNYRoboticsLab/scan_tools' demo bags): one line saying so and the fix,
    `rosbag reindex`, not 'AssertionError'."""
    bag = bytearray((ros1_dataset / "run.bag").read_bytes())
    at, index = _index_pos(bag)
    assert 0 < index < len(bag)
    if cut == "index-cut":
        bag = bag[: index + (len(bag) - index) // 2]
    elif cut == "no-index":
        bag = bag[:index]
    elif cut == "unindexed":  # as the recorder leaves it until it closes the bag
        bag = bag[:index]
        bag[at : at + 8] = bytes(8)
    else:  # the first index data record's length: 20 bytes an entry instead of 12
        from rosbags.rosbag1 import Reader

        with Reader(ros1_dataset / "run.bag") as reader:
            chunk = min(reader.chunks.values(), key=lambda c: c.datapos)
        start = chunk.datapos + chunk.datasize  # the chunk's first index data record
        assert int.from_bytes(bag[start : start + 4], "little") == 47
        count_at = bag.index(b"count=", start, start + 51) + len(b"count=")
        count = int.from_bytes(bag[count_at : count_at + 4], "little")
        size_at = start + 4 + 47
        assert int.from_bytes(bag[size_at : size_at + 4], "little") == 12 * count
        bag[size_at : size_at + 4] = (20 * count).to_bytes(4, "little")
    ds = _with_bag(ros1_dataset, tmp_path, bytes(bag))
    line = _refused_line(aamr("ingest", str(ds), "--out", str(tmp_path / "run"), check=False))
    for f in (str(ds / "run.bag"), "#ROSBAG V2.0", "`rosbag reindex run.bag`"):
        assert f in line, line
    if cut == "unindexed":
        assert "without its index" in line, line
    else:
        assert "whose index rosbags cannot read" in line, line
    if cut == "entry-size":
        assert f"an index record of {count} entries is {20 * count} bytes long" in line, line
    assert "AssertionError" not in line


def test_a_file_that_is_no_bag_and_a_bag_not_named_bag(ros1_dataset, tmp_path):
    """A run.bag that is no ROS bag says so; a ROS 1 bag named otherwise than *.bag
    (which rosbags reads as ROS 2 by its name) says to rename it."""
    ds = _with_bag(ros1_dataset, tmp_path, b"PAR1 not a bag at all")
    line = _refused_line(aamr("ingest", str(ds), "--out", str(tmp_path / "run"), check=False))
    assert f"{ds / 'run.bag'}: not a ROS bag" in line and "'PAR1 not a bag at all'" in line
    moved = tmp_path / "moved.dat"
    moved.write_bytes((ros1_dataset / "run.bag").read_bytes())
    with pytest.raises(DataError, match="not named \\*.bag.*rename it to moved.bag"):
        read_ins_rosbag(moved, InsSource(format="rosbag", path="x"))
