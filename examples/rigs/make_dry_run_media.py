"""Make the dry-run rig's media (``examples/rigs/media/``) from the simulated rig (deterministic).

What ``dry-run.toml`` plays as live devices:

- ``wrist.avi``: the sim's wrist camera, MJPG 160×120 at 25 fps (3 s);
- ``gelsight/frame_NNN.jpg``: the sim's GelSight frames as a GelSight Mini would deliver them
  before cropping: each 160×120 frame inside a dark 228×172 border that the vendor's 15 %
  border crop removes again (2 s, JPEG like the sensor's MJPG);
- ``evetac.npz``: the sim's Evetac events, arrays ``x``, ``y`` (px), ``t`` (µs from the first
  packet), ``p`` (1 = ON) and ``width``, ``height`` (3 s, taken from the contact phase).

Run: ``.venv/bin/python examples/rigs/make_dry_run_media.py [--out DIR] [--seed N]``.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import cv2
import numpy as np

from mitas_data.sim import make_env

BORDER_WH = (228, 172)  # 160×120 + 15 % crop on each side (34 px, 26 px)
WRIST_S, GELSIGHT_S, EVENTS_S = 3.0, 2.0, 3.0


def _raw_gelsight(rgb: np.ndarray) -> np.ndarray:
    w, h = BORDER_WH
    raw = np.full((h, w, 3), 18, np.uint8)
    dy, dx = (h - rgb.shape[0]) // 2, (w - rgb.shape[1]) // 2
    raw[dy : dy + rgb.shape[0], dx : dx + rgb.shape[1]] = rgb
    return raw


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("media"))
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    env = make_env("key_insertion", seed=args.seed)
    r = env.reset(seed=args.seed)
    steps = [r]
    while not r.done:
        r = env.step(env.expert_action())
        steps.append(r)

    def stream(name: str) -> list[tuple[int, np.ndarray]]:
        return [item for s in steps for item in s.samples[name]]

    wrist, gel, packets = stream("wrist"), stream("gelsight"), stream("evetac")
    out: Path = args.out
    if out.exists():
        shutil.rmtree(out)
    (out / "gelsight").mkdir(parents=True)
    # the last seconds hold the contact (insertion), where every sensor has something to show
    t_end = packets[-1][0]
    video = cv2.VideoWriter(
        str(out / "wrist.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, wrist[0][1].shape[1::-1]
    )
    for t, img in wrist:
        if t >= t_end - WRIST_S * 1e9:
            video.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    video.release()
    gel_keep = [img for t, img in gel if t >= t_end - GELSIGHT_S * 1e9]
    for i, img in enumerate(gel_keep):
        bgr = cv2.cvtColor(_raw_gelsight(img), cv2.COLOR_RGB2BGR)
        cv2.imwrite(
            str(out / "gelsight" / f"frame_{i:03d}.jpg"), bgr, [cv2.IMWRITE_JPEG_QUALITY, 90]
        )
    t0 = t_end - int(EVENTS_S * 1e9)
    ev = np.concatenate([e for t, e in packets if t >= t0])
    cfg = env.config.evetac
    np.savez_compressed(
        out / "evetac.npz",
        x=ev["x"],
        y=ev["y"],
        t=(ev["t"] - t0) // 1000,
        p=ev["p"],
        width=np.int64(cfg.width),
        height=np.int64(cfg.height),
    )
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(f"{out}: {len(gel_keep)} GelSight frames, {len(ev)} events, {size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
