"""Event files, image sources and pose files for the event-file tests, written with the
decoders' own writers (expelliarmus for Prophesee, dv-processing for AEDAT4, h5py, numpy)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

SIZE = (64, 48)  # sensor width, height
SIM_EPOCH_US = 1_700_000_000_000_000  # an absolute (Unix) start for AEDAT4


@dataclass(frozen=True)
class Events:
    """Fixture events: t µs int64, x, y, p."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    p: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


def make_events(
    n: int = 20_000, *, duration_s: float = 2.0, t0_us: int = 0, seed: int = 0
) -> Events:
    """Random events on the :data:`SIZE` sensor over ``duration_s``, sorted, a few at equal times;
    the first at ``t0_us`` and the last near the end so the span is the full duration."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, int(duration_s * 1e6), n)).astype(np.int64)
    t[0], t[-1] = 0, int(duration_s * 1e6) - 1
    return Events(
        t + t0_us,
        rng.integers(0, SIZE[0], n).astype(np.uint16),
        rng.integers(0, SIZE[1], n).astype(np.uint16),
        rng.integers(0, 2, n).astype(np.uint8),
    )


def write_prophesee(path: Path, ev: Events, encoding: str) -> Path:
    """EVT2 / EVT3 (``.raw``) or DAT with expelliarmus' writer."""
    from expelliarmus import Wizard

    arr = np.zeros(len(ev), np.dtype([("t", "<i8"), ("x", "<i2"), ("y", "<i2"), ("p", "u1")]))
    arr["t"], arr["x"], arr["y"], arr["p"] = ev.t, ev.x, ev.y, ev.p
    Wizard(encoding=encoding).save(path, arr)
    return path


def write_sensor_evt3(path: Path, ev: Events) -> Path:
    """EVT 3.0 as a sensor writes it (a TIME_HIGH word per 4096 µs step, vector words) with a
    Prophesee header, by mitas' encoder (expelliarmus' writer sends one TIME_HIGH only)."""
    from mitas_data.convert.evt3 import encode_evt3

    words = encode_evt3(ev.t, ev.x, ev.y, ev.p)
    head = f"% evt 3.0\n% format EVT3;height={SIZE[1]};width={SIZE[0]}\n% end\n"
    path.write_bytes(head.encode() + words.astype("<u2").tobytes())
    return path


def write_aedat4(path: Path, ev: Events) -> Path:
    """AEDAT4 with dv-processing's writer (times must be absolute µs)."""
    import dv_processing as dv

    cfg = dv.io.MonoCameraWriter.EventOnlyConfig("DVXplorer_fixture", SIZE)
    writer = dv.io.MonoCameraWriter(str(path), cfg)
    for s in range(0, len(ev), 5000):
        store = dv.EventStore()
        for i in range(s, min(len(ev), s + 5000)):
            store.push_back(int(ev.t[i]), int(ev.x[i]), int(ev.y[i]), bool(ev.p[i]))
        writer.writeEvents(store)
    del writer  # flushes and closes the file
    return path


def write_hdf5(path: Path, ev: Events, *, layout: str = "group", t_unit: str | None = None) -> Path:
    """HDF5 with h5py: ``group`` (events/x, ...), ``root`` (x, y, t, p) or ``compound``."""
    import h5py

    with h5py.File(path, "w") as f:
        if layout == "compound":
            rows = np.zeros(
                len(ev), np.dtype([("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])
            )
            rows["x"], rows["y"], rows["p"], rows["t"] = ev.x, ev.y, ev.p, ev.t
            f.create_dataset("CD/events", data=rows, chunks=True)
            f.attrs["width"], f.attrs["height"] = SIZE
            return path
        g = f.create_group("events") if layout == "group" else f
        for name in ("x", "y", "t", "p"):
            g.create_dataset(name, data=getattr(ev, name), chunks=True, compression="gzip")
        if t_unit is not None:
            g["t"].attrs["t_unit"] = t_unit
        g.attrs["width"], g.attrs["height"] = SIZE
    return path


def write_npz(path: Path, ev: Events, **extra: np.ndarray) -> Path:
    np.savez(path, x=ev.x, y=ev.y, t=ev.t, p=ev.p, **extra)
    return path


def frame(i: int, hw: tuple[int, int] = (48, 64)) -> np.ndarray:
    """A smooth RGB test frame whose mean grows with ``i`` (survives JPEG/MPEG roughly)."""
    h, w = hw
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 0] = (20 + 4 * i) % 256
    img[..., 1] = np.linspace(0, 200, w, dtype=np.uint8)[None, :]
    img[..., 2] = np.linspace(0, 200, h, dtype=np.uint8)[:, None]
    return img


def write_video(path: Path, n: int, fps: float = 25.0) -> Path:
    """An mp4 (mp4v) of ``n`` :func:`frame` images, written by OpenCV."""
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (64, 48))
    for i in range(n):
        vw.write(frame(i)[..., ::-1])
    vw.release()
    return path


def write_folder(path: Path, times_ns: np.ndarray) -> Path:
    """PNG images named by their Unix-epoch nanosecond stamps."""
    path.mkdir(parents=True, exist_ok=True)
    for i, t in enumerate(times_ns.tolist()):
        cv2.imwrite(str(path / f"{t:019d}.png"), frame(i)[..., ::-1])
    return path


def write_poses(path: Path, t0_ns: int, duration_s: float, rate_hz: float = 30.0) -> Path:
    """A straight-line trajectory with a slow yaw turn and a gripper width."""
    n = int(duration_s * rate_hz)
    t = t0_ns + np.round(np.arange(n) * 1e9 / rate_hz).astype(np.int64)
    s = np.arange(n) / rate_hz
    pos = np.stack([0.4 + 0.01 * s, 0.02 * s, 0.3 - 0.005 * s], axis=1)
    np.savez(path, t_ns=t, position=pos, yaw=0.1 * s, gripper_width=np.full(n, 0.02))
    return path
