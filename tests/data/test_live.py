"""Live observations (closed loop) equal the dataset's windows of the recorded episode."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mitas_data.data.dataset import WindowDataset
from mitas_data.data.live import ObservationBuffer
from mitas_data.data.windows import WindowConfig
from mitas_data.episode import EpisodeInfo, EpisodeWriter
from mitas_data.sim import make_env
from mitas_data.sim.record import sensor_infos, write_samples


@pytest.mark.parametrize("source", ["events", "frames"])
def test_live_buffer_matches_dataset(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, source: str
) -> None:
    monkeypatch.setenv("MITAS_CACHE_DIR", str(tmp_path / "cache"))
    env = make_env("key_insertion", seed=3)
    cfg = WindowConfig(evetac_source=source)  # type: ignore[arg-type]
    sensors = ("wrist", "gelsight", "evetac")
    ev = env.config.evetac
    buf = ObservationBuffer(cfg, sensors, event_hw=(ev.height, ev.width))
    live = []
    path = tmp_path / "ep.mcap"
    info = EpisodeInfo(
        task="key_insertion", episode_index=0, operator="expert:sim", robot="sim", rig="sim"
    )
    with EpisodeWriter(path, info=info, sensors=sensor_infos(env.config)) as w:
        first = env.reset(seed=3)
        buf.add(first.samples)
        write_samples(w, first.samples)
        for _ in range(20):
            live.append((env.t_ns, buf.observation(env.t_ns) if buf.ready() else None))
            r = env.step(env.expert_action())
            buf.add(r.samples)
            write_samples(w, r.samples)
    ds = WindowDataset([path], sensors=sensors, config=cfg)
    assert len(ds) == 20
    assert live[0][1] is None  # no GelSight frame yet at reset: a policy must wait
    assert all(obs is not None for _, obs in live[1:])
    for i, (t, obs) in enumerate(live[1:], start=1):
        item = ds[i]
        assert item["time_ns"] == t and obs is not None
        # the recorded wrist stream is JPEG; the live one is the raw render
        wrist_err = np.abs(obs["wrist"] - item["wrist"].numpy())
        assert wrist_err.mean() < 0.01 and wrist_err.max() < 0.25
        np.testing.assert_array_equal(obs["gelsight"], item["gelsight"].numpy())  # lossless
        ev_live, ev_rec = obs["evetac"], item["evetac"].numpy()
        if source == "frames":
            np.testing.assert_array_equal(ev_live, ev_rec)
        else:
            # the 1 ms packet still open at decision time t has not reached the policy yet, so
            # only the newest bin (3.75 ms) may miss a few of its events
            np.testing.assert_array_equal(ev_live[:, :-1], ev_rec[:, :-1])
            assert np.count_nonzero(ev_live[:, -1] != ev_rec[:, -1]) <= 0.001 * ev_rec[:, -1].size
