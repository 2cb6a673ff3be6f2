"""Recording the simulated rig into episode files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mitas_data.episode import EpisodeReader
from mitas_data.errors import EpisodeWriteError, SimError
from mitas_data.sim import episode_seed, record_sim, record_sim_episode
from mitas_data.sim.config import SimConfig


def test_record_two_episodes_then_read_back(tmp_path: Path) -> None:
    seen = []
    rs = record_sim(
        tmp_path,
        task="wiping",
        episodes=2,
        seed=4,
        progress=lambda i, n, r: seen.append((i, n, r.path.name)),
    )
    assert [p for _, _, p in seen] == ["episode_000000.mcap", "episode_000001.mcap"]
    assert rs[0].seed == episode_seed(4, 0) != rs[1].seed
    with EpisodeReader(rs[0].path) as rd:
        assert rd.info.task == "wiping" and rd.info.episode_index == 0
        t, frames = rd.read_images("gelsight")
        assert frames.shape[1:] == (120, 160, 3) and len(t) == rs[0].counts["gelsight"]
        ev = rd.read_events()
        assert len(ev) == rs[0].events and np.all(np.diff(ev["t"]) >= 0)
        assert rd.reference("gelsight") is not None
    with pytest.raises(EpisodeWriteError, match="exists"):
        record_sim(tmp_path, task="wiping", episodes=1, seed=4)


def test_same_seed_gives_identical_file_bytes(tmp_path: Path) -> None:
    cfg = SimConfig()
    a = record_sim_episode(tmp_path / "a.mcap", task="key_insertion", seed=9, config=cfg)
    b = record_sim_episode(tmp_path / "b.mcap", task="key_insertion", seed=9, config=cfg)
    c = record_sim_episode(tmp_path / "c.mcap", task="key_insertion", seed=9, episode_index=1)
    assert a.path.read_bytes() == b.path.read_bytes()
    assert a.path.read_bytes() != c.path.read_bytes()


def test_unknown_task_is_a_sim_error(tmp_path: Path) -> None:
    with pytest.raises(SimError, match="unknown task"):
        record_sim(tmp_path, task="nope", episodes=1)
