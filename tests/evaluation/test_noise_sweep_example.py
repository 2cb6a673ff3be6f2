"""examples/noise_sweep.py: the counts it reads from eval_sim.json files, its table and chart."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2

from .conftest import load_example


def _summary(path: Path, rollouts: list[tuple[bool, float, int, int]], scale: float | None) -> Path:
    """An eval_sim.json with (success, max depth mm, rim catches, steps) per rollout."""
    js: dict[str, object] = {
        "rollouts": [
            {"success": s, "max_depth_mm": d, "rim_catches": c, "steps": n}
            for s, d, c, n in rollouts
        ]
    }
    if scale is not None:
        js["noise_scale"] = scale
    path.write_text(json.dumps(js))
    return path


def test_counts_table_and_chart(tmp_path: Path) -> None:
    sweep = load_example("noise_sweep")
    a = _summary(tmp_path / "a.json", [(True, 12.0, 0, 30), (False, 5.0, 2, 150)], 0.0)
    b = _summary(
        tmp_path / "b.json", [(True, 12.0, 1, 40), (True, 12.0, 3, 60), (False, 0.0, 4, 150)], None
    )
    c = _summary(tmp_path / "c.json", [(False, 0.0, 1, 150)], 0.5)
    pa, pb, pc = (sweep.sweep_point(lbl, p) for lbl, p in (("V+G", a), ("V+G", b), ("V", c)))
    assert (pa.scale, pa.successes, pa.entered, pa.jammed, pa.rim_catches) == (0.0, 1, 2, 1, 1.0)
    assert pb.scale == 1.0  # a summary from before --noise-scale was sampled at 1
    assert (pb.successes, pb.entered, pb.jammed, pb.steps_to_success) == (2, 2, 0, 50.0)
    assert pc.successes == 0 and math.isnan(pc.steps_to_success)
    rows = sweep.table([pb, pc, pa]).splitlines()[2:]
    assert [r.split("|")[1:3] for r in rows] == [
        [" V+G ", " 0 "],
        [" V+G ", " 1 "],
        [" V ", " 0.5 "],
    ]
    assert "2/3 = 67%" in rows[1]
    png = tmp_path / "sweep.png"
    sweep.plot([pa, pb, pc], png)
    img = cv2.imread(str(png))
    assert img is not None and img.shape == (360, 560, 3) and (img < 250).any()
