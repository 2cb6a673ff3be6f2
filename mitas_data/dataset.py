"""PyTorch dataset of training windows over episode files or folders (the torch boundary).

``WindowDataset(paths, sensors="V+G+E")`` yields one dict of tensors per observation: the
selected sensor keys, ``action``, ``action_mask`` (see :mod:`mitas_data.windows` for shapes,
ranges and policies), plus ``episode`` (index into ``dataset.episodes``) and ``time_ns``.

* Split by episode: files are sorted, permuted with ``np.random.default_rng(seed)``, and the first
  ``round(val_fraction · n)`` (at least one when ``n > 1`` and ``val_fraction > 0``) form ``val``.
* Statistics (:mod:`mitas_data.stats`) cover every episode found (both splits); they are read
  from ``mitas_stats.json`` beside the data when it matches these episodes and parameters, else
  computed and written there. Explicit ``stats`` are checked and used as given.
* Cache (an implementation detail): decoded, resized frames and event counts per episode live in
  ``cache_dir`` (default ``$MITAS_CACHE_DIR`` or ``~/.cache/mitas/windows``), built on first use,
  keyed by a fingerprint of the episode (size, mtime, first and last MiB) and the parameters
  that shape each array, written to a temporary folder and renamed into place (two builders may
  race; one rename wins), and trimmed to ``cache_max_bytes`` (least recently used first).
* Workers: the dataset holds paths and small index arrays; each process opens read-only memory
  maps lazily, so memory is bounded by the batch, not the dataset.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
import uuid
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from numpy.lib.format import open_memmap
from numpy.typing import NDArray

from mitas_data.episode.reader import EpisodeReader
from mitas_data.episode.spec import EVENT_FRAME_NEUTRAL
from mitas_data.errors import DataError, MissingStreamError
from mitas_data.functional import (
    action_chunks,
    counts_to_frames,
    event_frames_to_signed,
    minmax_normalize,
    resize_frames,
    signed_event_counts,
    split_events,
)
from mitas_data.stats import STATS_FILE, NormStats, compute_stats
from mitas_data.windows import WindowConfig, parse_sensors, plan_windows

CACHE_VERSION = 1
_FINGERPRINT_BYTES = 1 << 20
_EVENT_GROUP = 32  # observation windows stacked per events read while building
_STATS_SAMPLES = 32  # frames per episode and sensor used for image statistics

Split = Literal["train", "val", "all"]


def default_cache_dir() -> Path:
    env = os.environ.get("MITAS_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "mitas" / "windows"


def find_episodes(paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> list[Path]:
    """Episode files (``*.mcap``) from files and folders (recursive), sorted, de-duplicated."""
    items = [paths] if isinstance(paths, str | os.PathLike) else list(paths)
    found: set[Path] = set()
    for raw in items:
        p = Path(raw)
        if p.is_dir():
            found.update(q.resolve() for q in p.rglob("*.mcap"))
        elif p.is_file():
            found.add(p.resolve())
        else:
            raise DataError("no such episode file or folder", path=p)
    if not found:
        raise DataError(f"no episode files (*.mcap) in {', '.join(map(str, items))}")
    return sorted(found)


def episode_fingerprint(path: Path) -> str:
    """Content fingerprint: size, mtime and the first and last MiB of the file."""
    st = path.stat()
    h = hashlib.sha256(f"{st.st_size}:{st.st_mtime_ns}".encode())
    with open(path, "rb") as f:
        h.update(f.read(_FINGERPRINT_BYTES))
        if st.st_size > _FINGERPRINT_BYTES:
            f.seek(max(_FINGERPRINT_BYTES, st.st_size - _FINGERPRINT_BYTES))
            h.update(f.read())
    return h.hexdigest()[:20]


def split_episodes(
    files: Sequence[Path], *, split: Split, val_fraction: float, seed: int
) -> list[Path]:
    """Deterministic split by episode (see module docstring)."""
    n = len(files)
    if split == "all" or n == 0:
        return list(files)
    n_val = round(val_fraction * n)
    if n > 1 and val_fraction > 0:
        n_val = min(max(n_val, 1), n - 1)
    order = np.random.default_rng(seed).permutation(n)
    chosen = set(order[:n_val].tolist()) if split == "val" else set(order[n_val:].tolist())
    return [f for i, f in enumerate(files) if i in chosen]


class _Cache:
    """Folder of immutable entries; each built once, renamed into place atomically."""

    def __init__(self, root: Path, max_bytes: int) -> None:
        self.root = root
        self.max_bytes = max_bytes
        self.built: list[str] = []
        self.used: set[str] = set()
        root.mkdir(parents=True, exist_ok=True)

    def entry(self, key: str, build: Callable[[Path], None]) -> Path:
        final = self.root / key
        self.used.add(key)
        if (final / "done").exists():
            os.utime(final)
            return final
        tmp = self.root / f".tmp-{key}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        tmp.mkdir()
        try:
            build(tmp)
            (tmp / "done").write_text(str(CACHE_VERSION))
            os.rename(tmp, final)  # fails if another builder's entry is already in place
            self.built.append(key)
        except OSError:
            shutil.rmtree(tmp, ignore_errors=True)
            if not (final / "done").exists():
                raise
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return final

    def trim(self) -> None:
        """Remove least recently used entries (never one in use) until within ``max_bytes``."""
        keep = self.used
        entries = []
        for d in self.root.iterdir():
            if d.name.startswith(".tmp-") and time.time() - d.stat().st_mtime > 3600:
                shutil.rmtree(d, ignore_errors=True)  # left by a killed builder
            elif not d.name.startswith(".") and (d / "done").exists():
                size = sum(f.stat().st_size for f in d.iterdir())
                entries.append((d.stat().st_mtime, d, size))
        total = sum(e[2] for e in entries)
        for _, d, size in sorted(entries, key=lambda e: e[0]):
            if total <= self.max_bytes:
                return
            if d.name in keep:
                continue
            trash = self.root / f".tmp-trash-{uuid.uuid4().hex[:8]}"
            try:
                os.rename(d, trash)
            except OSError:
                continue  # removed by someone else
            shutil.rmtree(trash, ignore_errors=True)
            total -= size
        if total > self.max_bytes:
            warnings.warn(
                f"window cache {self.root} holds {total / 1e9:.2f} GB for this dataset, "
                f"over its bound of {self.max_bytes / 1e9:.2f} GB",
                stacklevel=3,
            )


def _build_episode(d: Path, path: Path) -> None:
    with EpisodeReader(path) as r:
        meta = {
            "path": str(path),
            "streams": {
                k: {"count": v.count, "first_ns": v.first_ns} for k, v in r.streams.items()
            },
            "hw": {k: [v.height, v.width] for k, v in r.sensors.items()},
            "episode_index": r.info.episode_index,
        }
        acts = r.read_actions() if r.has("action") else None
    np.save(d / "action_ns.npy", np.zeros(0, np.int64) if acts is None else acts.times)
    np.save(
        d / "actions.npy",
        np.zeros((0, 4), np.float32) if acts is None else acts.delta.astype(np.float32),
    )
    (d / "meta.json").write_text(json.dumps(meta))


def _build_frames(d: Path, path: Path, stream: str, hw: tuple[int, int], count: int) -> None:
    rgb = stream != "evetac_frames"
    frames = open_memmap(
        d / "frames.npy", mode="w+", dtype=np.uint8, shape=(count, *hw, 3) if rgb else (count, *hw)
    )
    times = np.zeros(count, np.int64)
    n = 0
    with EpisodeReader(path) as r:
        for t, f in r.iter_images(stream):
            if n == count:
                raise DataError("more frames than the index lists", path=path, stream=stream)
            frames[n] = resize_frames(f[None], hw)[0]
            times[n] = t
            n += 1
    if n != count:
        raise DataError(f"read {n} frames, the index lists {count}", path=path, stream=stream)
    if np.any(np.diff(times) < 0):  # publish times out of log order: reorder (small, resized)
        order = np.argsort(times, kind="stable")
        frames[:] = np.asarray(frames)[order]
        times = times[order]
    frames.flush()
    del frames
    np.save(d / "times.npy", times)


def _count_dtype(scale: float) -> type[np.integer[Any]]:
    """Smallest signed type whose clipped counts still reproduce ``clip(scale·count, ±½)``."""
    for dt in (np.int8, np.int16):
        if np.iinfo(dt).max * scale >= 0.5:
            return dt
    return np.int32


def _build_events(
    d: Path, path: Path, action_ns: NDArray[np.int64], cfg: WindowConfig, sensor_hw: tuple[int, int]
) -> None:
    dt = _count_dtype(cfg.event_scale)
    lim = np.iinfo(dt).max
    out = open_memmap(
        d / "counts.npy",
        mode="w+",
        dtype=dt,
        shape=(len(action_ns), cfg.evetac_frames, *cfg.evetac_hw),
    )
    starts = action_ns - cfg.window_ns
    with EpisodeReader(path) as r:
        for g in range(0, len(starts), _EVENT_GROUP):
            st = starts[g : g + _EVENT_GROUP]
            ev = r.read_events(start_ns=int(st.min()), end_ns=int(st.max()) + cfg.window_ns)
            c = signed_event_counts(
                *split_events(ev),
                starts_ns=st,
                window_ns=cfg.window_ns,
                n_bins=cfg.evetac_frames,
                sensor_hw=sensor_hw,
                out_hw=cfg.evetac_hw,
            )
            np.clip(c, -lim, lim, out=c)
            out[g : g + len(st)] = c
    out.flush()


@dataclass(frozen=True, slots=True)
class _Episode:
    path: Path
    dirs: dict[str, Path]  # sensor key -> cache entry with frames.npy / counts.npy
    action_ns: NDArray[np.int64]
    actions: NDArray[np.float32]
    obs_action: NDArray[np.int64]
    history: NDArray[np.int64]
    sample_idx: dict[str, NDArray[np.int64]]
    fingerprint: str


class WindowDataset(torch.utils.data.Dataset[dict[str, Any]]):
    """Training windows over episode files or folders (see module docstring).

    Args:
        paths: episode files and/or folders (searched recursively for ``*.mcap``).
        sensors: ``"V"``, ``"V+G"``, ``"V+E"``, ``"V+G+E"`` or a list of sensor keys.
        config: window parameters (default :class:`WindowConfig`).
        split, val_fraction, seed: episode split.
        stats: normalisation statistics to use as given (e.g. from a checkpoint).
        stats_path: where statistics are stored (default ``mitas_stats.json`` in the data folder).
        cache_dir, cache_max_bytes: the on-disk cache and its bound.
        on_missing: ``"error"`` (default) or ``"skip"`` (with a warning) for episodes lacking a
            selected sensor's stream.
    """

    def __init__(
        self,
        paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
        *,
        sensors: str | Sequence[str] = "V+G+E",
        config: WindowConfig | None = None,
        split: Split = "all",
        val_fraction: float = 0.1,
        seed: int = 0,
        stats: NormStats | None = None,
        stats_path: str | os.PathLike[str] | None = None,
        cache_dir: str | os.PathLike[str] | None = None,
        cache_max_bytes: int = 50 * 2**30,
        on_missing: Literal["error", "skip"] = "error",
    ) -> None:
        self.config = config or WindowConfig()
        self.sensors = parse_sensors(sensors)
        self.split, self.seed = split, seed
        files = find_episodes(paths)
        cache = _Cache(Path(cache_dir) if cache_dir else default_cache_dir(), cache_max_bytes)
        prepared: list[_Episode] = []
        for f in files:
            ep = self._prepare(cache, f, on_missing)
            if ep is not None:
                prepared.append(ep)
        if not prepared:
            raise DataError("no usable episodes", hint="check the sensor subset and the files")
        cache.trim()
        self.cache_built = list(cache.built)
        self.stats = self._stats(prepared, files, stats, stats_path, paths)
        chosen = set(
            split_episodes(
                [e.path for e in prepared], split=split, val_fraction=val_fraction, seed=seed
            )
        )
        self._episodes = [e for e in prepared if e.path in chosen]
        self.episodes = [e.path for e in self._episodes]
        self._offsets = np.cumsum([0] + [len(e.obs_action) for e in self._episodes])
        self._lo = self.stats.action.min
        self._hi = self.stats.action.max
        self._maps: dict[tuple[int, int, str], NDArray[Any]] = {}

    # --- preparation -----------------------------------------------------------------------------

    def _prepare(self, cache: _Cache, path: Path, on_missing: str) -> _Episode | None:
        cfg, v = self.config, CACHE_VERSION
        fp = episode_fingerprint(path)
        ep_dir = cache.entry(f"ep-{fp}-v{v}", partial(_build_episode, path=path))
        meta = json.loads((ep_dir / "meta.json").read_text())
        streams = meta["streams"]
        for stream in ("action", *(cfg.stream_of(s) for s in self.sensors)):
            if streams.get(stream, {}).get("count", 0) == 0:
                err = MissingStreamError(
                    "stream needed for windows is absent or empty", path=path, stream=stream
                )
                if on_missing == "skip":
                    warnings.warn(f"skipping episode: {err.render()}", stacklevel=3)
                    return None
                raise err
        action_ns = np.load(ep_dir / "action_ns.npy")
        dirs: dict[str, Path] = {}
        times: dict[str, NDArray[np.int64]] = {}
        first_event: int | None = None
        for s in self.sensors:
            stream, hw = cfg.stream_of(s), cfg.out_hw(s)
            if stream == "evetac":
                sensor_hw = tuple(meta["hw"].get("evetac", [0, 0]))
                if min(sensor_hw) <= 0:
                    raise MissingStreamError(
                        "evetac sensor resolution is not recorded", path=path, stream=stream
                    )
                key = (
                    f"ev-{fp}-{cfg.window_ns}-{cfg.evetac_frames}-{hw[0]}x{hw[1]}-"
                    f"{np.dtype(_count_dtype(cfg.event_scale)).name}-v{v}"
                )
                build = partial(
                    _build_events,
                    path=path,
                    action_ns=action_ns,
                    cfg=cfg,
                    sensor_hw=(int(sensor_hw[0]), int(sensor_hw[1])),
                )
                dirs[s] = cache.entry(key, build)
                first_event = int(streams["evetac"]["first_ns"])
            else:
                count = int(streams[stream]["count"])
                key = f"img-{fp}-{stream}-{hw[0]}x{hw[1]}-v{v}"
                build = partial(_build_frames, path=path, stream=stream, hw=hw, count=count)
                dirs[s] = cache.entry(key, build)
                times[s] = np.load(dirs[s] / "times.npy")
        obs_action, history, sample_idx = plan_windows(action_ns, times, first_event, cfg)
        actions = np.load(ep_dir / "actions.npy")
        return _Episode(path, dirs, action_ns, actions, obs_action, history, sample_idx, fp)

    def _stats(
        self,
        eps: list[_Episode],
        files: list[Path],
        given: NormStats | None,
        stats_path: str | os.PathLike[str] | None,
        paths: Any,
    ) -> NormStats:
        if given is not None:
            given.check(self.sensors)
            return given
        blob = json.dumps([sorted(e.fingerprint for e in eps), self.config.fingerprint()])
        fingerprint = hashlib.sha256(blob.encode()).hexdigest()[:20]
        target = Path(stats_path) if stats_path else _data_root(paths, files) / STATS_FILE
        if target.exists():
            stored = NormStats.load(target)  # malformed files are an error, not a silent redo
            if stored.meta.get("fingerprint") == fingerprint and all(
                s in stored.images for s in self.sensors
            ):
                return stored
        images: dict[str, list[NDArray[np.float32]]] = {s: [] for s in self.sensors}
        for e in eps:
            for s in self.sensors:
                arr = np.load(
                    e.dirs[s] / ("counts.npy" if self._is_events(s) else "frames.npy"),
                    mmap_mode="r",
                )
                pick = np.unique(np.linspace(0, len(arr) - 1, _STATS_SAMPLES).astype(np.int64))
                images[s].append(self._values(s, np.asarray(arr[pick])))
        stats = compute_stats(
            [e.actions for e in eps],
            images,
            meta={
                "fingerprint": fingerprint,
                "episodes": len(eps),
                "windows": int(sum(len(e.obs_action) for e in eps)),
                "config": self.config.to_dict(),
                "sensors": list(self.sensors),
            },
        )
        try:
            stats.save(target)
        except OSError as err:
            warnings.warn(f"cannot store statistics at {target}: {err}", stacklevel=3)
        return stats

    def _is_events(self, sensor: str) -> bool:
        return sensor == "evetac" and self.config.evetac_source == "events"

    def _values(self, sensor: str, raw: NDArray[Any]) -> NDArray[np.float32]:
        """Cached arrays → model-input values, channels last for RGB."""
        if self._is_events(sensor):
            return counts_to_frames(raw, scale=self.config.event_scale)
        if sensor == "evetac":
            return event_frames_to_signed(raw)
        return raw.astype(np.float32) / np.float32(255.0)

    # --- access ----------------------------------------------------------------------------------

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def _map(self, e: int, sensor: str) -> NDArray[Any]:
        key = (os.getpid(), e, sensor)  # opened lazily in each worker process
        m = self._maps.get(key)
        if m is None:
            name = "counts.npy" if self._is_events(sensor) else "frames.npy"
            m = self._maps[key] = np.load(self._episodes[e].dirs[sensor] / name, mmap_mode="r")
        return m

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not 0 <= int(i) < len(self):
            raise IndexError(i)
        b = self.batch([int(i)], shared=False)
        return {k: (int(v[0]) if k in ("episode", "time_ns") else v[0]) for k, v in b.items()}

    def batch(
        self, indices: Sequence[int], *, shared: bool | None = None, compact: bool = False
    ) -> dict[str, torch.Tensor]:
        """A collated batch, filled in place; in shared memory when ``shared`` (default: inside
        a DataLoader worker), so handing it to the main process copies nothing.

        ``compact``: sensor keys stay in their stored integer form (uint8 images 0–255, int8
        Evetac counts or uint8 Evetac frames), 4× fewer bytes; :func:`to_model_inputs` turns
        them into the float inputs on the training device, bit-identical to ``compact=False``.
        """
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if idx.size and (int(idx.min()) < 0 or int(idx.max()) >= len(self)):
            raise IndexError(f"indices outside 0..{len(self) - 1}")
        if shared is None:
            shared = torch.utils.data.get_worker_info() is not None
        shapes: dict[str, tuple[int, ...]] = {
            **self.config.shapes(self.sensors),
            "episode": (),
            "time_ns": (),
        }
        out: dict[str, torch.Tensor] = {}
        for key, shape in shapes.items():
            dt = {"action_mask": torch.bool, "episode": torch.int64, "time_ns": torch.int64}.get(
                key, torch.float32
            )
            if compact and key in self.sensors:
                dt = torch.int8 if self._is_events(key) else torch.uint8
            out[key] = _empty((len(idx), *shape), dt, shared=shared)
        views = {k: v.numpy() for k, v in out.items()}
        for j, i in enumerate(idx):
            self._fill(int(i), views, j, compact=compact)
        return out

    def _fill(self, i: int, out: dict[str, NDArray[Any]], j: int, *, compact: bool) -> None:
        e = int(np.searchsorted(self._offsets, np.int64(i), side="right")) - 1
        ep, r = self._episodes[e], i - int(self._offsets[e])
        cfg, n_obs = self.config, self.config.n_obs
        for s in self.sensors:
            src = self._map(e, s)
            if self._is_events(s):  # int8 counts [n_obs, bins, h, w] → clip(scale·count)
                dst = out[s][j].reshape(n_obs, *src.shape[1:])
                if compact:
                    dst[...] = src[ep.history[r]]
                    continue
                np.multiply(src[ep.history[r]], np.float32(cfg.event_scale), out=dst)
                np.clip(dst, np.float32(-0.5), np.float32(0.5), out=dst)
                continue
            sel = ep.sample_idx[s][r]  # [n_obs, n_frames]
            frames = src[sel.reshape(-1)].reshape(*sel.shape, *src.shape[1:])
            if s == "evetac":  # uint8 [n_obs, n, h, w], 127 = no event
                dst = out[s][j].reshape(frames.shape)
                if compact:
                    dst[...] = frames
                    continue
                np.subtract(frames, np.float32(EVENT_FRAME_NEUTRAL), out=dst)
                np.multiply(dst, np.float32(1.0 / 255.0), out=dst)
                np.clip(dst, np.float32(-0.5), np.float32(0.5), out=dst)
            else:  # uint8 [n_obs, n, h, w, 3] → [n_obs, 3n, h, w], frame-major channels
                n, h, w = frames.shape[1:4]
                dst = out[s][j].reshape(n_obs, n, 3, h, w)
                if compact:
                    dst[...] = frames.transpose(0, 1, 4, 2, 3)
                    continue
                np.multiply(frames.transpose(0, 1, 4, 2, 3), np.float32(1.0 / 255.0), out=dst)
        rows = ep.obs_action[r : r + 1]
        chunk, mask = action_chunks(ep.actions, horizon=cfg.horizon, indices=rows)
        out["action"][j] = minmax_normalize(chunk[0], self._lo, self._hi)
        out["action_mask"][j] = mask[0]
        out["episode"][j] = e
        out["time_ns"][j] = ep.action_ns[ep.obs_action[r]]

    def loader(
        self,
        *,
        batch_size: int = 64,
        shuffle: bool = True,
        num_workers: int = 2,
        seed: int = 0,
        drop_last: bool = False,
        compact: bool = False,
        **kwargs: Any,
    ) -> torch.utils.data.DataLoader[dict[str, torch.Tensor]]:
        """A DataLoader that fetches whole batches (one fill, no per-item collate copy).

        Shuffling is deterministic for ``seed``; batches equal ``default_collate`` of items.
        ``compact`` batches need :func:`to_model_inputs` (see :meth:`batch`).
        """
        gen = torch.Generator().manual_seed(seed)
        base: torch.utils.data.Sampler[int] = (
            torch.utils.data.RandomSampler(self, generator=gen)
            if shuffle
            else torch.utils.data.SequentialSampler(self)
        )
        sampler = torch.utils.data.BatchSampler(base, batch_size, drop_last)
        return torch.utils.data.DataLoader(
            _Batches(self, compact=compact),
            sampler=sampler,
            batch_size=None,
            num_workers=num_workers,
            persistent_workers=num_workers > 0,
            **kwargs,
        )

    def describe(self) -> dict[str, Any]:
        """Parameters and sizes, JSON-ready (recorded with whatever is built from the data)."""
        return {
            "count": len(self),
            "episodes": len(self.episodes),
            "split": self.split,
            "seed": self.seed,
            "sensors": list(self.sensors),
            "shapes": {k: list(v) for k, v in self.config.shapes(self.sensors).items()},
            "config": self.config.to_dict(),
        }


class _Batches(torch.utils.data.Dataset[dict[str, torch.Tensor]]):
    """Adapter: indexed by a list of indices, returns the collated batch."""

    def __init__(self, ds: WindowDataset, *, compact: bool) -> None:
        self.ds, self.compact = ds, compact

    def __getitem__(self, indices: Sequence[int]) -> dict[str, torch.Tensor]:  # type: ignore[override]
        return self.ds.batch(indices, compact=self.compact)

    def __len__(self) -> int:
        return len(self.ds)


def to_model_inputs(
    batch: dict[str, torch.Tensor],
    config: WindowConfig,
    *,
    device: torch.device | str | None = None,
    non_blocking: bool = False,
) -> dict[str, torch.Tensor]:
    """A compact batch (see :meth:`WindowDataset.batch`) → float model inputs on ``device``.

    Integer sensor tensors are moved first and converted there, with the same float32
    operations as the CPU path; float tensors are only moved.
    """
    out: dict[str, torch.Tensor] = {}
    for k, v in batch.items():
        x = v.to(device, non_blocking=non_blocking) if device is not None else v
        if k == "evetac" and x.dtype == torch.int8:
            x = (x.to(torch.float32) * _f32(config.event_scale)).clamp_(-0.5, 0.5)
        elif k == "evetac" and x.dtype == torch.uint8:
            x = (x.to(torch.float32) - float(EVENT_FRAME_NEUTRAL)) * _f32(1.0 / 255.0)
            x = x.clamp_(-0.5, 0.5)
        elif k in ("wrist", "gelsight") and x.dtype == torch.uint8:
            x = x.to(torch.float32) * _f32(1.0 / 255.0)
        out[k] = x
    return out


def _f32(v: float) -> torch.Tensor:
    """A 0-d float32 tensor: multiplies exactly like numpy's float32 scalar."""
    return torch.tensor(np.float32(v), dtype=torch.float32)


def _empty(shape: tuple[int, ...], dtype: torch.dtype, *, shared: bool) -> torch.Tensor:
    """An uninitialised tensor, allocated straight in shared memory when ``shared``."""
    if not shared:
        return torch.empty(shape, dtype=dtype)
    elem = torch.empty(0, dtype=dtype)
    storage = elem._typed_storage()._new_shared(int(np.prod(shape)), device=elem.device)
    return elem.new(storage).resize_(*shape)


def _data_root(paths: Any, files: list[Path]) -> Path:
    items = [paths] if isinstance(paths, str | os.PathLike) else list(paths)
    if len(items) == 1 and Path(items[0]).is_dir():
        return Path(items[0])
    return Path(os.path.commonpath([str(f.parent) for f in files]))
