"""Benchmark: ``mitas export lerobot`` of simulated episodes, its throughput against merely reading
the same episodes, its size against theirs, and what survives of the touch.

Workload: ``--episodes`` (default 4) full-length ``key_insertion`` episodes recorded by the sim
(or the episode files of ``--data``), exported at 15 fps with every stream.

Figures:
- export: frames/s of the dataset written (videos encoded, decoded again for the statistics,
  parquet, metadata), and the source MB/s;
- reference: the same episodes read with :class:`~mitas_data.episode.EpisodeReader` (every
  wrist and GelSight image decoded, every event read), nothing else; ``export_vs_read`` =
  export time / read time;
- size: the dataset's bytes / the source episodes' bytes;
- fidelity, from the files a LeRobot reader gets: the fraction of raw events of the exported span
  whose pixel and polarity survive in ``observation.evetac.counts`` (``event_survival``), the
  PSNR of the decoded GelSight video against the source frames it samples
  (``gelsight_psnr_db``), the correlation of its difference-from-reference with the source's,
  and the PSNR of the wrist and Evetac videos.

Run: ``PYTHONPATH=. .venv/bin/python bench/export.py [--episodes N | --data DIR] [--json]``.
Wall clock, unpinned (PyAV encodes on its own threads); say the machine's load with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mitas_data.episode import EpisodeReader
from mitas_data.export import export_lerobot
from mitas_data.export.lerobot import COUNTS_KEY, DATA_PATH, VIDEO_PATH
from mitas_data.export.video import decode_rgb
from mitas_data.functional import latest_at_or_before
from mitas_data.sim import record_sim_episode

FPS = 15


def _read_all(paths: list[Path]) -> float:
    t = time.perf_counter()
    for p in paths:
        with EpisodeReader(p) as ep:
            for stream in ("wrist", "gelsight", "evetac_frames"):
                for _ in ep.iter_images(stream):
                    pass
            ep.read_events()
    return time.perf_counter() - t


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(((a.astype(np.float64) - b.astype(np.float64)) ** 2).mean())
    return float("inf") if mse == 0 else 10 * np.log10(255**2 / mse)


def _fidelity(root: Path, sources: list[Path]) -> dict[str, float]:
    import pyarrow.parquet as pq

    episodes = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    period = 1_000_000_000 // FPS
    kept = total = 0
    psnr: dict[str, list[float]] = {"wrist": [], "gelsight": [], "evetac": []}
    corr: list[float] = []
    decoded: dict[Path, list[np.ndarray]] = {}
    for row, src in zip(episodes, sources, strict=True):
        lo, n = row["dataset_from_index"], row["length"]
        data = pq.read_table(
            root
            / DATA_PATH.format(
                chunk_index=row["data/chunk_index"], file_index=row["data/file_index"]
            )
        )
        first = data.column("index").to_pylist().index(lo)
        got = np.array(data.column(COUNTS_KEY).slice(first, n).to_pylist(), np.int64)
        with EpisodeReader(src) as ep:
            used = ("ee_pose", "action", "wrist", "gelsight", "evetac_frames", "evetac")
            t0 = max(ep.streams[s].first_ns for s in used)
            grid = t0 + np.arange(n, dtype=np.int64) * 1_000_000_000 // FPS
            ev = ep.read_events(start_ns=int(grid[0]) - period, end_ns=int(grid[-1]))
            want = np.zeros_like(got)
            k = np.searchsorted(grid, ev["t"], side="right")
            np.add.at(want, (k, (ev["p"] == 0).astype(int), ev["y"], ev["x"]), 1)
            kept += int(np.minimum(got, want).sum())
            total += len(ev)
            ref = ep.reference("gelsight").astype(np.float64)
            for stream, src_stream in (
                ("wrist", "wrist"),
                ("gelsight", "gelsight"),
                ("evetac", "evetac_frames"),
            ):
                key = f"observation.images.{stream}"
                video = root / VIDEO_PATH.format(
                    video_key=key,
                    chunk_index=row[f"videos/{key}/chunk_index"],
                    file_index=row[f"videos/{key}/file_index"],
                )
                if video not in decoded:
                    decoded[video] = list(decode_rgb(video))
                start = round(row[f"videos/{key}/from_timestamp"] * FPS)
                frames = np.stack(decoded[video][start : start + n])
                imgs = ep.read_images(src_stream)
                srcs = imgs.frames[latest_at_or_before(imgs.times, grid)]
                if srcs.ndim == 3:
                    srcs = np.repeat(srcs[..., None], 3, axis=3)
                h, w = frames.shape[1:3]
                srcs = srcs[:, :h, :w]
                psnr[stream].append(_psnr(frames, srcs))
                if stream == "gelsight":
                    a = (frames.astype(np.float64) - ref[:h, :w]).ravel()
                    b = (srcs.astype(np.float64) - ref[:h, :w]).ravel()
                    corr.append(float(np.corrcoef(a, b)[0, 1]))
    return {
        "event_survival": kept / max(total, 1),
        "events": float(total),
        "gelsight_psnr_db": float(np.min(psnr["gelsight"])),
        "gelsight_diff_corr": float(np.min(corr)),
        "wrist_psnr_db": float(np.min(psnr["wrist"])),
        "evetac_video_psnr_db": float(np.min(psnr["evetac"])),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=4, help="sim episodes to record")
    ap.add_argument("--data", type=Path, default=None, help="export these episodes instead")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if args.data is not None:
            sources = sorted(args.data.rglob("*.mcap"))
        else:
            sources = [
                record_sim_episode(work / f"ep{i}.mcap", seed=11, episode_index=i).path
                for i in range(args.episodes)
            ]
        src_bytes = sum(p.stat().st_size for p in sources)
        read_s = _read_all(sources)
        t = time.perf_counter()
        r = export_lerobot(sources, work / "ds", fps=FPS)
        export_s = time.perf_counter() - t
        out_bytes = sum(p.stat().st_size for p in (work / "ds").rglob("*") if p.is_file())
        fid = _fidelity(work / "ds", sources)
    res: dict[str, Any] = {
        "episodes": len(sources),
        "frames": r.frames,
        "export_frames_per_s": r.frames / export_s,
        "export_source_mb_per_s": src_bytes / 1e6 / export_s,
        "export_s": export_s,
        "read_s": read_s,
        "export_vs_read": export_s / read_s,
        "size_vs_source": out_bytes / src_bytes,
        "source_mb": src_bytes / 1e6,
        "dataset_mb": out_bytes / 1e6,
        **fid,
        "load_average": os.getloadavg()[0],
    }
    if args.json:
        print(json.dumps(res))
        return 0
    n, f, mb = res["episodes"], res["frames"], res["source_mb"]
    print(f"episodes: {n} ({f} frames at {FPS} fps), source {mb:.1f} MB")
    fps_, mbs = res["export_frames_per_s"], res["export_source_mb_per_s"]
    print(f"export: {fps_:.1f} frames/s, {mbs:.2f} source MB/s ({export_s:.1f} s)")
    print(f"read (reference): {read_s:.1f} s")
    print(f"size_vs_source: {res['size_vs_source']:.3f} ({res['dataset_mb']:.1f} MB)")
    print(f"gelsight_diff_corr: {res['gelsight_diff_corr']:.4f}")
    print(f"wrist_psnr_db: {res['wrist_psnr_db']:.1f}")
    print(f"evetac_video_psnr_db: {res['evetac_video_psnr_db']:.1f}")
    print(f"gelsight_psnr_db: {res['gelsight_psnr_db']:.1f}")
    print(f"event_survival: {res['event_survival']:.5f} of {int(res['events'])} events")
    print(f"load average: {res['load_average']:.1f}")
    print(f"export_vs_read: {res['export_vs_read']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
