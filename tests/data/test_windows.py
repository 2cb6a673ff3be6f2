"""Windows cut from small episodes written with EpisodeWriter, against what was written."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mitas_data.data.windows import WindowConfig, cut_windows, index_episode
from mitas_data.episode import EVENT_DTYPE, EpisodeInfo, EpisodeReader, EpisodeWriter, SensorInfo
from mitas_data.errors import ConfigError, MissingStreamError
from mitas_data.functional import latest_at_or_before, sample_times, split_events, stack_events
from mitas_data.sensors import parse_sensors

T0 = 1_700_000_000 * 10**9
MS = 1_000_000
EVETAC_HW = (240, 320)


@dataclass
class Episode:
    """An episode on disk and what was written into it."""

    path: Path
    action_ns: np.ndarray
    actions: np.ndarray
    frame_ns: dict[str, np.ndarray]
    events: np.ndarray
    extra: dict[str, object] = field(default_factory=dict)


def write_episode(
    path: Path,
    *,
    duration_s: float = 1.2,
    seed: int = 0,
    streams: tuple[str, ...] = ("wrist", "gelsight", "evetac", "evetac_frames"),
    start_ms: dict[str, int] | None = None,
    index: int = 0,
    overwrite: bool = False,
) -> Episode:
    """Write a small episode: 15 Hz actions, 25 Hz wrist/GelSight whose frame k has grey value
    (k·7 + seed) mod 256, 1 ms Evetac packets, 200 Hz event frames; returns the written truth."""
    rng = np.random.default_rng(seed)
    start = {"wrist": 3, "gelsight": 11, "evetac": 0, "evetac_frames": 2, **(start_ms or {})}
    n_act = round(duration_s * 15)
    action_ns = T0 + (np.arange(n_act, dtype=np.int64) * 10**9) // 15
    actions = rng.normal(0, 0.01, (n_act, 4))
    sensors = {
        "wrist": SensorInfo("sim-rgb", "sim", 160, 120, 25.0),
        "gelsight": SensorInfo("sim-gs", "sim", 160, 120, 25.0),
        "evetac": SensorInfo("sim-dvs", "sim", EVETAC_HW[1], EVETAC_HW[0], 1000.0),
        "evetac_frames": SensorInfo("sim-dvs", "sim", EVETAC_HW[1], EVETAC_HW[0], 200.0),
        "ee_pose": SensorInfo("sim", "sim", 0, 0, 15.0),
        "action": SensorInfo("sim", "sim", 0, 0, 15.0),
    }
    sensors = {k: v for k, v in sensors.items() if k in streams or k in ("ee_pose", "action")}
    info = EpisodeInfo(task="test", episode_index=index, operator="test", robot="sim-4dof",
                       rig="sim", control_rate_hz=15.0)  # fmt: skip
    frame_ns: dict[str, np.ndarray] = {}
    all_events = []
    end_ns = T0 + int(duration_s * 1e9)
    with EpisodeWriter(path, info=info, sensors=sensors, overwrite=overwrite) as w:
        for i, t in enumerate(action_ns):
            w.write_action(int(t), actions[i])
            w.write_pose(int(t), position_m=(0.0, 0.0, 0.1), yaw_rad=0.0)
        for s in ("wrist", "gelsight"):
            if s in streams:
                ts = np.arange(T0 + start[s] * MS, end_ns, 40 * MS, dtype=np.int64)
                frame_ns[s] = ts
                for k, t in enumerate(ts):
                    img = np.full((120, 160, 3), (k * 7 + seed) % 256, np.uint8)
                    w.write_image(s, int(t), img)
        if "evetac_frames" in streams:
            ts = np.arange(T0 + start["evetac_frames"] * MS, end_ns, 5 * MS, dtype=np.int64)
            frame_ns["evetac_frames"] = ts
            for k, t in enumerate(ts):
                w.write_image("evetac_frames", int(t), np.full(EVETAC_HW, (97 + k) % 256, np.uint8))
        if "evetac" in streams:
            for t in range(T0 + start["evetac"] * MS, end_ns, MS):
                n = int(rng.integers(0, 30))
                ev = np.zeros(n, EVENT_DTYPE)
                ev["t"] = np.sort(t + rng.integers(0, MS, n))
                ev["x"] = rng.integers(0, EVETAC_HW[1], n)
                ev["y"] = rng.integers(0, EVETAC_HW[0], n)
                ev["p"] = rng.integers(0, 2, n)
                w.write_events(t, ev)
                all_events.append(ev)
        w.set_outcome(success=True)
    events = np.concatenate(all_events) if all_events else np.zeros(0, EVENT_DTYPE)
    return Episode(path, action_ns, actions, frame_ns, events)


def build_cache_in_child(args: tuple[str, str, str]) -> dict[str, str]:
    """Prepare every episode of a folder in a cache (run in a spawned process; torch-free).

    Returns entry name → sha256 of its arrays, for comparison across builders."""
    import hashlib

    from mitas_data.data.cache import WindowCache, prepare_episode

    root, cdir, sensors = args
    cache = WindowCache(Path(cdir), 2**40)
    for f in sorted(Path(root).glob("*.mcap")):
        prepare_episode(cache, f, WindowConfig(), parse_sensors(sensors))
    out = {}
    for key in sorted(cache.used):
        h = hashlib.sha256()
        for f in sorted((Path(cdir) / key).glob("*.npy")):
            h.update(np.load(f).tobytes())
        out[key] = h.hexdigest()
    return out


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> Episode:
    return write_episode(tmp_path_factory.mktemp("win") / "ep.mcap")


def test_parse_sensors_and_config():
    assert parse_sensors("V+G+E") == ("wrist", "gelsight", "evetac")
    assert parse_sensors(["evetac", "wrist"]) == ("wrist", "evetac")
    assert parse_sensors("wrist,gelsight") == ("wrist", "gelsight")
    with pytest.raises(ConfigError, match="unknown sensor"):
        parse_sensors("V+X")
    with pytest.raises(ConfigError, match="wrist"):
        parse_sensors("G+E")
    cfg = WindowConfig(horizon=8, wrist_hw=[64, 64])  # type: ignore[arg-type]
    assert WindowConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.fingerprint() != WindowConfig().fingerprint()
    with pytest.raises(ConfigError, match="horizon"):
        WindowConfig(horizon=0)
    with pytest.raises(ConfigError, match="evetac_source"):
        WindowConfig(evetac_source="video")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="unknown"):
        WindowConfig.from_dict({"windows_ns": 5})


def test_full_size_shapes_and_ranges(episode: Episode):
    cfg = WindowConfig()
    sensors = parse_sensors("V+G+E")
    with EpisodeReader(episode.path) as r:
        idx = index_episode(r, cfg, sensors)
        assert len(idx) == len(episode.action_ns)  # repeat policy keeps every control step
        np.testing.assert_array_equal(idx.obs_ns, episode.action_ns)
        out = cut_windows(r, idx, cfg, sensors, [0, 5, len(idx) - 1])
    shapes = cfg.shapes(sensors)
    assert shapes == {
        "wrist": (6, 128, 128),
        "gelsight": (6, 120, 160),
        "evetac": (1, 16, 120, 160),
        "action": (16, 4),
        "action_mask": (16,),
    }
    for key, shape in shapes.items():
        assert out[key].shape == (3, *shape), key
    for key in ("wrist", "gelsight", "evetac", "action"):
        assert out[key].dtype == np.float32
    assert out["wrist"].min() >= 0.0 and out["wrist"].max() <= 1.0
    assert out["evetac"].min() >= -0.5 and out["evetac"].max() <= 0.5
    assert out["evetac"].any()


def test_gelsight_frames_are_latest_at_or_before_samples(episode: Episode):
    cfg = WindowConfig()
    with EpisodeReader(episode.path) as r:
        idx = index_episode(r, cfg, ("wrist", "gelsight"))
        rows = np.arange(len(idx))
        out = cut_windows(r, idx, cfg, ("wrist", "gelsight"), rows)
    ft = episode.frame_ns["gelsight"]
    for i, t in enumerate(episode.action_ns):
        for k, s in enumerate([t - 60 * MS, t]):
            # brute force: latest frame at or before s, the first frame before the stream starts
            cand = [j for j in range(len(ft)) if ft[j] <= s]
            j = cand[-1] if cand else 0
            want = ((j * 7) % 256) / 255.0
            np.testing.assert_allclose(out["gelsight"][i, 3 * k : 3 * k + 3], want, atol=1e-6)
            # wrist is JPEG: a flat grey survives within a grey level or two
            jw = max([j for j in range(len(episode.frame_ns["wrist"]))
                      if episode.frame_ns["wrist"][j] <= s], default=0)  # fmt: skip
            assert abs(out["wrist"][i, 3 * k].mean() - ((jw * 7) % 256) / 255.0) < 3 / 255


def test_evetac_from_events_equals_kernel_on_written_events(episode: Episode):
    cfg = WindowConfig()
    with EpisodeReader(episode.path) as r:
        idx = index_episode(r, cfg, ("wrist", "evetac"))
        out = cut_windows(r, idx, cfg, ("wrist", "evetac"), np.arange(len(idx)))
    ref = stack_events(
        *split_events(episode.events),
        starts_ns=episode.action_ns - 60 * MS,
        window_ns=60 * MS,
        n_bins=16,
        sensor_hw=EVETAC_HW,
        out_hw=(120, 160),
    )
    np.testing.assert_array_equal(out["evetac"][:, 0], ref)
    # the first observation's window starts before the first packet: those bins are empty
    assert not out["evetac"][0, 0, :15].any()


def test_evetac_from_event_frames(episode: Episode):
    cfg = WindowConfig(evetac_source="frames")
    with EpisodeReader(episode.path) as r:
        idx = index_episode(r, cfg, ("wrist", "evetac"))
        out = cut_windows(r, idx, cfg, ("wrist", "evetac"), [10])
    ft = episode.frame_ns["evetac_frames"]
    st = sample_times([episode.action_ns[10]], window_ns=60 * MS, n=16)[0]
    j = latest_at_or_before(ft, st)
    want = np.clip((((97 + j) % 256) - 127) / 255.0, -0.5, 0.5)
    np.testing.assert_allclose(out["evetac"][0, 0, :, 0, 0], want, atol=1e-6)
    assert out["evetac"].shape == (1, 1, 16, 120, 160)


def test_action_chunks_normalised_and_masked_at_end(episode: Episode):
    cfg = WindowConfig(horizon=16)
    n = len(episode.action_ns)
    lo, hi = episode.actions.min(axis=0), episode.actions.max(axis=0)
    with EpisodeReader(episode.path) as r:
        idx = index_episode(r, cfg, ("wrist",))
        out = cut_windows(r, idx, cfg, ("wrist",), np.arange(n), action_min=lo, action_max=hi)
        raw = cut_windows(r, idx, cfg, ("wrist",), [n - 3])
    for i in range(n):
        for j in range(16):
            valid = i + j < n
            assert out["action_mask"][i, j] == valid
            if valid:
                want = 2 * (episode.actions[i + j] - lo) / (hi - lo) - 1
                np.testing.assert_allclose(out["action"][i, j], want, atol=1e-5)
    assert out["action"].min() >= -1 - 1e-6 and out["action"].max() <= 1 + 1e-6
    np.testing.assert_allclose(raw["action"][0, :3], episode.actions[n - 3 :], atol=1e-7)
    assert (raw["action"][0, 3:] == 0).all() and raw["action_mask"][0].sum() == 3


def test_start_policy_drop_keeps_only_windows_inside_every_stream(tmp_path: Path):
    ep = write_episode(tmp_path / "late.mcap", start_ms={"gelsight": 130})
    with EpisodeReader(ep.path) as r:
        keep_all = index_episode(r, WindowConfig(), ("wrist", "gelsight"))
        dropped = index_episode(r, WindowConfig(start_policy="drop"), ("wrist", "gelsight"))
    assert len(keep_all) == len(ep.action_ns)
    first = max(ep.frame_ns["wrist"][0], ep.frame_ns["gelsight"][0])
    want = ep.action_ns[ep.action_ns - 60 * MS >= first]
    np.testing.assert_array_equal(dropped.obs_ns, want)
    assert len(dropped) < len(keep_all)


def test_observation_history(episode: Episode):
    cfg = WindowConfig(n_obs=3)
    with EpisodeReader(episode.path) as r:
        idx = index_episode(r, cfg, ("wrist", "gelsight"))
        out = cut_windows(r, idx, cfg, ("wrist", "gelsight"), [0, 4])
        single = cut_windows(r, index_episode(r, WindowConfig(), ("wrist", "gelsight")),
                             WindowConfig(), ("wrist", "gelsight"), [2, 3, 4, 0])  # fmt: skip
    assert out["gelsight"].shape == (2, 3, 6, 120, 160)
    assert cfg.shapes(("wrist",))["wrist"] == (3, 6, 128, 128)
    np.testing.assert_array_equal(out["gelsight"][1], single["gelsight"][:3])
    for h in range(3):  # history before the first action repeats the first observation
        np.testing.assert_array_equal(out["gelsight"][0, h], single["gelsight"][3])


def test_missing_stream_names_file_and_stream(tmp_path: Path):
    ep = write_episode(tmp_path / "nogel.mcap", streams=("wrist", "evetac"))
    with EpisodeReader(ep.path) as r:
        with pytest.raises(MissingStreamError) as err:
            index_episode(r, WindowConfig(), ("wrist", "gelsight"))
        assert err.value.stream == "gelsight" and err.value.path == ep.path
        with pytest.raises(MissingStreamError, match="evetac_frames"):
            index_episode(r, WindowConfig(evetac_source="frames"), ("wrist", "evetac"))


def test_windowing_modules_do_not_import_torch():
    import subprocess
    import sys

    code = (
        "import sys, mitas_data.data.windows, mitas_data.data.stats, mitas_data.data.cache, "
        "mitas_data.functional; print('torch' in sys.modules, 'rerun' in sys.modules)"
    )
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root,
                         env={"PYTHONPATH": str(root)}, check=True)  # fmt: skip
    assert out.stdout.split() == ["False", "False"]


def test_repeated_frame_times_are_one_clear_error(tmp_path: Path) -> None:
    from dataclasses import replace

    from mitas_data.data.dataset import WindowDataset
    from mitas_data.errors import DataError
    from tests.episode.conftest import rewrite

    ep = write_episode(tmp_path / "src.mcap", seed=4)
    stamps = ep.frame_ns["gelsight"]

    def repeat(stream: str, msg: Any) -> Any:  # GelSight frame 5 stamped like frame 4
        if stream == "gelsight" and msg.publish_time == int(stamps[5]):
            return replace(msg, publish_time=int(stamps[4]))
        return msg

    (tmp_path / "bad").mkdir()
    bad = rewrite(ep.path, tmp_path / "bad" / "dup.mcap", message=repeat)
    with EpisodeReader(bad) as r, pytest.raises(DataError) as err:
        index_episode(r, WindowConfig(), ("wrist", "gelsight"))
    assert (err.value.path, err.value.stream, err.value.time_ns) == (bad, "gelsight", stamps[4])
    with pytest.raises(DataError, match="share a publish time") as err:
        WindowDataset(bad.parent, sensors="V+G", cache_dir=tmp_path / "cache")
    assert err.value.stream == "gelsight" and err.value.path == bad


def test_window_plan_uses_sensor_time_whatever_the_event_log_lag(tmp_path: Path) -> None:
    """Real rigs log (receive) packets later than their own time: the first-event bound of
    ``start_policy="drop"`` is on the sensor clock, like the observation times."""
    from dataclasses import replace

    from mitas_data.data.cache import WindowCache, prepare_episode
    from tests.episode.conftest import rewrite

    ep = write_episode(tmp_path / "src.mcap", seed=6, start_ms={"evetac": 5})
    lag = 70 * MS

    def late(stream: str, msg: Any) -> Any:
        return replace(msg, log_time=msg.log_time + lag) if stream == "evetac" else msg

    lagged = rewrite(ep.path, tmp_path / "lagged.mcap", message=late)
    cfg = WindowConfig(start_policy="drop")
    sensors = parse_sensors("V+G+E")
    with EpisodeReader(ep.path) as a, EpisodeReader(lagged) as b:
        assert b.streams["evetac"].first_ns == a.streams["evetac"].first_ns + lag
        want, got = index_episode(a, cfg, sensors), index_episode(b, cfg, sensors)
    np.testing.assert_array_equal(got.obs_ns, want.obs_ns)
    assert got.first_event_ns == T0 + 5 * MS
    cache = WindowCache(tmp_path / "cache", 2**40)
    prepared = prepare_episode(cache, lagged, cfg, sensors)
    np.testing.assert_array_equal(prepared.obs_action, want.obs_action)
