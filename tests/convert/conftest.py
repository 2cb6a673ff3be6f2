from __future__ import annotations

from pathlib import Path

import pytest

from .bags import Expected, write_bag

STORAGES = ("ros1", "sqlite3", "mcap")


def bag_name(storage: str) -> str:
    return "fixture.bag" if storage == "ros1" else f"fixture_{storage}"


@pytest.fixture(scope="session")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Expected]]:
    """One fixture bag per storage kind with every message type, written once."""
    root = tmp_path_factory.mktemp("bags")
    topics = ("wrist", "wrist_jpeg", "gelsight", "evetac", "evetac_frames", "ee_pose", "action")
    out = {}
    for storage in STORAGES:
        path = root / bag_name(storage)
        out[storage] = (path, write_bag(path, storage, topics=topics))
    return out


RICH = ("wrist", "gelsight", "tf", "tf_stamped", "gripper_js", "gripper_f", "evt3", "ee_pose")
#: Bool markers of the rich bags: episodes [0.1, 0.45) and [0.55, end) s.
MARKERS = ((0.1, True), (0.45, False), (0.55, True))


@pytest.fixture(scope="session")
def rich_bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Expected]]:
    """Per storage kind: tf, TransformStamped, joint states, Float64, evt3 packets, markers."""
    root = tmp_path_factory.mktemp("rich")
    out = {}
    for storage in STORAGES:
        path = root / ("rich.bag" if storage == "ros1" else f"rich_{storage}")
        out[storage] = (path, write_bag(path, storage, topics=RICH, markers=MARKERS, seed=4))
    return out
