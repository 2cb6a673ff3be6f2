"""Load a dataset written by ``mitas export lerobot`` with the real LeRobot package (0.4.4).

Run with the Python of the environment ``.ci/lerobot-check`` makes: LeRobot pins torch<2.11 while
the project uses torch 2.13.0, so LeRobot gets a virtual environment of its own (not .ci/run's).

Records two simulated episodes into a temporary folder, exports them with
``mitas_cli.main.main(["export", "lerobot", ...])`` and checks what ``LeRobotDataset`` returns:
metadata and totals, every feature of the first, middle and last frame of each episode (shape,
dtype, values against the parquet rows and, for the videos, against frames PyAV decodes directly
from the mp4: PSNR), action chunks and other ``delta_timestamps`` windows with their padding, a
DataLoader batch, the episodes table (mitas columns and per-episode stats, which LeRobot's own
``aggregate_stats`` must combine into ``stats.json``'s values). Exits 1 on the first failed check.

torchvision shim: lerobot's dataset modules import torchvision at module level, and the "pyav"
backend decodes through ``torchvision.io.VideoReader``. The only torchvision for torch 2.13.0 on
PyPI (0.28.0) is a CUDA build that cannot be imported with the CPU torch (its ``_C.so`` links
``libtorch_cuda.so``: "operator torchvision::nms does not exist"), and torchvision >= 0.25 has no
``VideoReader`` anymore. When ``import torchvision`` fails or lacks ``io.VideoReader``, this script
puts a minimal stand-in into ``sys.modules``: ``transforms.ToTensor``, ``set_video_backend`` and
an ``io.VideoReader`` over PyAV that behaves as torchvision <= 0.24's pyav backend (seek to the
key frame at or before the time, decode forward; frames as ``frame.to_rgb()`` uint8 CHW tensors
with ``pts`` in seconds). Everything else (LeRobot, datasets, pyarrow, torch) is the real thing.
The torchcodec backend is checked too when ``torchcodec`` imports (it needs FFmpeg's shared
libraries on the system and a build for torch 2.13), and skipped with a note otherwise.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.machinery
import math
import os
import shutil
import sys
import tempfile
import time
import types
from pathlib import Path
from typing import Any

REPO_ID = "local/mitas"
COUNTS = "observation.evetac.counts"
VIDEO_KEYS = (
    "observation.images.wrist",
    "observation.images.gelsight",
    "observation.images.evetac",
)
PSNR_MIN_DB = 45.0
CHUNK = 16


class CheckError(AssertionError):
    pass


def check(cond: object, what: str) -> None:
    if not cond:
        raise CheckError(what)


# --- torchvision stand-in -------------------------------------------------------------------------


def _torchvision_shim() -> str:
    """Real torchvision when it imports and has ``io.VideoReader``; else the stand-in above."""
    try:
        import torchvision

        if hasattr(torchvision.io, "VideoReader"):
            return f"torchvision {torchvision.__version__}"
        why = f"torchvision {torchvision.__version__} has no io.VideoReader"
    except Exception as err:  # ImportError, or RuntimeError of a CUDA build under CPU torch
        why = f"import torchvision failed: {type(err).__name__}: {str(err)[:80]}"
    for name in [m for m in sys.modules if m == "torchvision" or m.startswith("torchvision.")]:
        del sys.modules[name]

    import av
    import numpy as np
    import torch

    def module(name: str) -> types.ModuleType:
        mod = types.ModuleType(name)
        mod.__spec__ = importlib.machinery.ModuleSpec(name, None)
        sys.modules[name] = mod
        return mod

    tv, tv_io, tv_transforms = (
        module("torchvision"),
        module("torchvision.io"),
        module("torchvision.transforms"),
    )
    tv.__version__ = "0+mitas-shim"
    tv.io, tv.transforms = tv_io, tv_transforms
    backend = {"name": "pyav"}

    def set_video_backend(name: str) -> None:
        if name != "pyav":
            raise ValueError(f"the torchvision stand-in decodes with pyav only, not {name!r}")
        backend["name"] = name

    tv.set_video_backend = set_video_backend
    tv.get_video_backend = lambda: backend["name"]

    class ToTensor:
        """PIL image or HWC uint8 array → CHW float tensor in [0, 1]."""

        def __call__(self, pic: Any) -> Any:
            a = np.asarray(pic)
            a = a[:, :, None] if a.ndim == 2 else a
            t = torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1)))
            return t.float().div(255) if t.dtype == torch.uint8 else t.float()

    class VideoReader:
        """The pyav backend of torchvision's VideoReader (video streams)."""

        def __init__(self, src: str, stream: str = "video", num_threads: int = 0) -> None:
            self.container = av.open(str(src), metadata_errors="ignore")
            kind, _, index = stream.partition(":")
            self._sel = {kind: int(index or 0)}
            self._frames = self.container.decode(**self._sel)

        def __iter__(self) -> VideoReader:
            return self

        def __next__(self) -> dict[str, Any]:
            try:
                frame = next(self._frames)
            except av.error.EOFError:
                raise StopIteration from None
            data = torch.from_numpy(frame.to_rgb().to_ndarray()).permute(2, 0, 1)
            return {"data": data, "pts": float(frame.pts * frame.time_base)}

        def seek(self, time_s: float, keyframes_only: bool = False) -> VideoReader:
            st = self.container.streams.get(**self._sel)[0]
            offset = round(max(time_s, 0.0) / st.time_base)
            self.container.seek(offset, backward=True, any_frame=False, stream=st)
            self._frames = self.container.decode(**self._sel)
            return self

    tv_transforms.ToTensor = ToTensor
    tv_io.VideoReader = VideoReader
    return f"torchvision stand-in ({why})"


# --- helpers --------------------------------------------------------------------------------------


def psnr(a: Any, b: Any) -> float:
    import numpy as np

    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return math.inf if mse == 0 else 10 * math.log10(255.0**2 / mse)


class DirectVideo:
    """Every frame of an mp4 decoded with PyAV (``to_ndarray(format="rgb24")``), by pts."""

    def __init__(self, path: Path) -> None:
        import av
        import numpy as np

        with av.open(str(path)) as c:
            pairs = [
                (float(f.pts * f.time_base), f.to_ndarray(format="rgb24"))
                for f in c.decode(video=0)
            ]
        self.pts = np.array([p for p, _ in pairs])
        self.frames = [f for _, f in pairs]

    def index(self, t: float, tol: float) -> int:
        import numpy as np

        i = int(np.argmin(np.abs(self.pts - t)))
        check(abs(self.pts[i] - t) < tol, f"no decoded frame within {tol} s of {t} s")
        return i


def to_uint8_hwc(t: Any) -> Any:
    import numpy as np

    return np.clip(np.rint(t.permute(1, 2, 0).numpy() * 255.0), 0, 255).astype(np.uint8)


def mitas(args: list[str]) -> None:
    from mitas_cli.main import main

    code = main(args)
    check(code == 0, f"mitas {' '.join(args)} exited {code}")


# --- the check ------------------------------------------------------------------------------------


def run(work: Path, episodes: int, seed: int) -> dict[str, Any]:
    t0 = time.perf_counter()
    eps, root = work / "episodes", work / "dataset"
    count, first = str(episodes), str(seed)
    mitas(["record", "--out", str(eps), "--episodes", count, "--seed", first, "--overwrite"])
    mitas(["export", "lerobot", str(eps), "-o", str(root), "--overwrite"])
    t_export = time.perf_counter() - t0

    import datasets  # before the stand-in: datasets sees the environment as it is
    import numpy as np
    import pyarrow.parquet as pq
    import torch

    tv = _torchvision_shim()
    count_dtypes = (torch.uint8, torch.int64)
    import lerobot
    from lerobot.datasets.compute_stats import aggregate_stats
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.datasets.utils import (
        cast_stats_to_numpy,
        dataset_to_policy_features,
        load_nested_dataset,
        unflatten_dict,
    )

    summary: dict[str, Any] = {"lerobot": lerobot.__version__, "datasets": datasets.__version__}
    summary |= {"torch": torch.__version__, "torchvision": tv}

    # raw truth: the parquet rows as written
    data = pq.read_table(sorted((root / "data").glob("*/*.parquet"))).to_pydict()
    n_rows = len(data["index"])

    # --- metadata
    meta = LeRobotDatasetMetadata(REPO_ID, root=root)
    check(meta.total_frames == n_rows, f"total_frames {meta.total_frames} != {n_rows} rows")
    check(meta.total_episodes == episodes, f"total_episodes {meta.total_episodes}")
    check(meta.fps == 15, f"fps {meta.fps}")
    check(tuple(meta.video_keys) == VIDEO_KEYS, f"video_keys {meta.video_keys}")
    check(COUNTS in meta.features, f"{COUNTS} missing from info.json features")
    check(meta.features[COUNTS]["dtype"] == "uint8", "counts dtype in info.json")
    c_shape = tuple(meta.features[COUNTS]["shape"])
    check(len(c_shape) == 3 and c_shape[0] == 2, f"counts shape {c_shape}")
    state_dim = meta.features["observation.state"]["shape"][0]
    check(state_dim == 4, f"observation.state has {state_dim} dims (constant gripper: 4)")
    check(len(meta.tasks) == 1, f"tasks {meta.tasks}")
    task = meta.tasks.index[0]
    check(task == "insert the key into the lock", f"task {task!r}")
    check(meta.stats[COUNTS]["mean"].shape == (2, 1, 1), "stats.json counts mean shape")
    for k in VIDEO_KEYS:
        check(meta.stats[k]["mean"].shape == (3, 1, 1), f"stats.json {k} mean shape")
    policy = dataset_to_policy_features(meta.features)
    check(tuple(policy[COUNTS].shape) == c_shape, f"policy feature {policy[COUNTS]}")

    # --- the episodes table: what LeRobot keeps (meta.episodes) and the per-episode stats
    rows = meta.episodes
    check(len(rows) == episodes, f"meta.episodes has {len(rows)} rows")
    for col in ("mitas/source", "mitas/source_sha256", "mitas/gelsight_reference"):
        check(col in rows.column_names, f"meta.episodes lacks {col}")
    spans = []
    for e in range(episodes):
        r = meta.episodes[e]
        src = eps / r["mitas/source"]
        check(src.is_file(), f"episode {e}: mitas/source {r['mitas/source']} was not recorded")
        digest = hashlib.sha256(src.read_bytes()).hexdigest()
        check(r["mitas/source_sha256"] == digest, f"episode {e}: mitas/source_sha256")
        check((root / r["mitas/gelsight_reference"]).is_file(), f"episode {e}: gelsight reference")
        check(r["length"] == r["dataset_to_index"] - r["dataset_from_index"], f"episode {e} span")
        spans.append((r["dataset_from_index"], r["dataset_to_index"]))
    full = load_nested_dataset(root / "meta" / "episodes")
    per_episode = []
    for e in range(episodes):
        flat = {k[len("stats/") :]: v for k, v in full[e].items() if k.startswith("stats/")}
        per_episode.append(cast_stats_to_numpy(unflatten_dict(flat)))
    for st in per_episode:
        for stat in ("min", "max", "mean", "std", "q01", "q99"):
            shape = st[COUNTS][stat].shape
            check(shape == (2, 1, 1), f"episode stats {COUNTS}/{stat} shape {shape}")
    agg = aggregate_stats(per_episode)  # LeRobot's own validation and aggregation
    for feat in (COUNTS, "observation.state", "action", *VIDEO_KEYS):
        for stat in ("min", "max", "mean", "std"):
            ok = np.allclose(agg[feat][stat], meta.stats[feat][stat], rtol=1e-5, atol=1e-6)
            check(ok, f"aggregate_stats {feat}/{stat} != stats.json")
    check(int(agg[COUNTS]["count"][0]) == int(meta.stats[COUNTS]["count"][0]), "counts count")

    # --- frames, per backend
    backends = ["pyav"]
    try:
        import torchcodec.decoders  # noqa: F401

        backends.append("torchcodec")
        summary["torchcodec"] = "checked"
    except Exception as err:
        summary["torchcodec"] = f"skipped ({type(err).__name__}: {str(err).splitlines()[0][:90]})"

    direct: dict[str, DirectVideo] = {}
    picks = sorted({i for a, b in spans for i in (a, (a + b - 1) // 2, b - 1)})
    psnrs: dict[str, list[float]] = {}
    decoded: dict[tuple[str, int, str], Any] = {}
    ds: Any = None
    for backend in backends:
        ds = LeRobotDataset(REPO_ID, root=root, video_backend=backend)
        check(len(ds) == meta.total_frames, f"len(ds) {len(ds)} != total_frames")
        check(ds.num_episodes == episodes, f"num_episodes {ds.num_episodes}")
        feats = ds.hf_dataset.features
        check(isinstance(feats[COUNTS], datasets.Array3D), f"hf feature {feats[COUNTS]!r}")
        check(feats[COUNTS].shape == c_shape and feats[COUNTS].dtype == "uint8", "hf Array3D")
        for i in picks:
            item = ds[i]
            e = data["episode_index"][i]
            for k in VIDEO_KEYS:
                img = item[k]
                check(img.dtype == torch.float32, f"{k} dtype {img.dtype}")
                h, w = meta.features[k]["shape"][:2]
                check(tuple(img.shape) == (3, h, w), f"{k} shape {tuple(img.shape)}")
                check(float(img.min()) >= 0.0 and float(img.max()) <= 1.0, f"{k} range")
                path = root / meta.get_video_file_path(e, k)
                if path not in direct:
                    direct[path] = DirectVideo(path)
                t = meta.episodes[e][f"videos/{k}/from_timestamp"] + data["timestamp"][i]
                got, video = to_uint8_hwc(img), direct[path]
                j = video.index(t, ds.tolerance_s)
                p = psnr(got, video.frames[j])
                psnrs.setdefault(f"{backend} {k.rsplit('.', 1)[1]}", []).append(p)
                if k.endswith("gelsight"):
                    check(p >= PSNR_MIN_DB, f"{backend} gelsight frame {i}: PSNR {p:.1f} dB")
                    # and it is that frame: no other frame of the episode matches better
                    lo = j - data["frame_index"][i]
                    same_episode = video.frames[lo : lo + spans[e][1] - spans[e][0]]
                    others = [psnr(got, f) for f in same_episode]
                    check(p >= max(others), f"{backend} gelsight frame {i} is another frame")
                decoded[(backend, i, k)] = got
            for k, dim in (("observation.state", state_dim), ("action", 4)):
                check(tuple(item[k].shape) == (dim,), f"{k} shape {tuple(item[k].shape)}")
                check(item[k].dtype == torch.float32, f"{k} dtype {item[k].dtype}")
                check(np.allclose(item[k].numpy(), data[k][i]), f"{k} of frame {i} != parquet")
            counts = item[COUNTS]
            check(tuple(counts.shape) == c_shape, f"counts shape {tuple(counts.shape)}")
            # datasets 4.x hands an Array3D of uint8 out as int64 (a dataset written by datasets
            # itself too); the values are what was written
            check(counts.dtype in count_dtypes, f"counts dtype {counts.dtype}")
            summary["counts_dtype"] = str(counts.dtype)
            check(np.array_equal(counts.numpy(), np.array(data[COUNTS][i])), f"counts of {i}")
            for k in ("index", "frame_index", "episode_index", "task_index"):
                check(int(item[k]) == data[k][i], f"{k} of frame {i}")
            check(abs(float(item["timestamp"]) - data["frame_index"][i] / 15) < 1e-5, "timestamp")
            check(item["task"] == task, f"task {item['task']!r}")
        summary["counts_total"] = int(sum(np.array(data[COUNTS][i]).sum() for i in picks))
    if "torchcodec" in backends:
        for i in picks:
            for k in VIDEO_KEYS:
                p = psnr(decoded[("pyav", i, k)], decoded[("torchcodec", i, k)])
                psnrs.setdefault(f"torchcodec~pyav {k.rsplit('.', 1)[1]}", []).append(p)

    # --- windows: action chunks, a past frame and counts, padding at the episode ends
    offsets = {"action": [i / 15 for i in range(CHUNK)]}
    offsets |= {"observation.images.gelsight": [-1 / 15, 0.0], COUNTS: [-1 / 15, 0.0]}
    dsw = LeRobotDataset(REPO_ID, root=root, video_backend="pyav", delta_timestamps=offsets)
    actions = np.array(data["action"], np.float32)
    for i in picks:
        a, b = next(s for s in spans if s[0] <= i < s[1])
        item = dsw[i]
        shape = tuple(item["action"].shape)
        check(shape == (CHUNK, 4), f"action chunk shape {shape}")
        want_pad = [i + d >= b for d in range(CHUNK)]
        check(item["action_is_pad"].tolist() == want_pad, f"action_is_pad of {i}")
        want = actions[[min(i + d, b - 1) for d in range(CHUNK)]]
        check(np.allclose(item["action"].numpy(), want), f"action chunk of frame {i}")
        g = item["observation.images.gelsight"]
        check(tuple(g.shape) == (2, 3, *meta.features[VIDEO_KEYS[1]]["shape"][:2]), "gelsight pair")
        check(item["observation.images.gelsight_is_pad"].tolist() == [i == a, False], "image pad")
        c = item[COUNTS]
        check(tuple(c.shape) == (2, *c_shape) and c.dtype in count_dtypes, f"counts pair {c.shape}")
        check(np.array_equal(c[1].numpy(), np.array(data[COUNTS][i])), f"counts pair of {i}")
        check(np.array_equal(c[0].numpy(), np.array(data[COUNTS][max(i - 1, a)])), "past counts")
        check(item[f"{COUNTS}_is_pad"].tolist() == [i == a, False], "counts pad")

    loader = torch.utils.data.DataLoader(ds, batch_size=4, shuffle=False, num_workers=0)
    batch = next(iter(loader))
    check(tuple(batch[COUNTS].shape) == (4, *c_shape), f"batch counts {tuple(batch[COUNTS].shape)}")
    check(batch[COUNTS].dtype in count_dtypes, f"batch counts dtype {batch[COUNTS].dtype}")
    check(tuple(batch["observation.images.wrist"].shape)[:2] == (4, 3), "batch images")

    summary |= {
        "frames": n_rows,
        "episodes": episodes,
        "checked_frames": picks,
        "shapes": {
            **{k: (3, *meta.features[k]["shape"][:2]) for k in VIDEO_KEYS},
            "observation.state": (state_dim,),
            "action": (4,),
            COUNTS: c_shape,
            "action (chunk)": (CHUNK, 4),
        },
        "psnr_db": {k: min(v) for k, v in psnrs.items()},
        "record_export_s": round(t_export, 1),
        "load_checks_s": round(time.perf_counter() - t0 - t_export, 1),
    }
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--keep", type=Path, help="work in this folder and keep it (default: temp)")
    args = ap.parse_args(argv)
    work = args.keep or Path(tempfile.mkdtemp(prefix="mitas-lerobot-check-"))
    work.mkdir(parents=True, exist_ok=True)
    # no hub: everything is local, and the datasets cache goes into the work folder
    os.environ["HF_HOME"] = str(work / "hf")
    os.environ["HF_HUB_OFFLINE"] = "1"
    os.environ["HF_DATASETS_OFFLINE"] = "1"
    try:
        summary = run(work, args.episodes, args.seed)
    except CheckError as err:
        print(f"lerobot check FAILED: {err}", file=sys.stderr)
        return 1
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    print("lerobot check passed")
    for k, v in summary.items():
        if k == "psnr_db":
            v = ", ".join(f"{name} {p:.1f}" for name, p in v.items())
        elif k == "shapes":
            v = ", ".join(f"{name} {tuple(s)}" for name, s in v.items())
        print(f"  {k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
