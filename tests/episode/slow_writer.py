"""A recorder stand-in for the SIGKILL test: writes synthetic streams paced at 4x real time,
printing the last written log time (ns) after every control step."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from mitas_data.episode import EVENT_DTYPE, EpisodeInfo, EpisodeWriter, SensorInfo

T0 = 1_700_000_000_000_000_000


def main(path: str) -> None:
    sensors = {
        "wrist": SensorInfo("cam", width=64, height=48, rate_hz=25),
        "gelsight": SensorInfo("gs", width=40, height=30, rate_hz=25),
        "evetac": SensorInfo("ev", width=40, height=30, rate_hz=1000),
        "ee_pose": SensorInfo("robot", rate_hz=15),
        "action": SensorInfo("expert", rate_hz=15),
    }
    info = EpisodeInfo(task="synthetic", episode_index=0, operator="test", robot="r", rig="test")
    rng = np.random.default_rng(0)
    start = time.monotonic()
    with EpisodeWriter(Path(path), info=info, sensors=sensors) as w:
        for ms in range(60_000):  # 60 s of data, killed long before the end
            t = T0 + ms * 1_000_000
            if ms % 40 == 0:
                w.write_image("wrist", t, rng.integers(0, 256, (48, 64, 3), dtype=np.uint8))
                w.write_image("gelsight", t, rng.integers(0, 256, (30, 40, 3), dtype=np.uint8))
            ev = np.zeros(5, EVENT_DTYPE)
            ev["t"] = t + np.arange(5) * 1000
            w.write_events(t, ev)
            if ms % 66 == 0:
                w.write_pose(t, position_m=(0, 0, ms / 1e3), yaw_rad=0.0)
                w.write_action(t, (0.0, 0.0, 0.001, 0.0))
                print(t, flush=True)
                lag = ms / 4000 - (time.monotonic() - start)
                if lag > 0:
                    time.sleep(lag)


if __name__ == "__main__":
    main(sys.argv[1])
