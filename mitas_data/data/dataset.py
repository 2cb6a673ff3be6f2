"""PyTorch dataset of training windows over episode files or folders (the torch boundary).

``WindowDataset(paths, sensors="V+G+E")`` yields one dict of tensors per observation: the
selected sensor keys, ``action``, ``action_mask`` (see :mod:`mitas_data.data.windows` for shapes,
ranges and policies), plus ``episode`` (index into ``dataset.episodes``) and ``time_ns``.

* Split by episode: files are sorted, permuted with ``np.random.default_rng(seed)``, and the first
  ``round(val_fraction · n)`` (at least one when ``n > 1`` and ``val_fraction > 0``) form ``val``.
* Statistics (:mod:`mitas_data.data.stats`) cover the training split only (``split="train"``
  and ``"val"`` both use the training episodes' statistics; ``"all"`` uses every episode), so
  held-out episodes never shape the normalisation. They are kept in the cache folder
  (``<cache_dir>/stats/<fingerprint>.json``, keyed by those episodes and the window parameters)
  and never written into the data folder; ``stats_path`` names another file. Explicit ``stats``
  are checked and used as given. A training run stores its own copy (``RUN/stats.json``).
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
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from numpy.typing import NDArray

from mitas_data.data.cache import (
    EventCounts,
    PreparedEpisode,
    WindowCache,
    default_cache_dir,
    episode_fingerprint,
    prepare_episode,
)
from mitas_data.data.stats import NormStats, compute_stats
from mitas_data.data.windows import WindowConfig
from mitas_data.episode.spec import EVENT_FRAME_NEUTRAL
from mitas_data.episode.validate import episode_files
from mitas_data.errors import DataError, MissingStreamError
from mitas_data.functional import (
    action_chunks,
    counts_to_frames,
    event_frames_to_signed,
    minmax_normalize,
)
from mitas_data.sensors import parse_sensors

__all__ = [
    "WindowDataset",
    "default_cache_dir",
    "episode_fingerprint",
    "find_episodes",
    "split_episodes",
    "to_model_batch",
    "to_model_inputs",
]

_STATS_SAMPLES = 32  # frames per episode and sensor used for image statistics

Split = Literal["train", "val", "all"]


def find_episodes(paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> list[Path]:
    """Finished episode files (``*.mcap``) from files and folders (recursive), resolved, sorted
    and de-duplicated (:func:`~mitas_data.episode.validate.episode_files`: a missing path or
    none found is a usage error)."""
    items = [paths] if isinstance(paths, str | os.PathLike) else list(paths)
    return sorted(
        {p.resolve() for p in episode_files(map(Path, items), required=True, partial=False)}
    )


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


class WindowDataset(torch.utils.data.Dataset[dict[str, Any]]):
    """Training windows over episode files or folders (see module docstring).

    Args:
        paths: episode files and/or folders (searched recursively for ``*.mcap``).
        sensors: ``"V"``, ``"V+G"``, ``"V+E"``, ``"V+G+E"`` or a list of sensor keys.
        config: window parameters (default :class:`WindowConfig`).
        split, val_fraction, seed: episode split.
        stats: normalisation statistics to use as given (e.g. from a checkpoint).
        stats_path: where statistics are stored (default: in the cache folder, see above).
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
        cache = WindowCache(Path(cache_dir) if cache_dir else default_cache_dir(), cache_max_bytes)
        prepared: list[PreparedEpisode] = []
        for f in files:
            try:
                prepared.append(prepare_episode(cache, f, self.config, self.sensors))
            except MissingStreamError as err:
                if on_missing != "skip":
                    raise
                warnings.warn(f"skipping episode: {err.render()}", stacklevel=2)
        if not prepared:
            raise DataError("no usable episodes", hint="check the sensor subset and the files")
        cache.trim()
        self.cache_built = list(cache.built)
        found = [e.path for e in prepared]
        basis = set(
            found
            if split == "all"
            else split_episodes(found, split="train", val_fraction=val_fraction, seed=seed)
        )
        target = Path(stats_path) if stats_path else None
        self.stats = self._stats([e for e in prepared if e.path in basis], stats, target, cache)
        chosen = set(split_episodes(found, split=split, val_fraction=val_fraction, seed=seed))
        self._episodes = [e for e in prepared if e.path in chosen]
        self.episodes = [e.path for e in self._episodes]
        self._offsets = np.cumsum([0] + [len(e.obs_action) for e in self._episodes])
        self._lo = self.stats.action.min
        self._hi = self.stats.action.max
        self._maps: dict[tuple[int, int, str], NDArray[Any] | EventCounts] = {}

    def _stats(
        self,
        eps: list[PreparedEpisode],
        given: NormStats | None,
        stats_path: Path | None,
        cache: WindowCache,
    ) -> NormStats:
        """The given statistics (checked), or those of ``eps`` (the training episodes), read
        from their file when it matches, else computed and stored there."""
        if given is not None:
            given.check(self.sensors)
            return given
        blob = json.dumps([sorted(e.fingerprint for e in eps), self.config.fingerprint()])
        fingerprint = hashlib.sha256(blob.encode()).hexdigest()[:20]
        target = stats_path or cache.root / "stats" / f"{fingerprint}.json"
        if target.exists():
            stored = NormStats.load(target)  # malformed files are an error, not a silent redo
            if stored.meta.get("fingerprint") == fingerprint and all(
                s in stored.images for s in self.sensors
            ):
                return stored

        def samples(s: str) -> Iterator[NDArray[np.float32]]:
            # one episode's samples at a time: a list of all of them is ~40 MB of float32 per
            # episode for Evetac (32 windows of 16 x 120 x 160), 22 GB for 570 episodes
            for e in eps:
                arr = self._open(e.dirs[s], s)
                pick = np.unique(np.linspace(0, len(arr) - 1, _STATS_SAMPLES).astype(np.int64))
                yield self._values(s, np.asarray(arr[pick]))

        stats = compute_stats(
            [e.actions for e in eps],
            {s: samples(s) for s in self.sensors},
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
        """Cached arrays → model-input values, channels last for RGB (stored planar)."""
        if self._is_events(sensor):
            return counts_to_frames(raw, scale=self.config.event_scale)
        if sensor == "evetac":
            return event_frames_to_signed(raw)
        return raw.transpose(0, 2, 3, 1).astype(np.float32) / np.float32(255.0)

    # --- access ----------------------------------------------------------------------------------

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def episode_rows(self, e: int) -> range:
        """The rows (window indices) of episode ``e`` (``episodes[e]``)."""
        return range(int(self._offsets[e]), int(self._offsets[e + 1]))

    def _map(self, e: int, sensor: str) -> NDArray[Any] | EventCounts:
        key = (os.getpid(), e, sensor)  # opened lazily in each worker process
        m = self._maps.get(key)
        if m is None:
            m = self._maps[key] = self._open(self._episodes[e].dirs[sensor], sensor)
        return m

    def _open(self, entry: Path, sensor: str) -> NDArray[Any] | EventCounts:
        """A cache entry's array: event-count windows or memory-mapped uint8 frames."""
        if self._is_events(sensor):
            return EventCounts(entry)
        # a plain ndarray view of the map: indexing an np.memmap builds a subclass object each time
        return np.asarray(np.load(entry / "frames.npy", mmap_mode="r"))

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
            if isinstance(src, EventCounts):  # int8 counts [n_obs, bins, h, w] → clip(scale·count)
                dst = out[s][j].reshape(n_obs, *src.shape[1:])
                src.read_into(ep.history[r], dst)  # the counts, in dst's dtype
                if not compact:
                    np.multiply(dst, np.float32(cfg.event_scale), out=dst)
                    np.clip(dst, np.float32(-0.5), np.float32(0.5), out=dst)
                continue
            sel = ep.sample_idx[s][r].reshape(-1)  # [n_obs · n_frames] frame rows
            # the window's frames in batch order: RGB [n_obs·n, 3, h, w] (stored planar) ->
            # [n_obs, 3n, h, w] frame-major channels; Evetac frames [n_obs·n, h, w]
            dst = out[s][j].reshape(len(sel), *src.shape[1:])
            if compact:  # straight from the map into the batch ("clip": no buffered copy)
                np.take(src, sel, axis=0, out=dst, mode="clip")
                continue
            frames = src[sel]
            if s == "evetac":  # uint8, 127 = no event
                np.subtract(frames, np.float32(EVENT_FRAME_NEUTRAL), out=dst)
                np.multiply(dst, np.float32(1.0 / 255.0), out=dst)
                np.clip(dst, np.float32(-0.5), np.float32(0.5), out=dst)
            else:
                np.multiply(frames, np.float32(1.0 / 255.0), out=dst)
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
        return self.batch_loader(
            sampler, num_workers=num_workers, compact=compact, persistent_workers=num_workers > 0
        )

    def batch_loader(
        self,
        batch_sampler: Iterable[Sequence[int]],
        *,
        num_workers: int = 0,
        compact: bool = False,
        **kwargs: Any,
    ) -> torch.utils.data.DataLoader[dict[str, torch.Tensor]]:
        """A DataLoader of whole batches, one :meth:`batch` fill per list of indices that
        ``batch_sampler`` yields: the same tensors as ``default_collate`` of the items, without
        the per-item allocation and collate copy (what ``train()`` uses)."""
        return torch.utils.data.DataLoader(
            _Batches(self, compact=compact),
            sampler=batch_sampler,  # type: ignore[arg-type]
            batch_size=None,
            num_workers=num_workers,
            **kwargs,
        )

    def fingerprint(self) -> str:
        """Hash of this split's episode contents (as fingerprinted when preparing them) and
        the window parameters: equal iff the same windows would be cut."""
        blob = json.dumps([[e.fingerprint for e in self._episodes], self.config.fingerprint()])
        return hashlib.sha256(blob.encode()).hexdigest()[:20]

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


def to_model_batch(
    batch: Mapping[str, Any], device: torch.device | str | None = None
) -> dict[str, torch.Tensor]:
    """The tensors of a batch that a policy reads (everything but ``time_ns``), on ``device``."""
    return {
        k: v.to(device) for k, v in batch.items() if isinstance(v, torch.Tensor) and k != "time_ns"
    }


def _f32(v: float) -> torch.Tensor:
    """A 0-d float32 tensor: multiplies exactly like numpy's float32 scalar."""
    return torch.tensor(np.float32(v), dtype=torch.float32)


def _empty(shape: tuple[int, ...], dtype: torch.dtype, *, shared: bool) -> torch.Tensor:
    """An uninitialised tensor, allocated straight in shared memory when ``shared``.

    This uses ``TypedStorage._new_shared``, a private torch API (the one ``default_collate``
    itself uses). The public ``torch.empty(...).share_memory_()`` allocates and then copies
    into shared memory: measured 1.3-1.6x the allocation time for a batch of 64 full-size
    windows (wrist 102 vs 69 ms, float Evetac 337 vs 211 ms, int8 Evetac 68 vs 51 ms, 2-core
    CPU, load ~3), so the private call stays."""
    if not shared:
        return torch.empty(shape, dtype=dtype)
    elem = torch.empty(0, dtype=dtype)
    storage = elem._typed_storage()._new_shared(int(np.prod(shape)), device=elem.device)
    return elem.new(storage).resize_(*shape)
