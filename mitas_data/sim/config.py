"""Configuration of the simulated rig: clocks, sensor resolutions and sensor-model constants.

Units: lengths in millimetres inside the sim (poses written to episodes are converted to metres),
angles in radians, forces in newtons, times in int nanoseconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final

#: Fixed epoch of every simulated episode (2024-01-01T00:00:00Z), so equal seeds give equal bytes.
SIM_EPOCH_NS: Final = 1_704_067_200_000_000_000
NS_PER_MS: Final = 1_000_000
NS_PER_S: Final = 1_000_000_000


@dataclass(frozen=True, slots=True)
class ClockConfig:
    """Rates of the rig. Every sensor sample lies on the 1 ms physics tick grid."""

    control_rate_hz: int = 15  # policy / action rate; step k starts at k * 1e9 // 15 ns
    tick_ns: int = NS_PER_MS  # physics sub-step and Evetac render period (1 kHz)
    wrist_period_ms: int = 40  # 25 Hz wrist RGB, phase 0
    gelsight_period_ms: int = 40  # 25 Hz GelSight
    gelsight_phase_ms: int = 13  # GelSight frames are not phase-locked to the wrist camera
    gelsight_exposure_ms: int = 30  # exposure window ending at the frame stamp
    event_frame_period_ms: int = 5  # 200 Hz integrated Evetac frames (stamped at window end)


@dataclass(frozen=True, slots=True)
class GelSightConfig:
    """GelSight Mini model: gel patch, optics and marker grid."""

    width: int = 160  # px (image u axis = along the finger, towards the fingertip)
    height: int = 120  # px (image v axis = across the finger)
    mm_per_px: float = 0.1  # 16 x 12 mm sensing area
    indent_mm: float = 0.55  # gel indentation of the highest object point at nominal grip
    nominal_grip_n: float = 20.0  # grip force at which ``indent_mm`` holds
    pyramid_sigmas_px: tuple[float, ...] = (2.0, 5.0, 11.0)  # gel deformation spread
    pyramid_weights: tuple[float, ...] = (0.6, 0.3, 0.12)
    light_elevation_deg: float = 35.0  # three coloured lights (R, G, B) 120 deg apart
    light_gain: float = 170.0  # grey levels per unit of (n . l) change
    background_rgb: tuple[float, float, float] = (118.0, 140.0, 128.0)
    marker_pitch_px: int = 16  # marker grid pitch (10 x 7 markers)
    marker_radius_px: float = 2.2
    marker_darkness: float = 0.55  # marker transmits 45 % of the light
    exposure_samples: int = 4  # sub-exposures averaged per frame (motion blur)
    noise_sigma: float = 1.5  # grey-level sensor noise


@dataclass(frozen=True, slots=True)
class EvetacConfig:
    """Evetac model: dot-pattern gel seen by an event camera (DVXplorer Mini, at sim resolution)."""

    width: int = 160  # px; the real sensor is 640 x 480, the sim declares its own resolution
    height: int = 120
    mm_per_px: float = 0.125  # 20 x 15 mm gel
    dots_x: int = 9  # 63 dots on a 9 x 7 grid, as on the real gel
    dots_y: int = 7
    dot_pitch_px: float = 17.0
    dot_sigma_px: float = 2.3  # dots are soft (optics blur), Gaussian profile
    dot_depth: float = 0.8  # dot absorbs 80 % of the background light at its centre
    background: float = 0.8  # relative background intensity (vignetted)
    contrast_threshold: float = 0.2  # C, log-intensity step per event
    threshold_sigma: float = 0.03  # per-pixel spread of C
    refractory_ns: int = 500_000  # 0.5 ms dead time after an event
    noise_rate_hz: float = 0.04  # per-pixel shot/leak noise (after on-sensor BA filtering)
    noise_on_fraction: float = 0.6  # leak noise is biased towards ON
    render_epsilon_px: float = 0.01  # dot moves smaller than this do not re-render the gel
    frame_step: int = 15  # integrated frame: +-15 per event, wraps modulo 256
    frame_neutral: int = 127


@dataclass(frozen=True, slots=True)
class WristConfig:
    """Wrist camera: pinhole model rigidly mounted above the upper finger, looking forward."""

    width: int = 160
    height: int = 120
    focal_px: float = 115.0  # ~70 deg horizontal field of view
    offset_mm: tuple[float, float, float] = (-35.0, 0.0, 55.0)  # in the EE frame (fwd, left, up)
    pitch_deg: float = 18.0  # looks down by this much
    noise_sigma: float = 2.0


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Everything the rig needs besides the task."""

    clock: ClockConfig = field(default_factory=ClockConfig)
    gelsight: GelSightConfig = field(default_factory=GelSightConfig)
    evetac: EvetacConfig = field(default_factory=EvetacConfig)
    wrist: WristConfig = field(default_factory=WristConfig)
    max_step_mm: float = 20.0  # sim speed limit per control step (0.3 m/s); larger deltas clip
    max_step_rad: float = 0.1  # sim yaw limit per control step (1.5 rad/s)
    hard_step_m: float = 0.075  # a delta beyond this is an error, not a clip
    hard_step_rad: float = 0.15
    gripper_width_mm: float = 2.6  # finger opening when holding the object
    grip_force_n: float = 20.0
