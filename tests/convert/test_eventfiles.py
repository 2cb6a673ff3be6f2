"""Event files (written by the decoders' own writers) through ``convert_event_file``: round trips
of every event, packets, integrated frames, merged image sources, and bad input."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from mitas_data.convert.eventfiles import (
    EVENT_FILE_SUFFIXES,
    PACKET_NS,
    convert_event_file,
)
from mitas_data.episode import EpisodeReader
from mitas_data.episode.validate import validate_episode
from mitas_data.errors import DataError, MitasError, UsageError

from . import eventfiles_fixtures as fx

CHUNK = 3000  # small slices, so packets and frames straddle slice boundaries

WRITERS: dict[str, Callable[[Path, fx.Events], Path]] = {
    "evt2": lambda d, ev: fx.write_prophesee(d / "rec.raw", ev, "EVT2"),
    "evt3": lambda d, ev: fx.write_sensor_evt3(d / "rec.raw", ev),
    "dat": lambda d, ev: fx.write_prophesee(d / "rec.dat", ev, "DAT"),
    "aedat4": lambda d, ev: fx.write_aedat4(d / "rec.aedat4", ev),
    "hdf5-group": lambda d, ev: fx.write_hdf5(d / "rec.h5", ev),
    "hdf5-compound": lambda d, ev: fx.write_hdf5(d / "rec.hdf5", ev, layout="compound"),
    "npz": lambda d, ev: fx.write_npz(d / "rec.npz", ev),
}


def events_for(kind: str, n: int = 20_000) -> fx.Events:
    return fx.make_events(n, t0_us=fx.SIM_EPOCH_US if kind == "aedat4" else 0)


def no_files(out: Path) -> list[Path]:
    return sorted(out.rglob("*")) if out.exists() else []


@pytest.mark.parametrize("kind", list(WRITERS))
def test_round_trip_every_event(kind: str, tmp_path: Path) -> None:
    ev = events_for(kind)
    src = WRITERS[kind](tmp_path, ev)
    assert src.suffix in EVENT_FILE_SUFFIXES
    r = convert_event_file(src, tmp_path / "out", chunk_events=CHUNK)
    assert r.path == tmp_path / "out" / "rec.mcap" and r.bag == src
    assert r.events == r.bag_counts["evetac"] == len(ev)
    span_ms = (int(ev.t[-1]) // 1000) - (int(ev.t[0]) // 1000) + 1
    assert r.counts["evetac"] == span_ms  # one packet per millisecond, empty ones too
    with EpisodeReader(r.path) as ep:
        back = ep.read_events()
        assert (ep.sensors["evetac"].width, ep.sensors["evetac"].height) == fx.SIZE
        stamps = ep.streams["evetac"].log_times
        assert ep.info.extra["time_base"] == ("unix" if kind == "aedat4" else "file")
    np.testing.assert_array_equal(back["t"], ev.t * 1000)
    np.testing.assert_array_equal(back["x"], ev.x)
    np.testing.assert_array_equal(back["y"], ev.y)
    np.testing.assert_array_equal(back["p"], ev.p)
    assert np.all(stamps % PACKET_NS == 0) and np.all(np.diff(stamps) == PACKET_NS)
    # the only problems are the streams an event file cannot give
    assert {p.split("stream ")[1].split(":")[0] for p in r.problems} == {
        "wrist",
        "gelsight",
        "ee_pose",
        "action",
    }


def test_hdf5_time_unit_and_npz_sensor_size(tmp_path: Path) -> None:
    ev = fx.make_events(5000)
    ms = fx.Events(ev.t // 1000 * 1000, ev.x, ev.y, ev.p)  # whole ms, so "ms" is exact
    h5 = fx.write_hdf5(
        tmp_path / "ms.h5", fx.Events(ms.t // 1000, ev.x, ev.y, ev.p), layout="root", t_unit="ms"
    )
    r = convert_event_file(h5, tmp_path / "out", chunk_events=CHUNK)
    with EpisodeReader(r.path) as ep:
        np.testing.assert_array_equal(ep.read_events()["t"], ms.t * 1000)
    npz = fx.write_npz(tmp_path / "big.npz", ev, width=np.array(640), height=np.array(480))
    r = convert_event_file(npz, tmp_path / "out")
    with EpisodeReader(r.path) as ep:
        assert (ep.sensors["evetac"].width, ep.sensors["evetac"].height) == (640, 480)


def test_valid_episode_with_images_and_poses(tmp_path: Path) -> None:
    ev = fx.make_events(20_000)
    raw = fx.write_sensor_evt3(tmp_path / "grasp.raw", ev)
    video = fx.write_video(tmp_path / "wrist.mp4", 50, fps=25.0)
    gel_t = np.round(np.arange(50) * 40e6).astype(np.int64) + 3_000_000
    folder = fx.write_folder(tmp_path / "gelsight", gel_t)
    poses = fx.write_poses(tmp_path / "poses.npz", 0, 2.0)
    r = convert_event_file(
        raw,
        tmp_path / "out",
        images={"wrist": video, "gelsight": folder},
        poses=poses,
        event_frames=True,
        chunk_events=CHUNK,
    )
    assert r.problems == [], r.problems
    assert validate_episode(r.path) == []
    assert r.counts["wrist"] == r.bag_counts["wrist"] == 50
    assert r.counts["gelsight"] == 50 and r.counts["ee_pose"] == 60
    assert r.counts["evetac_frames"] == 400  # 2 s at 200 Hz
    with EpisodeReader(r.path) as ep:
        wrist = ep.read_images("wrist")
        gel = ep.read_images("gelsight")
        frames = ep.read_images("evetac_frames")
        events = ep.read_events()
        assert ep.read_actions().times[1] - ep.read_actions().times[0] == round(1e9 / 15)
    np.testing.assert_array_equal(wrist.times, np.round(np.arange(50) * 40e6).astype(np.int64))
    np.testing.assert_array_equal(gel.times, gel_t)
    np.testing.assert_array_equal(gel.frames[7], fx.frame(7))  # PNG → lossless
    assert abs(float(wrist.frames[10][..., 0].mean()) - fx.frame(10)[..., 0].mean()) < 6
    # an integrated frame: 127 ± 15 per net ON/OFF event in its 5 ms window
    k = 100
    end = int(frames.times[k])
    win = events[(events["t"] >= end - 5_000_000) & (events["t"] < end)]
    want = np.zeros(fx.SIZE[::-1], np.int64)
    np.add.at(want, (win["y"], win["x"]), np.where(win["p"] > 0, 1, -1))
    np.testing.assert_array_equal(frames.frames[k], (127 + 15 * want) % 256)


def test_absolute_times_put_fps_video_at_the_first_event(tmp_path: Path) -> None:
    ev = fx.make_events(5000, t0_us=fx.SIM_EPOCH_US)
    src = fx.write_aedat4(tmp_path / "abs.aedat4", ev)
    video = fx.write_video(tmp_path / "w.mp4", 10, fps=20.0)
    r = convert_event_file(src, tmp_path / "out", images={"wrist": video})
    with EpisodeReader(r.path) as ep:
        t = ep.read_images("wrist").times
    assert int(t[0]) == fx.SIM_EPOCH_US * 1000 and int(t[1] - t[0]) == 50_000_000


def test_evt3_clock_wraps_and_vectors(tmp_path: Path) -> None:
    ev = fx.make_events(4000, duration_s=17.5)  # > 16.78 s: the 24-bit µs clock wraps
    raw = fx.write_sensor_evt3(tmp_path / "wrap.raw", ev)
    r = convert_event_file(raw, tmp_path / "out", chunk_events=CHUNK)
    with EpisodeReader(r.path) as ep:
        back = ep.read_events()
    np.testing.assert_array_equal(back["t"], ev.t * 1000)
    np.testing.assert_array_equal(back["x"], ev.x)


def test_expelliarmus_evt3_is_refused_not_misread(tmp_path: Path) -> None:
    """expelliarmus' writer sends one TIME_HIGH: the reference decoding goes backwards."""
    raw = fx.write_prophesee(tmp_path / "ex.raw", fx.make_events(5000), "EVT3")
    with pytest.raises(DataError, match=r"ex\.raw, stream evetac, at .*go backwards"):
        convert_event_file(raw, tmp_path / "out")
    assert no_files(tmp_path / "out") == []


def test_other_prophesee_encodings_need_expelliarmus(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "expelliarmus", None)  # import fails: not installed
    dat = tmp_path / "x.dat"
    dat.write_bytes(b"% Version 2\n\x00\x08" + b"\0" * 16)
    with pytest.raises(UsageError, match=r"x\.dat.*expelliarmus") as err:
        convert_event_file(dat, tmp_path / "out")
    assert err.value.hint == "pip install 'mitas[events]'"


@pytest.mark.parametrize("module,suffix", [("aedat", ".aedat4"), ("h5py", ".h5")])
def test_missing_decoder_names_the_extra(
    module: str, suffix: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    src = tmp_path / f"f{suffix}"
    src.write_bytes(b"\0" * 64)
    monkeypatch.setitem(sys.modules, module, None)
    with pytest.raises(UsageError, match=module) as err:
        convert_event_file(src, tmp_path / "out")
    assert "mitas[events]" in (err.value.hint or "") and str(src) in str(err.value)


def _garbage_evt2(d: Path) -> Path:
    p = fx.write_prophesee(d / "g.raw", fx.make_events(2000), "EVT2")
    data = bytearray(p.read_bytes())
    data[-2000:] = np.full(500, 0xB0000000, "<u4").tobytes()  # type 0xB: not an EVT2 word
    p.write_bytes(bytes(data))
    return p


def _garbage_evt3(d: Path) -> Path:
    p = fx.write_sensor_evt3(d / "g3.raw", fx.make_events(2000))
    data = bytearray(p.read_bytes())
    data[-2000:] = np.random.default_rng(1).integers(0, 1 << 16, 1000, "<u2").tobytes()
    p.write_bytes(bytes(data))
    return p


def _truncated(d: Path) -> Path:
    p = fx.write_prophesee(d / "t.raw", fx.make_events(2000), "EVT3")
    p.write_bytes(p.read_bytes()[:-1])
    return p


def _truncated_aedat(d: Path) -> Path:
    p = fx.write_aedat4(d / "t.aedat4", fx.make_events(20_000, t0_us=fx.SIM_EPOCH_US))
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    return p


def _backwards(d: Path) -> Path:
    ev = fx.make_events(5000)
    t = ev.t.copy()
    t[4000] = t[100]
    return fx.write_npz(d / "b.npz", fx.Events(t, ev.x, ev.y, ev.p))


def _no_p(d: Path) -> Path:
    ev = fx.make_events(100)
    np.savez(d / "nop.npz", x=ev.x, y=ev.y, t=ev.t)
    return d / "nop.npz"


def _corrupt_npz(d: Path) -> Path:
    p = fx.write_npz(d / "c.npz", fx.make_events(5000))
    p.write_bytes(p.read_bytes()[:3000])
    return p


def _unequal(d: Path) -> Path:
    ev = fx.make_events(100)
    np.savez(d / "u.npz", x=ev.x, y=ev.y[:50], t=ev.t, p=ev.p)
    return d / "u.npz"


BAD: dict[str, tuple[Callable[[Path], Path], str]] = {
    "garbage-evt2": (_garbage_evt2, r"g\.raw.*cannot decode EVT2 data after byte"),
    "garbage-evt3": (_garbage_evt3, r"g3\.raw, stream evetac, at \d"),
    "truncated-evt3": (_truncated, r"t\.raw.*truncated EVT3"),
    "truncated-aedat4": (_truncated_aedat, r"t\.aedat4.*AEDAT4"),
    "backwards": (_backwards, r"b\.npz, stream evetac, at \d+\.\d+ s: event times go backwards"),
    "missing-p": (_no_p, r"nop\.npz.*no event columns x, y, t, p"),
    "corrupt-npz": (_corrupt_npz, r"c\.npz"),
    "unequal": (_unequal, r"u\.npz.*equally long"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_names_file_and_leaves_nothing(case: str, tmp_path: Path) -> None:
    make, pattern = BAD[case]
    src = make(tmp_path)
    out = tmp_path / "out"
    with pytest.raises(DataError, match=pattern):
        convert_event_file(src, out, chunk_events=CHUNK)
    assert no_files(out) == []


def test_events_off_the_given_sensor(tmp_path: Path) -> None:
    src = fx.write_npz(tmp_path / "off.npz", fx.make_events(3000))
    with pytest.raises(DataError, match=r"off\.npz, stream evetac, at .*outside the sensor"):
        convert_event_file(src, tmp_path / "out", sensor_size=(32, 48), chunk_events=CHUNK)
    assert no_files(tmp_path / "out") == []


def test_bad_image_source_and_existing_output(tmp_path: Path) -> None:
    src = fx.write_npz(tmp_path / "e.npz", fx.make_events(2000))
    folder = tmp_path / "gel"
    fx.write_folder(folder, np.array([3, 2, 1]) * 10**16)  # names sort, times strictly rise
    (folder / "1000000000000000000.png").write_bytes(b"not a png")
    with pytest.raises(MitasError, match=r"gel.*1000000000000000000\.png"):
        convert_event_file(src, tmp_path / "out", images={"gelsight": folder})
    assert no_files(tmp_path / "out") == []
    with pytest.raises(DataError, match="not an image stream"):
        convert_event_file(src, tmp_path / "out", images={"action": folder})
    convert_event_file(src, tmp_path / "out")
    with pytest.raises(MitasError, match="exists"):
        convert_event_file(src, tmp_path / "out")
    assert convert_event_file(src, tmp_path / "out", overwrite=True).events == 2000
