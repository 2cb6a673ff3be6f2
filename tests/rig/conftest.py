"""Fixtures of the rig tests: the shipped dry-run rig and its media."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
RIGS = ROOT / "examples" / "rigs"
DRY_RUN = RIGS / "dry-run.toml"
MEDIA = RIGS / "media"


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(v)


def _dump(table: dict[str, Any], prefix: str = "") -> list[str]:
    lines = [f"{k} = {_toml_value(v)}" for k, v in table.items() if not isinstance(v, dict)]
    for k, v in table.items():
        if isinstance(v, dict):
            name = f"{prefix}{k}"
            sub = _dump(v, name + ".")
            lines += (
                ["", f"[{name}]", *sub]
                if any(not isinstance(x, dict) for x in v.values()) or not v
                else sub
            )
    return lines


def rig_file(tmp: Path, edit: Callable[[dict[str, Any]], None], *, name: str = "rig.toml") -> Path:
    """dry-run.toml as a dict (paths made absolute), changed by ``edit``, written to ``tmp``."""
    data = tomllib.loads(DRY_RUN.read_text())
    for src in data["sources"].values():
        if "path" in src:
            src["path"] = str(RIGS / src["path"])
    edit(data)
    out = tmp / name
    out.write_text("\n".join(_dump(data)) + "\n")
    return out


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
