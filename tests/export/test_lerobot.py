"""``export_lerobot`` on simulated episodes, checked the way LeRobot reads a v3.0 dataset:
info.json templates and features, parquet columns, episode spans, video frame times within
LeRobot's 1e-4 s tolerance, stats, tasks; content against the source episodes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import av
import numpy as np
import pyarrow.parquet as pq
import pytest

from mitas_cli.main import main
from mitas_data.convert.eventfiles import convert_event_file
from mitas_data.episode import EpisodeReader
from mitas_data.errors import ConfigError, MissingStreamError, MitasError, UsageError
from mitas_data.export import export_lerobot
from mitas_data.export.lerobot import DATA_PATH, EVENT_WINDOW_NS, VIDEO_PATH
from mitas_data.sim import record_sim_episode

FPS = 15
TOLERANCE_S = 1e-4  # LeRobotDataset's default tolerance_s
KEYS = ("observation.images.wrist", "observation.images.gelsight", "observation.images.evetac")


@pytest.fixture(scope="module")
def sim_episodes(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("sim")
    return [
        record_sim_episode(root / f"ep{i}.mcap", seed=3, episode_index=i, max_steps=30).path
        for i in range(2)
    ]


@pytest.fixture(scope="module")
def dataset(sim_episodes: list[Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("lr") / "ds"
    r = export_lerobot(sim_episodes, out, fps=FPS)
    assert r.root == out and r.episodes == 2 and r.streams == ("wrist", "gelsight", "evetac")
    return out


def decode(path: Path) -> tuple[list[float], list[np.ndarray]]:
    with av.open(str(path)) as c:
        frames = list(c.decode(video=0))
        return [float(f.pts * f.time_base) for f in frames], [
            f.to_ndarray(format="rgb24") for f in frames
        ]


def latest(times: np.ndarray, t: int) -> int:
    """Index of the latest time <= t, by a plain loop (independent of the library's kernel)."""
    best = 0
    for i, ti in enumerate(times.tolist()):
        if ti <= t:
            best = i
    return best


def test_info_and_layout(dataset: Path) -> None:
    info = json.loads((dataset / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == FPS
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == (
        "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    )
    assert info["total_episodes"] == 2 and info["splits"] == {"train": "0:2"}
    assert info["robot_type"] == "sim-4dof" and info["total_tasks"] == 1
    f = info["features"]
    assert f["observation.state"] == {  # the sim's gripper width is constant: not a feature
        "dtype": "float32",
        "shape": [4],
        "names": ["x", "y", "z", "yaw"],
    }
    mitas = json.loads((dataset / "meta/mitas.json").read_text())
    assert mitas["constant_state"] == {"gripper_width": pytest.approx(0.0026)}
    assert f["observation.evetac.counts"] == {
        "dtype": "uint8",
        "shape": [2, 120, 160],
        "names": ["polarity", "height", "width"],
    }
    assert f["action"]["shape"] == [4] and f["action"]["names"] == ["dx", "dy", "dz", "dyaw"]
    for name in ("frame_index", "episode_index", "index", "task_index"):
        assert f[name] == {"dtype": "int64", "shape": [1], "names": None}
    assert f["timestamp"]["dtype"] == "float32"
    for key in KEYS:
        assert f[key]["dtype"] == "video" and f[key]["shape"] == [120, 160, 3]
        assert f[key]["names"] == ["height", "width", "channels"]
        assert f[key]["info"]["video.fps"] == FPS and f[key]["info"]["video.codec"] == "h264"
        want_pix = "yuv420p" if key.endswith("wrist") else "yuv444p"  # tactile: near-lossless
        assert f[key]["info"]["video.pix_fmt"] == want_pix
    tasks = pq.read_table(dataset / "meta/tasks.parquet")
    assert tasks.column("__index_level_0__").to_pylist() == ["insert the key into the lock"]
    assert tasks.column("task_index").to_pylist() == [0]
    pandas_meta = json.loads(tasks.schema.metadata[b"pandas"])
    assert pandas_meta["index_columns"] == ["__index_level_0__"]


def test_frames_match_the_source(dataset: Path, sim_episodes: list[Path]) -> None:
    info = json.loads((dataset / "meta/info.json").read_text())
    episodes = pq.read_table(dataset / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in episodes] == [0, 1]
    total = 0
    for ep_row, src in zip(episodes, sim_episodes, strict=True):
        data_file = dataset / info["data_path"].format(
            chunk_index=ep_row["data/chunk_index"], file_index=ep_row["data/file_index"]
        )
        rows = pq.read_table(data_file).to_pydict()
        assert set(rows) == {k for k, v in info["features"].items() if v["dtype"] != "video"}
        lo, hi = ep_row["dataset_from_index"], ep_row["dataset_to_index"]
        assert lo == total and hi - lo == ep_row["length"]
        assert ep_row["tasks"] == ["insert the key into the lock"]
        total = hi
        sel = [i for i, e in enumerate(rows["episode_index"]) if e == ep_row["episode_index"]]
        assert rows["index"][sel[0] : sel[-1] + 1] == list(range(lo, hi))
        assert [rows["frame_index"][i] for i in sel] == list(range(hi - lo))
        ts = np.array([rows["timestamp"][i] for i in sel])
        np.testing.assert_allclose(ts, np.arange(hi - lo) / FPS, atol=1e-6)
        with EpisodeReader(src) as ep:
            poses, actions, grip = ep.read_poses(), ep.read_actions(), ep.read_gripper()
            wrist, gel = ep.read_images("wrist"), ep.read_images("gelsight")
            t0 = max(
                ep.streams[s].first_ns
                for s in ("ee_pose", "action", "wrist", "gelsight", "evetac_frames")
            )
        for k, i in enumerate(sel):
            t = t0 + k * 1_000_000_000 // FPS
            j = latest(poses.times, t)
            want = [*poses.position[j], poses.yaw[j]]
            assert grip.width[latest(grip.times, t)] == pytest.approx(0.0026)
            np.testing.assert_allclose(rows["observation.state"][i], want, rtol=1e-6, atol=1e-7)
            np.testing.assert_allclose(
                rows["action"][i], actions.delta[latest(actions.times, t)], rtol=1e-6, atol=1e-7
            )
        for key in KEYS:
            video = dataset / info["video_path"].format(
                video_key=key,
                chunk_index=ep_row[f"videos/{key}/chunk_index"],
                file_index=ep_row[f"videos/{key}/file_index"],
            )
            times, frames = decode(video)
            query = ep_row[f"videos/{key}/from_timestamp"] + ts
            first = round(ep_row[f"videos/{key}/from_timestamp"] * FPS)
            times, frames = times[first : first + hi - lo], frames[first : first + hi - lo]
            assert len(frames) == hi - lo
            assert np.abs(np.array(times) - query).max() < TOLERANCE_S
            span = ep_row[f"videos/{key}/to_timestamp"] - ep_row[f"videos/{key}/from_timestamp"]
            assert span == pytest.approx((hi - lo) / FPS)
            if key.endswith("wrist"):
                for k in (0, len(frames) // 2, len(frames) - 1):
                    src_img = wrist.frames[latest(wrist.times, t0 + k * 1_000_000_000 // FPS)]
                    diff = np.abs(frames[k].astype(int) - src_img.astype(int)).mean()
                    assert diff < 6, diff  # H.264 at crf 23 on a small image
            if key.endswith("gelsight"):
                src = np.stack(
                    [
                        gel.frames[latest(gel.times, t0 + k * 1_000_000_000 // FPS)]
                        for k in range(len(frames))
                    ]
                ).astype(np.float64)
                mse = ((np.stack(frames).astype(np.float64) - src) ** 2).mean()
                assert 10 * np.log10(255**2 / mse) >= 45  # near-lossless
    assert total == info["total_frames"]


def test_stats(dataset: Path) -> None:
    stats = json.loads((dataset / "meta/stats.json").read_text())
    rows = pq.read_table(dataset / "data/chunk-000/file-000.parquet").to_pydict()
    act = np.array(rows["action"], np.float64)
    assert stats["action"]["count"] == [len(act)]
    np.testing.assert_allclose(stats["action"]["mean"], act.mean(axis=0), rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(stats["action"]["min"], act.min(axis=0), rtol=1e-6)
    np.testing.assert_allclose(stats["action"]["q50"], np.quantile(act, 0.5, axis=0), rtol=1e-5)
    assert stats["index"]["max"] == [len(act) - 1]
    for key in KEYS:
        s = stats[key]
        assert np.array(s["mean"]).shape == (3, 1, 1) and np.array(s["q99"]).shape == (3, 1, 1)
        assert 0.0 <= np.array(s["min"]).min() <= np.array(s["max"]).max() <= 1.0
        assert s["count"] == [len(act) * 120 * 160]
    grey = stats["observation.images.evetac"]
    assert np.array(grey["q50"]).ravel().tolist() == [127 / 255] * 3  # decoded "no event" grey
    counts = stats["observation.evetac.counts"]
    assert np.array(counts["mean"]).shape == (2, 1, 1) and counts["count"] == [len(act) * 120 * 160]
    assert counts["max"][0][0][0] >= 1 and counts["q50"] == [[[0.0]], [[0.0]]]


def test_evetac_video_from_raw_events(tmp_path: Path) -> None:
    """An episode with raw events only: the evetac video integrates the last 5 ms."""
    rng = np.random.default_rng(0)
    n = 30_000
    t = np.sort(rng.integers(0, 2_000_000, n)).astype(np.int64)
    np.savez(
        tmp_path / "ev.npz",
        t=t,
        x=rng.integers(0, 32, n).astype(np.uint16),
        y=rng.integers(0, 24, n).astype(np.uint16),
        p=rng.integers(0, 2, n).astype(np.uint8),
    )
    poses = tmp_path / "poses.npz"
    s = np.arange(60) / 30
    np.savez(poses, t_ns=np.round(s * 1e9).astype(np.int64), position=np.c_[s, s, s], yaw=s)
    ep = convert_event_file(tmp_path / "ev.npz", tmp_path / "eps", poses=poses).path
    out = tmp_path / "ds"
    r = export_lerobot([ep], out, fps=10, streams=["evetac"])
    assert r.streams == ("evetac",)
    info = json.loads((out / "meta/info.json").read_text())
    assert info["features"]["observation.images.evetac"]["shape"] == [24, 32, 3]
    assert "observation.images.wrist" not in info["features"]
    assert info["features"]["observation.state"]["names"] == ["x", "y", "z", "yaw"]
    _times, frames = decode(out / "videos/observation.images.evetac/chunk-000/file-000.mp4")
    assert len(frames) == r.frames

    def integrated(rd: EpisodeReader, g: int) -> np.ndarray:
        win = rd.read_events(start_ns=g - EVENT_WINDOW_NS, end_ns=g)
        net = np.zeros((24, 32), np.int64)
        np.add.at(net, (win["y"], win["x"]), np.where(win["p"] > 0, 1, -1))
        return ((127 + 15 * net) % 256).astype(np.float64).ravel()

    with EpisodeReader(ep) as rd:
        t0 = max(rd.streams[x].first_ns for x in ("ee_pose", "action", "evetac"))
        k = 5
        right = integrated(rd, t0 + k * 100_000_000)
        wrong = integrated(rd, t0 + k * 100_000_000 + 20_000_000)
    got = frames[k][..., 0].astype(np.float64).ravel()
    r_right, r_wrong = np.corrcoef(got, right)[0, 1], np.corrcoef(got, wrong)[0, 1]
    assert r_right > 0.6 and r_right > r_wrong + 0.4, (r_right, r_wrong)  # lossy tiny video


def test_bad_requests_leave_nothing(sim_episodes: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "ds"
    with pytest.raises(ConfigError, match="fps"):
        export_lerobot(sim_episodes, out, fps=0)
    with pytest.raises(ConfigError, match="unknown stream"):
        export_lerobot(sim_episodes, out, streams=["depth"])
    ev = tmp_path / "ev.npz"
    np.savez(
        ev,
        t=np.arange(3000) * 1000,
        x=np.zeros(3000, np.uint16),
        y=np.zeros(3000, np.uint16),
        p=np.ones(3000, np.uint8),
    )
    no_pose = convert_event_file(ev, tmp_path / "eps").path
    with pytest.raises(MissingStreamError, match=r"ev\.mcap, stream ee_pose"):
        export_lerobot([*sim_episodes, no_pose], out)
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(sim_episodes[0].read_bytes()[:50_000])
    with pytest.raises(MitasError, match=r"broken\.mcap"):
        export_lerobot([sim_episodes[0], broken], out)
    with pytest.raises(
        ConfigError, match=r"--fps 30 is faster than the action stream \(15\.0 Hz\)"
    ):
        export_lerobot(sim_episodes, out, fps=30)
    from tests.episode.conftest import RATES, write_synthetic

    both = [write_synthetic(tmp_path / f"syn{i}.mcap", duration_s=2.0).path for i in range(2)]
    no_gel = write_synthetic(
        tmp_path / "nogel.mcap", duration_s=2.0, streams=[s for s in RATES if s != "gelsight"]
    ).path
    with pytest.raises(MissingStreamError, match=r"nogel\.mcap, stream gelsight") as err:
        export_lerobot([*both, no_gel], out, fps=10)
    assert err.value.hint == "choose the streams to export: --streams wrist,evetac"
    assert export_lerobot([*both, no_gel], out, fps=10, streams=["wrist"]).episodes == 3
    shutil.rmtree(out)
    assert list(tmp_path.glob("ds*")) == []
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(UsageError, match="exists"):
        export_lerobot(sim_episodes, out)
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


def test_cli(sim_episodes: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli_ds"
    args = ["export", "lerobot", *map(str, sim_episodes), "-o", str(out), "--fps", "10"]
    assert main([*args, "--streams", "wrist,gelsight"]) == 0
    info = json.loads((out / "meta/info.json").read_text())
    assert info["fps"] == 10 and "observation.images.evetac" not in info["features"]
    assert "2 episode(s)" in capsys.readouterr().out
    assert main(args) == 2  # exists
    assert "exists" in capsys.readouterr().err
    assert main([*args, "--overwrite", "--streams", "wrist,nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown stream" in err and "Traceback" not in err
    assert main([*args, "--overwrite", "--task-text", "no-equals"]) == 2
    assert "TASK=TEXT" in capsys.readouterr().err
    text_args = ["--task-text", "key_insertion=open the lock", "--no-event-counts"]
    assert main([*args, "--overwrite", "--streams", "wrist", *text_args]) == 0
    info = json.loads((out / "meta/info.json").read_text())
    assert "observation.evetac.counts" not in info["features"]
    tasks = pq.read_table(out / "meta/tasks.parquet").column("__index_level_0__").to_pylist()
    assert tasks == ["open the lock"]


def test_every_event_survives_in_the_counts(dataset: Path, sim_episodes: list[Path]) -> None:
    """Each frame's ``observation.evetac.counts`` holds every raw event of ``[t − 1/fps, t)``
    at its pixel and polarity: the fraction of the span's events that survive is >= 99 %."""
    info = json.loads((dataset / "meta/info.json").read_text())
    episodes = pq.read_table(dataset / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    table = pq.read_table(dataset / "data/chunk-000/file-000.parquet")
    period = 1_000_000_000 // FPS
    for row, src in zip(episodes, sim_episodes, strict=True):
        lo, hi = row["dataset_from_index"], row["dataset_to_index"]
        got = np.array(table.column("observation.evetac.counts").slice(lo, hi - lo).to_pylist())
        assert got.shape == (hi - lo, 2, 120, 160) and info["fps"] == FPS
        with EpisodeReader(src) as ep:
            t0 = max(
                ep.streams[s].first_ns
                for s in ("ee_pose", "action", "wrist", "gelsight", "evetac_frames", "evetac")
            )
            grid = t0 + np.arange(hi - lo) * 1_000_000_000 // FPS
            ev = ep.read_events(start_ns=int(grid[0]) - period, end_ns=int(grid[-1]))
        want = np.zeros_like(got, dtype=np.int64)
        k = np.searchsorted(grid, ev["t"], side="right")  # frame k covers [t_k - period, t_k)
        np.add.at(want, (k, (ev["p"] == 0).astype(int), ev["y"], ev["x"]), 1)
        survived = np.minimum(got, want).sum() / max(len(ev), 1)
        assert len(ev) > 100 and survived >= 0.99, survived


def test_packed_layout_references_and_no_local_paths(
    sim_episodes: list[Path], tmp_path: Path
) -> None:
    """Small size limits: episodes share files and continue in the next; from_timestamp says
    where each starts. No absolute path of the source anywhere; the GelSight reference goes."""
    out = tmp_path / "packed"
    export_lerobot(
        [*sim_episodes, *sim_episodes],
        out,
        fps=FPS,
        data_file_mb=0.01,
        video_file_mb=1.0,
        task_text={"key_insertion": "put the key in"},
    )
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    key = "observation.images.gelsight"
    files = [(e[f"videos/{key}/file_index"], e[f"videos/{key}/from_timestamp"]) for e in episodes]
    assert len({f for f, _ in files}) >= 2 and any(t > 0 for _, t in files), files
    assert len({e["data/file_index"] for e in episodes}) >= 2
    for e in episodes:
        times, _ = decode(
            out
            / VIDEO_PATH.format(
                video_key=key, chunk_index=0, file_index=e[f"videos/{key}/file_index"]
            )
        )
        first = round(e[f"videos/{key}/from_timestamp"] * FPS)
        assert abs(times[first] - e[f"videos/{key}/from_timestamp"]) < TOLERANCE_S
        rows = pq.read_table(out / DATA_PATH.format(chunk_index=0, file_index=e["data/file_index"]))
        assert e["episode_index"] in rows.column("episode_index").to_pylist()
        assert e["tasks"] == ["put the key in"]
    text = b"".join(p.read_bytes() for p in out.rglob("*") if p.suffix in (".json", ".parquet"))
    assert str(sim_episodes[0].parent).encode() not in text and b"/tmp" not in text
    assert episodes[0]["mitas/source"] == sim_episodes[0].name
    import cv2

    ref = cv2.imread(str(out / episodes[1]["mitas/gelsight_reference"]))[..., ::-1]
    with EpisodeReader(sim_episodes[1]) as ep:
        np.testing.assert_array_equal(ref, ep.reference("gelsight"))
