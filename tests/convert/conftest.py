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
