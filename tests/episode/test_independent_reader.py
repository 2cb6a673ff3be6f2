"""An independent MCAP reader (Node.js: @mcap/core + protobufjs, what Foxglove uses) decodes every
message of an episode from the schemas embedded in the file, and sees what was written.

Needs ``node`` and ``npm ci --prefix tests/js``; without them these tests fail (never skip).
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mitas_data.episode import EVENT_DTYPE, EpisodeInfo, EpisodeReader, EpisodeWriter, SensorInfo

JS_DIR = Path(__file__).resolve().parents[1] / "js"
DECODE = JS_DIR / "decode.mjs"
T0 = 1_765_000_000_123_456_789  # not a round number: catches seconds/nanos mix-ups
# Real rig rates (Hz) and image sizes (H, W).
RATES = {
    "wrist": 25.0,
    "gelsight": 25.0,
    "evetac": 1000.0,
    "evetac_frames": 200.0,
    "ee_pose": 15.0,
    "action": 15.0,
    "gripper": 15.0,
}
SIZES = {
    "wrist": (480, 640),
    "gelsight": (240, 320),
    "evetac": (480, 640),
    "evetac_frames": (120, 160),
}
# The standard schema of each stream's topic (ARCHITECTURE.md / spec.py).
SCHEMAS = {
    "/wrist": "foxglove.CompressedImage",
    "/gelsight": "foxglove.RawImage",
    "/evetac": "foxglove.PointCloud",
    "/evetac_frames": "foxglove.RawImage",
    "/ee_pose": "foxglove.PoseInFrame",
    "/action": "mitas.v1.Action",
    "/gripper": "mitas.v1.Gripper",
}
# Independent statement of the format-2 packed event layout: absolute time in int ns split into
# t_lo u32 and t_hi i32, then x u16, y u16, p u8; 13 bytes.
PACKED = np.dtype([("t_lo", "<u4"), ("t_hi", "<i4"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")])
EVENT_LAYOUT = [
    {"name": "t_lo", "offset": 0, "type": "UINT32"},
    {"name": "t_hi", "offset": 4, "type": "INT32"},
    {"name": "x", "offset": 8, "type": "UINT16"},
    {"name": "y", "offset": 10, "type": "UINT16"},
    {"name": "p", "offset": 12, "type": "UINT8"},
]


@dataclass
class Written:
    """What the test wrote: per stream log times, publish times and payloads."""

    path: Path
    log: dict[str, list[int]] = field(default_factory=dict)
    pub: dict[str, list[int]] = field(default_factory=dict)
    images: dict[str, list[np.ndarray]] = field(default_factory=dict)
    events: list[tuple[int, np.ndarray]] = field(default_factory=list)
    rows: dict[str, list[list[Any]]] = field(default_factory=dict)
    info: EpisodeInfo | None = None


def run_decoder(path: Path) -> dict[str, Any]:
    """Run ``node tests/js/decode.mjs path``; a missing toolchain is a failure, not a skip."""
    node = shutil.which("node")
    if node is None:
        pytest.fail("node is not installed: install Node.js >= 18, then `npm ci --prefix tests/js`")
    if not (JS_DIR / "node_modules" / "@mcap" / "core").is_dir():
        pytest.fail(f"{JS_DIR}/node_modules is missing: run `npm ci --prefix tests/js` first")
    proc = subprocess.run(
        [node, str(DECODE), str(path)], capture_output=True, text=True, timeout=120, check=False
    )
    if proc.returncode != 0:
        pytest.fail(f"decode.mjs failed ({proc.returncode}) on {path}:\n{proc.stderr[-4000:]}")
    result: dict[str, Any] = json.loads(proc.stdout)
    return result


def _smooth_rgb(rng: np.random.Generator, h: int, w: int, k: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([xx // 3 + k, yy // 2 + 2 * k, (xx + yy) // 4 + 3 * k], -1)
    noise = rng.integers(0, 8, (h, w, 3))
    return ((base + noise) % 256).astype(np.uint8)


def write_episode(path: Path, *, duration_s: float = 2.0, seed: int = 0) -> Written:
    """All seven streams at the real rates and sizes, with publish (sensor) times a little
    before the log (receive) times, random events, and both reference attachments."""
    rng = np.random.default_rng(seed)
    sensors = {
        s: SensorInfo(f"model-{s}", f"sn-{i}", *SIZES.get(s, (0, 0))[::-1], RATES[s])
        for i, s in enumerate(RATES)
    }
    info = EpisodeInfo(
        task="key_insertion",
        episode_index=7,
        operator="test:independent-reader",
        robot="sim-4dof",
        rig="test",
        extra={"seed": str(seed)},
    )
    out = Written(path, info=info)
    # Each stream starts at its own offset so first/last times differ between streams.
    plan: list[tuple[int, str]] = []
    for j, (s, rate) in enumerate(RATES.items()):
        n = int(duration_s * rate)
        plan += [(T0 + 1_000_000 * j + round(i * 1e9 / rate), s) for i in range(n)]
    with EpisodeWriter(
        path,
        info=info,
        sensors=sensors,
        calibration={"gelsight.mm_per_px": "0.063"},
        compression={"evetac": "zstd"},  # both compressions a reader must accept
    ) as w:
        w.add_reference("gelsight", _smooth_rgb(rng, *SIZES["gelsight"], 0))
        w.add_reference("evetac", np.full(SIZES["evetac"], 127, np.uint8))
        for t, s in sorted(plan):
            latency = int(rng.integers(100_000, 900_000))  # sensor stamp before receive, ns
            pub = t - latency
            out.log.setdefault(s, []).append(t)
            out.pub.setdefault(s, []).append(pub)
            k = len(out.log[s])
            if s in ("wrist", "gelsight"):
                img = _smooth_rgb(rng, *SIZES[s], k)
                out.images.setdefault(s, []).append(img)
                w.write_image(s, t, img, publish_ns=pub)
            elif s == "evetac_frames":
                img = np.full(SIZES[s], 127, np.uint8)
                hit = rng.random(SIZES[s]) < 0.05
                img[hit] = rng.choice(np.array([112, 142, 97, 157], np.uint8), int(hit.sum()))
                out.images.setdefault(s, []).append(img)
                w.write_image(s, t, img, publish_ns=pub)
            elif s == "evetac":
                n = 0 if k % 7 == 0 else int(rng.integers(0, 400))  # some empty packets
                ev = np.zeros(n, EVENT_DTYPE)
                # whole microseconds (a DVS's resolution), after a stamp that is not
                base = pub // 1000 * 1000
                ev["t"] = base + (1 + np.sort(rng.integers(0, 999, n))) * 1000
                ev["x"] = rng.integers(0, SIZES["evetac"][1], n)
                ev["y"] = rng.integers(0, SIZES["evetac"][0], n)
                ev["p"] = rng.integers(0, 2, n)
                out.events.append((pub, ev))
                w.write_events(t, ev, publish_ns=pub)
            elif s == "ee_pose":
                pos, yaw = rng.normal(0.0, 0.3, 3), float(rng.uniform(-3.0, 3.0))
                q = [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]
                out.rows.setdefault(s, []).append([*pos.tolist(), *q])
                w.write_pose(t, position_m=pos, yaw_rad=yaw, publish_ns=pub)
            elif s == "action":
                a = rng.normal(0.0, 0.01, 4)
                out.rows.setdefault(s, []).append(a.tolist())
                w.write_action(t, a, publish_ns=pub)
            else:  # gripper; every third message without a force reading (NaN)
                width, closed = float(rng.uniform(0, 0.08)), bool(rng.integers(2))
                force = float("nan") if k % 3 == 0 else float(rng.uniform(0, 20))
                out.rows.setdefault(s, []).append([width, force, closed])
                w.write_gripper(t, width_m=width, force_n=force, closed=closed, publish_ns=pub)
        w.set_outcome(success=False)
    return out


def _sha(parts: list[bytes]) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p)
    return h.hexdigest()


def check_common(js: dict[str, Any], path: Path) -> None:
    """What holds for any mitas episode, whoever wrote it."""
    assert js["profile"] == "mitas"
    # one chunk per stream: integrated event images lz4 by default, everything else as is
    assert {"", "lz4"} <= set(js["chunk_compressions"]) <= {"", "lz4", "zstd"}
    assert js["message_count"] == int(js["statistics_message_count"])
    assert js["message_count"] == sum(t["count"] for t in js["topics"].values())
    for topic, t in js["topics"].items():
        assert t["schema"] == SCHEMAS[topic], topic
        assert t["schema_encoding"] == "protobuf" and t["message_encoding"] == "protobuf"
        assert t["channel_metadata"]["mitas.stream"] == topic.lstrip("/")
        assert t["log_time_monotonic"] and t["sequence_contiguous"], topic
        assert t["stamp_equals_publish_time"], topic  # message stamp = publish time
    image_topics = [k for k, t in js["topics"].items() if t["schema"].endswith("Image")]
    assert sorted(image_topics) == ["/evetac_frames", "/gelsight", "/wrist"]
    # The Python mcap library sees the same streams and counts.
    with EpisodeReader(path) as ep:
        for name, info in ep.streams.items():
            t = js["topics"][info.topic]
            assert (t["count"], t["schema"]) == (info.count, info.schema)
            assert int(t["first_log_time"]) == info.first_ns
            assert int(t["last_log_time"]) == info.last_ns
            assert int(t["log_time_sum"]) == sum(int(v) for v in info.log_times), name


def test_independent_reader_decodes_every_message(tmp_path: Path) -> None:
    w = write_episode(tmp_path / "ep.mcap")
    js = run_decoder(w.path)
    check_common(js, w.path)
    topics = js["topics"]
    assert set(topics) == set(SCHEMAS)
    assert js["message_count"] == sum(len(v) for v in w.log.values())

    for stream, log in w.log.items():
        t, pub = topics[f"/{stream}"], w.pub[stream]
        assert t["count"] == len(log), stream
        assert (int(t["first_log_time"]), int(t["last_log_time"])) == (log[0], log[-1]), stream
        assert (int(t["first_publish_time"]), int(t["last_publish_time"])) == (pub[0], pub[-1])
        assert int(t["log_time_sum"]) == sum(log), stream
        assert int(t["stamp_sum"]) == sum(pub), stream

    # wrist: JPEG CompressedImage, 640x480 per its own SOF header, same bytes Python sees.
    c = topics["/wrist"]["checks"]
    assert c["formats"] == ["jpeg"] and c["jpeg_sizes"] == ["640x480"] and c["all_soi_eoi"]
    assert topics["/wrist"]["frame_ids"] == ["wrist_camera"]
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    with EpisodeReader(w.path) as ep:
        jpegs = [CompressedImage.FromString(m.data).data for m in ep.iter_raw("wrist")]
    assert topics["/wrist"]["rows"] == [len(j) for j in jpegs]
    assert topics["/wrist"]["payload_sha256"] == _sha(jpegs)

    # gelsight and evetac_frames: RawImage, bit-exact pixels.
    for stream, enc, ch in (("gelsight", "rgb8", 3), ("evetac_frames", "mono8", 1)):
        c = topics[f"/{stream}"]["checks"]
        h, wd = SIZES[stream]
        assert c["sizes"] == [f"{wd}x{h}"] and c["encodings"] == [enc] and c["steps"] == [wd * ch]
        assert c["all_data_len_ok"]
        frames = w.images[stream]
        assert c["total_bytes"] == sum(f.nbytes for f in frames)
        assert c["pixel_sum"] == sum(int(f.sum(dtype=np.int64)) for f in frames)
        assert topics[f"/{stream}"]["payload_sha256"] == _sha([f.tobytes() for f in frames])

    assert sorted(js["chunk_compressions"]) == ["", "lz4", "zstd"]  # raw events zstd here

    # evetac: PointCloud decoded through its own field descriptions.
    c = topics["/evetac"]["checks"]
    assert c["point_strides"] == [13] and c["all_blob_multiple"] and c["pose_set"]
    assert [json.loads(layout) for layout in c["layouts"]] == [EVENT_LAYOUT]
    allev = np.concatenate([ev for _, ev in w.events])
    assert c["points"] == len(allev)
    assert c["empty_packets"] == sum(len(ev) == 0 for _, ev in w.events) > 0
    t = allev["t"].astype(np.int64)
    sums = {k: int(v) for k, v in c["field_sums"].items()}
    assert sums == {
        "t_lo": int((t & 0xFFFFFFFF).sum()),
        "t_hi": int((t >> 32).sum()),
        "x": int(allev["x"].sum(dtype=np.int64)),
        "y": int(allev["y"].sum(dtype=np.int64)),
        "p": int(allev["p"].sum(dtype=np.int64)),
    }
    assert int(c["t_abs_sum"]) == sum(int(v) for v in allev["t"])
    assert (int(c["t_abs_min"]), int(c["t_abs_max"])) == (
        int(allev["t"].min()),
        int(allev["t"].max()),
    )
    blobs = []
    for _, ev in w.events:
        packed = np.empty(len(ev), PACKED)
        packed["x"], packed["y"], packed["p"] = ev["x"], ev["y"], ev["p"]
        packed["t_lo"] = ev["t"] & 0xFFFFFFFF
        packed["t_hi"] = ev["t"] >> 32
        blobs.append(packed.tobytes())
    assert topics["/evetac"]["payload_sha256"] == _sha(blobs)

    # ee_pose, action, gripper: every decoded value, exactly (JSON doubles round-trip).
    assert topics["/ee_pose"]["rows"] == w.rows["ee_pose"]
    assert topics["/ee_pose"]["frame_ids"] == ["base"]
    assert topics["/action"]["rows"] == w.rows["action"]
    expect_grip = [[wd, "NaN" if math.isnan(f) else f, cl] for wd, f, cl in w.rows["gripper"]]
    assert topics["/gripper"]["rows"] == expect_grip

    # metadata records and attachments.
    md = js["metadata"]
    assert w.info is not None
    assert md["mitas.episode"] == w.info.to_record()
    assert md["mitas.episode"]["task"] == "key_insertion"
    assert md["mitas.episode"]["episode_index"] == "7"
    assert md["mitas.sensors"]["wrist.width"] == "640"
    assert md["mitas.sensors"]["evetac_frames.rate_hz"] == "200.0"
    assert md["mitas.calibration"] == {"gelsight.mm_per_px": "0.063"}
    assert md["mitas.outcome"]["success"] == "false"
    for stream, log in w.log.items():
        assert md["mitas.outcome"][f"count.{stream}"] == str(len(log))
    atts = {a["name"]: a for a in js["attachments"]}
    assert set(atts) == {"gelsight_reference.png", "evetac_reference.png"}
    assert all(a["png"] and a["media_type"] == "image/png" for a in atts.values())


def test_independent_reader_decodes_a_sim_episode(tmp_path: Path) -> None:
    from mitas_data.sim import DEFAULT_TASK, record_sim

    (rec,) = record_sim(tmp_path, task=DEFAULT_TASK, episodes=1, seed=5)
    js = run_decoder(rec.path)
    check_common(js, rec.path)
    topics = js["topics"]
    assert set(topics) == set(SCHEMAS)  # all seven streams, with the standard schemas
    assert {t["topic"].lstrip("/"): t["count"] for t in topics.values()} == rec.counts
    assert topics["/evetac"]["checks"]["points"] == rec.events > 0
    assert topics["/wrist"]["checks"]["formats"] == ["jpeg"]
    assert topics["/wrist"]["checks"]["all_soi_eoi"]

    # Decoded values agree with the episode library's own reader (the Python mcap library).
    with EpisodeReader(rec.path) as ep:
        for stream in ("gelsight", "evetac_frames"):
            times, frames = ep.read_images(stream)
            t = topics[f"/{stream}"]
            n, h, wd = frames.shape[:3]
            assert t["checks"]["sizes"] == [f"{wd}x{h}"]
            assert t["payload_sha256"] == _sha([f.tobytes() for f in frames])
            assert int(t["stamp_sum"]) == sum(int(v) for v in times) and t["count"] == n
        wrist = ep.read_images("wrist").frames
        assert topics["/wrist"]["checks"]["jpeg_sizes"] == [f"{wrist.shape[2]}x{wrist.shape[1]}"]
        ev = ep.read_events()
        c = topics["/evetac"]["checks"]
        assert int(c["t_abs_sum"]) == sum(int(v) for v in ev["t"])  # no int64 overflow
        assert {k: int(v) for k, v in c["field_sums"].items() if k in ("x", "y", "p")} == {
            k: int(ev[k].sum(dtype=np.int64)) for k in ("x", "y", "p")
        }
        assert [json.loads(layout) for layout in c["layouts"]] == [EVENT_LAYOUT]
        poses = ep.read_poses()
        assert np.array_equal(np.array(topics["/ee_pose"]["rows"])[:, :3], poses.position)
        assert np.array_equal(np.array(topics["/action"]["rows"]), ep.read_actions().delta)
        grip = ep.read_gripper()
        assert [r[0] for r in topics["/gripper"]["rows"]] == grip.width.tolist()
        assert js["metadata"] == ep.records
        assert {a["name"] for a in js["attachments"]} == set(ep.attachment_names())
    md = js["metadata"]
    assert md["mitas.episode"]["rig"] == "sim" and md["mitas.episode"]["task"] == DEFAULT_TASK
    assert md["mitas.outcome"]["success"] == str(rec.success).lower()
    assert {"gelsight_reference.png", "evetac_reference.png"} <= {
        a["name"] for a in js["attachments"]
    }
