"""``mitas viz``: recordings verify, read back with the expected entities and counts; kernels."""

from __future__ import annotations

import collections
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest
import typer
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from mitas_cli.commands import viz as viz_cmd
from mitas_data.episode import EpisodeReader
from mitas_data.functional.activation import (
    PHASES,
    contact_phases,
    event_counts,
    frame_activation,
    gelsight_difference,
    period_edges,
    running_max,
)
from mitas_data.viz import VizConfig, visualize
from tests.episode.conftest import write_synthetic

RERUN = Path(sys.executable).with_name("rerun")


@dataclass
class ReadBack:
    """What an .rrd holds: temporal rows and list items (points, scalars) per entity, the
    static entities, and how many recordings and blueprints."""

    rows: collections.Counter[str] = field(default_factory=collections.Counter)
    items: collections.Counter[str] = field(default_factory=collections.Counter)
    static: set[str] = field(default_factory=set)
    recordings: int = 0
    blueprints: int = 0


def read_rrd(path: Path) -> ReadBack:
    reader = RrdReader(str(path))
    out = ReadBack(recordings=len(reader.recordings()), blueprints=len(reader.blueprints()))
    for chunk in reader.stream():
        entity = str(chunk.entity_path)
        if chunk.is_static:
            out.static.add(entity)
            continue
        out.rows[entity] += chunk.num_rows
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.endswith((":positions", ":scalars")):
                lengths = pc.list_value_length(batch.column(name)).fill_null(0)
                out.items[f"{entity}:{name.split(':')[1]}"] += int(pc.sum(lengths).as_py() or 0)
    return out


def rrd_verify(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120
    )


@pytest.fixture(scope="module")
def sim_episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from mitas_data.sim import record_sim

    (result,) = record_sim(tmp_path_factory.mktemp("sim"), episodes=1, seed=3)
    return result.path


@pytest.fixture(scope="module")
def synthetic_episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("syn") / "episode_000000.mcap"  # same stem as the sim one
    write_synthetic(
        path, duration_s=1.0, streams=("wrist", "gelsight", "evetac", "ee_pose", "action")
    )
    return path


@pytest.fixture(scope="module")
def two_episodes(
    tmp_path_factory: pytest.TempPathFactory, sim_episode: Path, synthetic_episode: Path
) -> tuple[Path, ReadBack, list[Path]]:
    out = tmp_path_factory.mktemp("rrd") / "two.rrd"
    visualize([sim_episode, synthetic_episode], save=out)
    return out, read_rrd(out), [sim_episode, synthetic_episode]


def expected_counts(path: Path) -> dict[str, int]:
    """Rows each entity must hold, from the episode itself."""
    with EpisodeReader(path) as ep:
        n = {s: v.count for s, v in ep.streams.items()}
        exp = {
            "wrist": n["wrist"],
            "gelsight/raw": n["gelsight"],
            "robot/ee": n["ee_pose"],
            "action/translation": n["action"],
            "action/yaw": n["action"],
        }
        if ep.reference("gelsight") is not None:
            exp["gelsight/difference"] = n["gelsight"]
        if n.get("evetac_frames"):
            exp["evetac/frames"] = exp["evetac/activation"] = n["evetac_frames"]
        if n.get("gripper"):
            exp["gripper/width"] = n["gripper"]
    return exp


def test_recording_verifies_and_holds_every_stream(
    two_episodes: tuple[Path, ReadBack, list[Path]],
) -> None:
    rrd, back, paths = two_episodes
    proc = rrd_verify(rrd)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert back.recordings == 1 and back.blueprints == 1
    prefixes = ["/episode_000000", "/episode_000000_2"]  # equal stems made unique
    for prefix, path in zip(prefixes, paths, strict=True):
        for entity, count in expected_counts(path).items():
            assert back.rows[f"{prefix}/{entity}"] == count, entity
        assert f"{prefix}/info" in back.static
        assert f"{prefix}/robot/trajectory" in back.static
        with EpisodeReader(path) as ep:
            events = ep.read_events()
            acts = ep.read_actions()
        on = int((events["p"] == 1).sum())
        assert back.items[f"{prefix}/evetac/events/on:positions"] == on
        assert back.items[f"{prefix}/evetac/events/off:positions"] == len(events) - on
        assert back.items[f"{prefix}/action/translation:scalars"] == 3 * len(acts.times)
    # the synthetic episode has no event frames: activation = events per bin, one per bin
    syn = "/episode_000000_2"
    assert back.rows[f"{syn}/evetac/activation"] == back.rows[f"{syn}/evetac/events/on"]
    assert back.items[f"{syn}/evetac/activation:scalars"] == back.rows[f"{syn}/evetac/activation"]


def test_slicing_changes_nothing(tmp_path: Path, sim_episode: Path) -> None:
    """Decoding in short slices (bounded memory) logs exactly what one slice logs."""
    whole = read_rrd(_save(tmp_path / "whole.rrd", sim_episode, VizConfig()))
    sliced = read_rrd(_save(tmp_path / "sliced.rrd", sim_episode, VizConfig(slice_ns=700_000_000)))
    assert sliced.items == whole.items
    assert {k: v for k, v in sliced.rows.items()} == dict(whole.rows)


def _save(out: Path, episode: Path, cfg: VizConfig) -> Path:
    visualize([episode], save=out, config=cfg)
    return out


def test_rrd_is_not_much_larger_than_the_episode(
    two_episodes: tuple[Path, ReadBack, list[Path]],
) -> None:
    rrd, _, paths = two_episodes
    assert rrd.stat().st_size <= 1.5 * sum(p.stat().st_size for p in paths)


def test_cli_saves_a_recording(tmp_path: Path, sim_episode: Path) -> None:
    app = typer.Typer()
    viz_cmd.register(app)
    app.command("noop")(lambda: None)  # a second command keeps 'viz' a sub-command
    out = tmp_path / "cli.rrd"
    res = CliRunner().invoke(app, ["viz", str(sim_episode), "--save", str(out), "--no-events"])
    assert res.exit_code == 0, res.output
    back = read_rrd(out)
    assert not any("events/on" in k for k in back.rows)
    assert back.rows["/episode_000000/wrist"] > 0


def test_frame_activation_is_the_l1_distance_to_the_base_image() -> None:
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (7, 12, 16), dtype=np.uint8)
    want = np.abs(frames.astype(np.int64) - 127).mean(axis=(1, 2))
    np.testing.assert_allclose(frame_activation(frames), want, rtol=1e-6)
    base = rng.integers(0, 256, (12, 16), dtype=np.uint8)
    want = np.abs(frames.astype(np.int64) - base).mean(axis=(1, 2))
    np.testing.assert_allclose(frame_activation(frames, base), want, rtol=1e-6)
    silent = np.full((3, 12, 16), 127, np.uint8)
    assert not frame_activation(silent).any()


def test_event_counts_and_edges() -> None:
    edges = period_edges(100, 131, 10)
    assert edges.tolist() == [100, 110, 120, 130, 140]
    t = np.array([100, 105, 109, 110, 129, 139], np.int64)
    assert event_counts(t, edges).tolist() == [3, 1, 1, 1]


def test_gelsight_difference_is_offset_and_scaled() -> None:
    rng = np.random.default_rng(1)
    f = rng.integers(0, 256, (2, 6, 8, 3), dtype=np.uint8)
    ref = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    want = np.clip(np.round(128 + 2.0 * (f.astype(float) - ref)), 0, 255)
    np.testing.assert_array_equal(gelsight_difference(f, ref, gain=2.0), want)


def test_running_max_matches_brute_force() -> None:
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.integers(1, 9, 300)).astype(np.int64)
    v = rng.standard_normal(300)
    got = running_max(v, t, 20)
    want = [v[(t >= ti - 10) & (t <= ti + 10)].max() for ti in t]
    np.testing.assert_allclose(got, want)


def test_contact_phases_from_bursts() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(2000, dtype=np.int64) * 5_000_000  # 10 s at 200 Hz
    a = rng.exponential(0.01, 2000)
    a[600:900:7] += 1.0  # contact bursts 3.0-4.5 s
    a[1400:1500:5] += 0.8  # and 7.0-7.5 s
    ph = contact_phases(t, a)
    names = np.array(ph.names())
    assert (names[:550] == "reach").all()
    assert (names[620:880] == "contact").all()
    assert (names[1000:1350] == "free").all()
    assert (names[1420:1480] == "contact").all()
    assert [p for p, *_ in ph.intervals] == ["reach", "contact", "free", "contact", "free"]
    assert set(PHASES) == {"reach", "contact", "free"}
