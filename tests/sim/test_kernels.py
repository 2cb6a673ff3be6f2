"""Sensor-model kernels of the simulated rig: event camera, noise, frames, GelSight shading."""

from __future__ import annotations

import numpy as np

from mitas_data.episode.spec import EVENT_DTYPE
from mitas_data.functional.activation import frame_activation
from mitas_data.functional.events import integrate_frames
from mitas_data.sim.config import EvetacConfig, GelSightConfig
from mitas_data.sim.evetac import DotPattern, EventCamera, noise_events, to_event_array
from mitas_data.sim.gelsight import GelSightRenderer, deform, penetration
from mitas_data.sim.meshes import HeightMapCaster, PadGrid, key_mesh

MS = 1_000_000


def _camera(n: int = 4) -> EventCamera:
    cfg = EvetacConfig(width=n, height=1, threshold_sigma=0.0, refractory_ns=100_000)
    return EventCamera(cfg, np.zeros(n, np.float32))


def test_event_camera_ramp_gives_threshold_crossings_in_order() -> None:
    cam = _camera()
    t = np.arange(1, 11, dtype=np.int64) * MS
    ramp = np.linspace(0.11, 1.1, 10, dtype=np.float32)  # +1.1 log units over 10 ms
    logs = np.stack([ramp, -ramp, np.zeros(10), np.full(10, 0.05)], axis=1).astype(np.float32)
    et, ei, ep = cam.process(t, logs, np.arange(4))
    on = et[(ei == 0)]
    off = et[(ei == 1)]
    assert len(on) == 5 and np.all(ep[ei == 0] == 1)  # floor(1.1 / 0.2)
    assert len(off) == 5 and np.all(ep[ei == 1] == 0)
    assert np.all(np.diff(np.sort(on)) > 0)
    assert not np.any(ei >= 2)  # a static pixel and a sub-threshold one stay silent
    # interpolated stamps: the first crossing (0.2) lies within the 2nd ms
    assert 1 * MS <= on.min() < 2 * MS + MS // 2


def test_event_camera_refractory_limits_the_rate() -> None:
    cfg = EvetacConfig(width=1, height=1, threshold_sigma=0.0, refractory_ns=500_000)
    cam = EventCamera(cfg, np.zeros(1, np.float32))
    et, _, _ = cam.process(np.array([MS]), np.array([[2.0]], np.float32), np.arange(1))
    assert len(et) == 2  # 10 thresholds crossed in 1 ms, but one event per 0.5 ms
    assert et.max() - et.min() >= cfg.refractory_ns
    # the pixel stays blocked across calls: a new crossing right after waits for the period
    t2 = np.array([et.max() + 100_000 + MS // 2], np.int64)
    et2, _, _ = cam.process(t2, np.array([[2.5]], np.float32), np.arange(1))
    assert len(et2) <= 1 and (len(et2) == 0 or et2[0] >= et.max() + cfg.refractory_ns)


def test_noise_is_poisson_at_the_configured_rate() -> None:
    cfg = EvetacConfig()
    n_pix = cfg.width * cfg.height
    t, pix, pol = noise_events(0, 10**9, n_pix, cfg, np.random.default_rng(0))
    expect = cfg.noise_rate_hz * n_pix
    assert abs(len(t) - expect) < 5 * np.sqrt(expect)
    assert t.min() >= 0 and t.max() < 10**9 and pix.max() < n_pix
    assert abs(pol.mean() - cfg.noise_on_fraction) < 0.1


def test_integrated_frames_step_and_wrap_like_evetac() -> None:
    t = np.array([1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 6 * MS], np.int64)
    pix = np.array([0] * 9 + [5, 5], np.int64)
    pol = np.array([1] * 9 + [0, 0], np.uint8)
    ev = to_event_array(t, pix, pol, width=4)
    assert ev.dtype == EVENT_DTYPE
    frames = integrate_frames(ev, np.array([0, 5 * MS, 10 * MS]), 4, 2, step=15, neutral=127)
    assert frames.shape == (2, 2, 4)
    assert frames[0, 0, 0] == (127 + 9 * 15) % 256  # nine ON events wrap past 255
    assert frames[0, 1, 1] == 127 - 15 and frames[1, 1, 1] == 127 - 15
    assert np.count_nonzero(frames != 127) == 3
    assert frame_activation(frames)[0] > 0


def test_dot_pattern_has_63_dots_and_moves_with_displacement() -> None:
    pat = DotPattern(EvetacConfig())
    assert pat.n_dots == 63
    rest = pat.image_u8().astype(int)
    moved = pat.image_u8(np.full((63, 2), 1.5, np.float32)).astype(int)
    assert rest.min() < 80 and rest.max() > 150  # dark dots on a bright gel
    assert np.abs(moved - rest).max() > 40


def test_gelsight_imprint_from_ray_cast_height_map() -> None:
    cfg = GelSightConfig()
    caster = HeightMapCaster(key_mesh(), PadGrid(cfg.width, cfg.height, cfg.mm_per_px))
    h = caster.height((4.0, 0.0, 0.0))
    assert caster.height((4.0, 0.0, 0.0)) is h and caster.casts == 1  # cached per pose
    pen = penetration(h, cfg.indent_mm)
    assert 0 < (pen > 0).mean() < 0.8 and abs(float(pen.max()) - cfg.indent_mm) < 1e-5
    defl = deform(pen, cfg.pyramid_sigmas_px, cfg.pyramid_weights)
    assert np.all(defl[pen > 0] >= pen[pen > 0] * 0.96)  # contact core pinned
    r = GelSightRenderer(cfg)
    img = r.render(h, np.zeros((4, 3)), 1.0, np.random.default_rng(0))
    ref = r.reference()
    assert img.shape == ref.shape == (cfg.height, cfg.width, 3) and img.dtype == np.uint8
    assert np.abs(img.astype(int) - ref).mean() > 3 * cfg.noise_sigma


def test_patch_renders_give_the_same_events_as_full_renders() -> None:
    """The bounded patch path renders only pixels that can fire: same events, bit for bit."""
    cfg = EvetacConfig()
    pat = DotPattern(cfg)
    rng = np.random.default_rng(3)
    rest = pat.log_image(np.zeros((pat.n_dots, 2), np.float32))
    full, patches = EventCamera(cfg, rest), EventCamera(cfg, rest)
    dots = np.arange(0, pat.n_dots, 2)  # a subset of the dots moves
    t = np.arange(1, 34, dtype=np.int64) * MS
    drift = np.zeros((len(dots), 2), np.float32)
    n_events = 0
    for step in range(4):
        ring = 0.4 * np.sin(np.arange(len(t)) * 2.1 + step)[:, None, None]  # vibration, px
        drift += rng.normal(0.0, 0.8, drift.shape).astype(np.float32)
        disp = (drift[None] + ring * rng.normal(1.0, 0.3, (1, len(dots), 2))).astype(np.float32)
        logs = pat.log_patches(disp, dots).reshape(len(t), -1)
        a = full.process(t, logs, pat.pix[dots].ravel())
        ey, ex = pat.factors(disp, dots)
        b = patches.process_patches(t, ey, ex, pat.pix[dots], bounds=pat.factor_bounds(disp, dots))
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x, y)
        for name in ("ref", "level", "last_t"):
            assert np.array_equal(getattr(full, name), getattr(patches, name)), name
        n_events += len(a[0])
        t = t + len(t) * MS
    assert n_events > 100  # the comparison saw real activity
