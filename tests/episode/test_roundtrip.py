"""Write → read round trips: lossless streams bit-exact, JPEG close, time ranges exact."""

from __future__ import annotations

import numpy as np
import pytest

from mitas_data.episode import EpisodeReader, EpisodeWriter
from mitas_data.errors import EpisodeWriteError, MissingStreamError

from .conftest import T0, Written, rewrite, write_synthetic


def test_lossless_streams_are_bit_exact(good_episode: Written) -> None:
    w = good_episode
    with EpisodeReader(w.path) as ep:
        for stream in ("gelsight", "evetac_frames"):
            times, frames = ep.read_images(stream)
            assert times.tolist() == w.times[stream]
            assert np.array_equal(frames, np.stack(w.images[stream]))
        events = ep.read_events()
        assert events.dtype == w.all_events().dtype
        assert np.array_equal(events, w.all_events())
        poses = ep.read_poses()
        assert poses.times.tolist() == w.times["ee_pose"]
        assert np.array_equal(poses.position, np.stack([p for p, _ in w.poses]))
        assert np.allclose(poses.yaw, [y for _, y in w.poses], atol=1e-12)
        actions = ep.read_actions()
        assert np.array_equal(actions.delta, np.stack(w.actions))
        grip = ep.read_gripper()
        assert grip.width.tolist() == [g[0] for g in w.gripper]
        assert grip.force.tolist() == [g[1] for g in w.gripper]
        assert grip.closed.tolist() == [g[2] for g in w.gripper]
        assert np.array_equal(ep.reference("gelsight"), w.references["gelsight"])
        assert np.array_equal(ep.reference("evetac"), w.references["evetac"])


def test_wrist_jpeg_is_close(good_episode: Written) -> None:
    with EpisodeReader(good_episode.path) as ep:
        times, frames = ep.read_images("wrist")
    ref = np.stack(good_episode.images["wrist"]).astype(float)
    assert times.tolist() == good_episode.times["wrist"]
    mse = np.mean((frames.astype(float) - ref) ** 2)
    assert 10 * np.log10(255**2 / mse) > 30  # PSNR in dB


def test_metadata_and_index(good_episode: Written) -> None:
    with EpisodeReader(good_episode.path) as ep:
        assert ep.info.task == "synthetic" and ep.info.episode_index == 3
        assert ep.success is True
        assert ep.sensors["gelsight"].width == 40 and ep.sensors["gelsight"].height == 30
        for stream, times in good_episode.times.items():
            info = ep.streams[stream]
            assert info.count == len(times)
            assert (info.first_ns, info.last_ns) == (times[0], times[-1])


@pytest.mark.parametrize(("lo_s", "hi_s"), [(0.0, 0.5), (0.9, 1.3), (1.0, 1.0), (2.5, 9.0)])
def test_time_range_reads_exactly_the_range(
    good_episode: Written, lo_s: float, hi_s: float
) -> None:
    lo, hi = T0 + int(lo_s * 1e9), T0 + int(hi_s * 1e9)
    with EpisodeReader(good_episode.path) as ep:
        times, frames = ep.read_images("gelsight", start_ns=lo, end_ns=hi)
        expect = [i for i, t in enumerate(good_episode.times["gelsight"]) if lo <= t < hi]
        assert times.tolist() == [good_episode.times["gelsight"][i] for i in expect]
        if expect:
            assert np.array_equal(
                frames, np.stack([good_episode.images["gelsight"][i] for i in expect])
            )
        events = ep.read_events(start_ns=lo, end_ns=hi)
        all_ev = good_episode.all_events()
        assert np.array_equal(events, all_ev[(all_ev["t"] >= lo) & (all_ev["t"] < hi)])


def test_missing_stream_is_a_clear_error(tmp_path) -> None:
    w = write_synthetic(tmp_path / "ep.mcap", duration_s=0.5, streams=("wrist", "action"))
    with EpisodeReader(w.path) as ep, pytest.raises(MissingStreamError, match="gelsight"):
        ep.read_images("gelsight")


def test_writer_refuses_overwrite_and_bad_samples(tmp_path, good_episode: Written) -> None:
    from mitas_data.episode import EpisodeInfo, SensorInfo

    info = EpisodeInfo(task="t", episode_index=0)
    with pytest.raises(EpisodeWriteError, match="exists"):
        EpisodeWriter(good_episode.path, info=info, sensors={})
    path = tmp_path / "ep.mcap"
    sensors = {"gelsight": SensorInfo("gs", width=4, height=3, rate_hz=25)}
    with (
        pytest.raises(EpisodeWriteError, match="not after"),
        EpisodeWriter(path, info=info, sensors=sensors) as w,
    ):
        w.write_image("gelsight", T0 + 10, np.zeros((3, 4, 3), np.uint8))
        w.write_image("gelsight", T0 + 10, np.zeros((3, 4, 3), np.uint8))
    # an aborted recording keeps its .partial name and never looks finished
    assert not path.exists()
    assert (tmp_path / "ep.mcap.partial").exists()
    with (
        pytest.raises(EpisodeWriteError, match="uint8"),
        EpisodeWriter(tmp_path / "b.mcap", info=info, sensors=sensors) as w,
    ):
        w.write_image("gelsight", T0, np.zeros((3, 4, 3), np.float32))


def test_output_under_a_file_is_a_clear_error(tmp_path) -> None:
    from mitas_data.episode import EpisodeInfo

    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(EpisodeWriteError, match="cannot write"):
        EpisodeWriter(blocker / "ep.mcap", info=EpisodeInfo(task="t", episode_index=0), sensors={})


def test_same_input_gives_same_bytes(tmp_path) -> None:
    a = write_synthetic(tmp_path / "a.mcap", duration_s=1.0, seed=5)
    b = write_synthetic(tmp_path / "b.mcap", duration_s=1.0, seed=5)
    assert a.path.read_bytes() == b.path.read_bytes()


def test_events_round_trip_exactly_under_a_sub_microsecond_stamp(tmp_path) -> None:
    from mitas_data.episode import EVENT_DTYPE, EpisodeInfo, SensorInfo

    stamp = T0 + 1_234_567  # not on a whole microsecond
    ev = np.zeros(4, EVENT_DTYPE)
    ev["t"] = stamp // 1000 * 1000 + np.array([1000, 2000, 2000, 99_000_000])
    ev["x"], ev["y"], ev["p"] = [1, 2, 3, 4], [5, 6, 7, 8], [0, 1, 1, 0]
    sensors = {"evetac": SensorInfo("ev", width=10, height=10, rate_hz=1000)}
    with EpisodeWriter(
        tmp_path / "e.mcap", info=EpisodeInfo(task="t", episode_index=0), sensors=sensors
    ) as w:
        w.write_events(stamp, ev)
    with EpisodeReader(tmp_path / "e.mcap") as ep:
        assert np.array_equal(ep.read_events(), ev)


def test_one_chunk_per_stream_with_its_own_compression(tmp_path) -> None:
    from mcap.reader import make_reader

    w = write_synthetic(tmp_path / "ep.mcap", duration_s=2.5, compression={"gelsight": "zstd"})
    with open(w.path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics = {c.id: c.topic for c in summary.channels.values()}
    seen: dict[str, set[str]] = {}
    for chunk in summary.chunk_indexes:
        (channel,) = chunk.message_index_offsets  # exactly one stream per chunk
        seen.setdefault(topics[channel], set()).add(chunk.compression)
    assert seen["/evetac_frames"] == {"lz4"}
    assert seen["/gelsight"] == {"zstd"}
    assert seen["/wrist"] == seen["/evetac"] == seen["/action"] == {""}
    # at most ~one chunk per stream per second of data
    assert (
        sum(
            1
            for c in summary.chunk_indexes
            if topics[next(iter(c.message_index_offsets))] == "/wrist"
        )
        <= 3
    )
    with EpisodeReader(w.path) as ep:
        assert np.array_equal(ep.read_images("gelsight").frames, np.stack(w.images["gelsight"]))


def _pointcloud(stamp: int, stride: int, blob: bytes, fields: tuple[tuple[str, int, str], ...]):
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

    ref = PointCloud(frame_id="evetac", point_stride=stride, data=blob)
    ref.timestamp.seconds, ref.timestamp.nanos = divmod(stamp, 1_000_000_000)
    ref.timestamp.SetInParent()
    ref.pose.position.SetInParent()
    ref.pose.orientation.w = 1.0
    for name, offset, kind in fields:
        ref.fields.add(name=name, offset=offset, type=PackedElementField.NumericType.Value(kind))
    return ref


def _random_events(stamp: int, n: int, *, whole_us: bool) -> np.ndarray:
    from mitas_data.episode import EVENT_DTYPE

    rng = np.random.default_rng(n)
    ev = np.zeros(n, EVENT_DTYPE)
    if whole_us:
        ev["t"] = stamp // 1000 * 1000 + np.sort(rng.integers(1, 99_000, n)) * 1000
    else:
        ev["t"] = stamp + np.sort(rng.integers(0, 99_999_999, n))
    ev["x"], ev["y"], ev["p"] = (
        rng.integers(0, 640, n),
        rng.integers(0, 480, n),
        rng.integers(0, 2, n),
    )
    return ev


@pytest.mark.parametrize("stamp", [0, 999, 1_000_000_000, T0 + 123_456_789])
@pytest.mark.parametrize("n", [0, 1, 50])
def test_event_packets_serialise_exactly_like_protobuf(stamp: int, n: int) -> None:
    from mitas_data.episode import codec

    ev = _random_events(stamp, n, whole_us=False)  # format 2 keeps every nanosecond
    packed = np.empty(
        n, [("t_lo", "<u4"), ("t_hi", "<i4"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")]
    )
    packed["t_lo"], packed["t_hi"] = ev["t"] & 0xFFFFFFFF, ev["t"] >> 32
    packed["x"], packed["y"], packed["p"] = ev["x"], ev["y"], ev["p"]
    fields = (
        ("t_lo", 0, "UINT32"),
        ("t_hi", 4, "INT32"),
        ("x", 8, "UINT16"),
        ("y", 10, "UINT16"),
        ("p", 12, "UINT8"),
    )
    ref = _pointcloud(stamp, 13, packed.tobytes(), fields)
    fast = codec.encode_events(stamp, ev, frame_id="evetac")
    assert fast == ref.SerializeToString()
    t0, back = codec.decode_events(fast)
    assert t0 == stamp and np.array_equal(back, ev)
    t1, span, stride = codec.scan_event_packet(memoryview(fast))
    assert (t1, stride) == (stamp, 13) and fast[span[0] : span[1]] == packed.tobytes()


@pytest.mark.parametrize("stamp", [999, T0 + 123_456_789])
def test_format_1_event_packets_still_decode(stamp: int) -> None:
    """Format 1 packed x u16, y u16, t u32 (µs after the floored stamp), p u8 in 9 bytes."""
    from mitas_data.episode import codec

    ev = _random_events(stamp, 40, whole_us=True)
    packed = np.empty(len(ev), [("x", "<u2"), ("y", "<u2"), ("t", "<u4"), ("p", "u1")])
    packed["x"], packed["y"], packed["p"] = ev["x"], ev["y"], ev["p"]
    packed["t"] = (ev["t"] - stamp // 1000 * 1000) // 1000
    fields = (("x", 0, "UINT16"), ("y", 2, "UINT16"), ("t", 4, "UINT32"), ("p", 8, "UINT8"))
    data = _pointcloud(stamp, 9, packed.tobytes(), fields).SerializeToString()
    t0, back = codec.decode_events(data)
    assert t0 == stamp and np.array_equal(back, ev)
    t1, span, stride = codec.scan_event_packet(memoryview(data))
    assert (t1, stride) == (stamp, 9)
    assert np.array_equal(codec.unpack_events(data[span[0] : span[1]], stride=9, stamp_ns=t1), ev)


def test_reader_reads_a_format_1_episode(tmp_path, good_episode: Written) -> None:
    """A file whose event packets use the format-1 layout (9 bytes, µs offsets) reads the same
    events through the per-packet path, whole range and time ranges alike."""
    import dataclasses

    from mitas_data.episode import codec

    fields = (("x", 0, "UINT16"), ("y", 2, "UINT16"), ("t", 4, "UINT32"), ("p", 8, "UINT8"))

    def to_v1(stream, msg):
        if stream != "evetac":
            return msg
        stamp, ev = codec.decode_events(msg.data)
        packed = np.empty(len(ev), [("x", "<u2"), ("y", "<u2"), ("t", "<u4"), ("p", "u1")])
        packed["x"], packed["y"], packed["p"] = ev["x"], ev["y"], ev["p"]
        packed["t"] = (ev["t"] - stamp // 1000 * 1000) // 1000
        data = _pointcloud(stamp, 9, packed.tobytes(), fields).SerializeToString()
        return dataclasses.replace(msg, data=data)

    def version_1(name, data):
        return {**data, "format_version": "1.0"} if name == "mitas.episode" else data

    old = rewrite(good_episode.path, tmp_path / "v1.mcap", message=to_v1, metadata=version_1)
    want = good_episode.all_events()
    assert np.all(want["t"] % 1000 == 0)  # format 1 keeps whole microseconds only
    with EpisodeReader(old) as ep, EpisodeReader(good_episode.path) as new:
        assert np.array_equal(ep.read_events(), want)
        lo, hi = int(want["t"][len(want) // 3]), int(want["t"][2 * len(want) // 3])
        assert np.array_equal(
            ep.read_events(start_ns=lo, end_ns=hi), new.read_events(start_ns=lo, end_ns=hi)
        )
