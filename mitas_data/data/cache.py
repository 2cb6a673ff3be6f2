"""On-disk cache behind :class:`~mitas_data.data.dataset.WindowDataset` (an implementation detail).

Entries are folders of ``.npy`` arrays keyed by the episode's content fingerprint and the
parameters that shape them: ``ep-*`` (stream counts, sensor sizes, actions), ``img-*`` (one
image stream decoded and resized, uint8, RGB planar, with publish times), ``ev-*`` (ON − OFF
event counts of every control step's window, int8 when that is exact for the event scale,
stored sparse: :class:`EventCounts`). Each is built in a
temporary folder and renamed into place, so two processes may build at once (one rename wins,
the other's copy is dropped); the cache is trimmed to a byte bound, least recently used first,
never removing an entry in use. Building reads the episode in bounded pieces.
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
from typing import Any

import numpy as np
from numpy.lib.format import open_memmap
from numpy.typing import ArrayLike, NDArray

from mitas_data.data.windows import (
    WindowConfig,
    check_frame_times,
    first_event_time,
    plan_windows,
)
from mitas_data.episode.reader import EpisodeReader
from mitas_data.errors import DataError, MissingStreamError
from mitas_data.functional import resize_frames, signed_event_counts, split_events

CACHE_VERSION = 2  # 2: first_event_ns is the first packet's publish time
_FINGERPRINT_BYTES = 1 << 20
_EVENT_GROUP = 32  # observation windows stacked per events read while building


def default_cache_dir() -> Path:
    env = os.environ.get("MITAS_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "mitas" / "windows"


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


class WindowCache:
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
            # other processes build, rename and remove entries meanwhile: one that vanishes
            # between the listing and its stat is skipped
            try:
                if d.name.startswith(".tmp-") and time.time() - d.stat().st_mtime > 3600:
                    shutil.rmtree(d, ignore_errors=True)  # left by a killed builder
                elif not d.name.startswith(".") and (d / "done").exists():
                    size = sum(f.stat().st_size for f in d.iterdir())
                    entries.append((d.stat().st_mtime, d, size))
            except FileNotFoundError:
                continue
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


def build_episode(d: Path, path: Path) -> None:
    with EpisodeReader(path) as r:
        meta = {
            "path": str(path),
            "streams": {
                k: {"count": v.count, "first_ns": v.first_ns} for k, v in r.streams.items()
            },
            "hw": {k: [v.height, v.width] for k, v in r.sensors.items()},
            "first_event_ns": (
                first_event_time(r) if r.has("evetac") and r.streams["evetac"].count else None
            ),
            "episode_index": r.info.episode_index,
        }
        acts = r.read_actions() if r.has("action") else None
    np.save(d / "action_ns.npy", np.zeros(0, np.int64) if acts is None else acts.times)
    np.save(
        d / "actions.npy",
        np.zeros((0, 4), np.float32) if acts is None else acts.delta.astype(np.float32),
    )
    (d / "meta.json").write_text(json.dumps(meta))


def build_frames(d: Path, path: Path, stream: str, hw: tuple[int, int], count: int) -> None:
    """One image stream decoded and resized to ``hw``: uint8 frames, RGB stored planar
    (count, 3, h, w) as the model takes them, so a window is filled by plain copies."""
    rgb = stream != "evetac_frames"
    frames = open_memmap(
        d / "frames.npy", mode="w+", dtype=np.uint8, shape=(count, 3, *hw) if rgb else (count, *hw)
    )
    times = np.zeros(count, np.int64)
    n = 0
    with EpisodeReader(path) as r:
        for t, f in r.iter_images(stream):
            if n == count:
                raise DataError("more frames than the index lists", path=path, stream=stream)
            one = resize_frames(f[None], hw)[0]
            frames[n] = one.transpose(2, 0, 1) if rgb else one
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


def count_dtype(scale: float) -> type[np.integer[Any]]:
    """Smallest signed type whose clipped counts still reproduce ``clip(scale·count, ±½)``."""
    for dt in (np.int8, np.int16):
        if np.iinfo(dt).max * scale >= 0.5:
            return dt
    return np.int32


def build_events(
    d: Path, path: Path, action_ns: NDArray[np.int64], cfg: WindowConfig, sensor_hw: tuple[int, int]
) -> None:
    """Every control step's window of signed event counts, stored sparse (:class:`EventCounts`):
    a window holds ~0.2 % non-zero cells in the sim (48 MB dense per 150-step episode)."""
    dt = count_dtype(cfg.event_scale)
    lim = np.iinfo(dt).max
    starts = action_ns - cfg.window_ns
    index: list[NDArray[np.int32]] = []
    value: list[NDArray[Any]] = []
    nnz = np.zeros(len(starts), np.int64)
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
            flat = c.reshape(len(st), -1)
            rows, cols = np.nonzero(flat)  # row-major: sorted by window, then cell
            index.append(cols.astype(np.int32))
            value.append(flat[rows, cols].astype(dt))
            nnz[g : g + len(st)] = np.bincount(rows, minlength=len(st))
    offsets = np.concatenate([[0], np.cumsum(nnz)]).astype(np.int64)
    np.save(d / "offsets.npy", offsets)
    np.save(d / "index.npy", np.concatenate(index) if index else np.zeros(0, np.int32))
    np.save(d / "value.npy", np.concatenate(value) if value else np.zeros(0, dt))
    shape = [len(action_ns), cfg.evetac_frames, *cfg.evetac_hw]
    (d / "shape.json").write_text(json.dumps(shape))


class EventCounts:
    """Read-only view of an ``ev-*`` entry: windows of signed event counts ``[N, bins, h, w]``
    stored as CSR rows (``offsets`` [N + 1], ``index`` int32 flat cell, ``value``), memory-mapped;
    indexing with an int array returns the dense windows, like the dense array would."""

    def __init__(self, d: Path) -> None:
        self.shape: tuple[int, ...] = tuple(json.loads((d / "shape.json").read_text()))
        self._offsets = np.load(d / "offsets.npy")
        # plain ndarray views of the maps: slicing an np.memmap costs a subclass object each time
        self._index = np.asarray(np.load(d / "index.npy", mmap_mode="r"))
        self._value = np.asarray(np.load(d / "value.npy", mmap_mode="r"))
        self.dtype = self._value.dtype

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, rows: ArrayLike) -> NDArray[Any]:
        r = np.asarray(rows, np.int64)
        out = np.empty((*r.shape, *self.shape[1:]), self.dtype)
        self.read_into(r, out)
        return out

    def read_into(self, rows: ArrayLike, out: NDArray[Any]) -> None:
        """Densify ``rows`` into ``out`` (shape ``(*rows.shape, *shape[1:])``, any numeric dtype,
        C-contiguous): no intermediate array, so a batch fills its own buffer directly."""
        flat = np.asarray(rows, np.int64).reshape(-1)
        if not out.flags.c_contiguous:  # a reshape would copy, and the counts would be lost
            raise DataError("event counts are read into C-contiguous arrays only")
        if not flat.size:
            return
        dst = out.reshape(len(flat), -1)  # a view: out is contiguous
        dst[...] = 0
        offsets = self._offsets
        for k, row in enumerate(flat.tolist()):
            a, b = int(offsets[row]), int(offsets[row + 1])
            if b > a:
                dst[k, self._index[a:b]] = self._value[a:b]


@dataclass(frozen=True, slots=True)
class PreparedEpisode:
    """One episode's cache entries and window plan (small arrays only)."""

    path: Path
    dirs: dict[str, Path]  # sensor key -> cache entry (frames.npy, or EventCounts' arrays)
    action_ns: NDArray[np.int64]
    actions: NDArray[np.float32]
    obs_action: NDArray[np.int64]
    history: NDArray[np.int64]
    sample_idx: dict[str, NDArray[np.int64]]
    fingerprint: str


def prepare_episode(
    cache: WindowCache, path: Path, config: WindowConfig, sensors: Sequence[str]
) -> PreparedEpisode:
    """Build (or find) the entries one episode needs and plan its windows.

    Raises:
        MissingStreamError: a stream the sensors need is absent or empty (names file, stream).
    """
    cfg, v = config, CACHE_VERSION
    fp = episode_fingerprint(path)
    ep_dir = cache.entry(f"ep-{fp}-v{v}", partial(build_episode, path=path))
    meta = json.loads((ep_dir / "meta.json").read_text())
    streams = meta["streams"]
    for stream in ("action", *(cfg.stream_of(s) for s in sensors)):
        if streams.get(stream, {}).get("count", 0) == 0:
            err = MissingStreamError(
                "stream needed for windows is absent or empty", path=path, stream=stream
            )
            raise err
    action_ns = np.load(ep_dir / "action_ns.npy")
    dirs: dict[str, Path] = {}
    times: dict[str, NDArray[np.int64]] = {}
    first_event: int | None = None
    for s in sensors:
        stream, hw = cfg.stream_of(s), cfg.out_hw(s)
        if stream == "evetac":
            sensor_hw = tuple(meta["hw"].get("evetac", [0, 0]))
            if min(sensor_hw) <= 0:
                raise MissingStreamError(
                    "evetac sensor resolution is not recorded", path=path, stream=stream
                )
            key = (
                f"ev-{fp}-{cfg.window_ns}-{cfg.evetac_frames}-{hw[0]}x{hw[1]}-"
                f"{np.dtype(count_dtype(cfg.event_scale)).name}-csr-v{v}"
            )
            build = partial(
                build_events,
                path=path,
                action_ns=action_ns,
                cfg=cfg,
                sensor_hw=(int(sensor_hw[0]), int(sensor_hw[1])),
            )
            dirs[s] = cache.entry(key, build)
            first_event = int(meta["first_event_ns"])
        else:
            count = int(streams[stream]["count"])
            key = f"img-{fp}-{stream}-{hw[0]}x{hw[1]}-chw-v{v}"
            build = partial(build_frames, path=path, stream=stream, hw=hw, count=count)
            dirs[s] = cache.entry(key, build)
            times[s] = np.load(dirs[s] / "times.npy")
            check_frame_times(times[s], path=path, stream=stream)
    obs_action, history, sample_idx = plan_windows(action_ns, times, first_event, cfg)
    actions = np.load(ep_dir / "actions.npy")
    return PreparedEpisode(path, dirs, action_ns, actions, obs_action, history, sample_idx, fp)
