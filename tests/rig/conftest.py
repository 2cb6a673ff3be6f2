"""Fixtures of the rig tests: the shipped dry-run rig and its media."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
RIGS = ROOT / "examples" / "rigs"
DRY_RUN = RIGS / "dry-run.toml"
MEDIA = RIGS / "media"


def dry_run_variant(tmp: Path, replace: dict[str, str], *, name: str = "rig.toml") -> Path:
    """A copy of dry-run.toml with lines replaced (``old line start -> new text``) and paths
    made absolute, written to ``tmp``."""
    text = DRY_RUN.read_text().replace('path = "media/', f'path = "{MEDIA}/')
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    out = tmp / name
    out.write_text(text)
    return out


@pytest.fixture(scope="session")
def video_frames() -> list[np.ndarray]:
    """The dry-run wrist video, decoded (RGB)."""
    cap = cv2.VideoCapture(str(MEDIA / "wrist.avi"))
    out = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            return out
        out.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


@pytest.fixture(scope="session")
def gelsight_frames() -> list[np.ndarray]:
    """The dry-run GelSight images, decoded (RGB), before cropping."""
    files = sorted((MEDIA / "gelsight").glob("*.jpg"))
    return [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in files]


@pytest.fixture(scope="session")
def file_events() -> dict[str, np.ndarray]:
    with np.load(MEDIA / "evetac.npz") as z:
        return {k: z[k] for k in z.files}
