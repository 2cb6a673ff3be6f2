"""The simulated rig as an environment: sensors react to contact, in-hand pose, determinism."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
import pytest

from mitas_data.errors import SimError
from mitas_data.sim import STREAM_NAMES, TASKS, make_env, task_descriptions
from mitas_data.sim.env import SimEnv, StepResult


def _events_per_ms(r: StepResult) -> np.ndarray:
    return np.array([len(ev) for _, ev in r.samples["evetac"]])


def _run_until_contact(env: SimEnv, max_steps: int = 120) -> tuple[list[StepResult], int]:
    """Expert steps until the key first touches the lock; returns results and the contact step."""
    out = []
    for k in range(max_steps):
        r = env.step(env.expert_action())
        out.append(r)
        if env.task.force_n > 0.05:  # privileged: contact force of the task
            return out, k
        assert not r.done
    raise AssertionError("no contact")


@pytest.fixture(scope="module")
def key_run() -> tuple[list[StepResult], int, np.ndarray]:
    env = make_env("key_insertion", seed=0)
    env.reset(seed=11)
    results, k = _run_until_contact(env)
    for _ in range(3):
        results.append(env.step(env.expert_action()))
    return results, k, env.gelsight_reference()


def test_registry_lists_tasks_with_descriptions() -> None:
    assert {"key_insertion", "wiping"} <= set(TASKS)
    assert all(len(d) > 20 for d in task_descriptions().values())


def test_step_returns_every_stream_at_its_rate(key_run: tuple) -> None:
    results, _, _ = key_run
    r = results[1]
    assert set(r.samples) == set(STREAM_NAMES)
    n = {k: len(v) for k, v in r.samples.items()}
    assert n["evetac"] in (66, 67) and n["evetac_frames"] in (13, 14)
    assert n["wrist"] in (1, 2) and n["gelsight"] in (1, 2)
    assert n["action"] == n["ee_pose"] == n["gripper"] == 1
    for name, samples in r.samples.items():
        ts = [t for t, _ in samples]
        assert ts == sorted(ts), name
    img = r.samples["wrist"][0][1] if r.samples["wrist"] else results[0].samples["wrist"][0][1]
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    for stamp, ev in r.samples["evetac"]:
        assert np.all((ev["t"] >= stamp) & (ev["t"] < stamp + 1_000_000))


def test_gelsight_changes_on_contact(key_run: tuple) -> None:
    results, k, _ = key_run
    free = [img for r in results[: k - 1] for _, img in r.samples["gelsight"]]
    touch = [img for r in results[k + 1 :] for _, img in r.samples["gelsight"]]
    noise = np.abs(free[-1].astype(int) - free[-2]).mean()  # sensor noise only
    change = np.abs(touch[-1].astype(int) - free[-1]).mean()
    assert change > 1.5 * noise


def test_evetac_bursts_at_contact_and_is_quiet_in_free_space(key_run: tuple) -> None:
    results, k, _ = key_run
    free = np.concatenate([_events_per_ms(r) for r in results[: k - 1]])
    onset = np.concatenate([_events_per_ms(r) for r in results[k : k + 2]])
    assert free.mean() < 2.0  # ~0.8 events/ms of shot noise over 19,200 pixels
    assert onset.max() > 50 * max(free.mean(), 0.1)


def _imprint_centroid(img: np.ndarray, ref: np.ndarray) -> np.ndarray:
    d = np.abs(img.astype(float) - ref).sum(axis=2)
    d = np.where(d > np.percentile(d, 80), d, 0.0)
    rows, cols = np.indices(d.shape)
    return np.array([(d * cols).sum(), (d * rows).sum()]) / d.sum()


@pytest.mark.parametrize(("du", "dv"), [(2.0, 0.0), (0.0, 1.5)])
def test_in_hand_pose_moves_the_gelsight_imprint(du: float, dv: float) -> None:
    env = make_env("key_insertion", seed=0)
    frames = []
    for sign in (-1, 1):
        env.reset(seed=3, in_hand=(4.0 + sign * du, sign * dv, 0.0))
        r = env.step(np.zeros(4))
        frames.append(r.samples["gelsight"][0][1])
    ref = env.gelsight_reference()
    shift = _imprint_centroid(frames[1], ref) - _imprint_centroid(frames[0], ref)
    mm_per_px = env.config.gelsight.mm_per_px
    # columns run along +u (towards the fingertip), rows along -v
    expect = np.array([2 * du, -2 * dv]) / mm_per_px
    main = int(np.argmax(np.abs(expect)))
    assert np.sign(shift[main]) == np.sign(expect[main])  # the centroid moves the right way
    # the imprint moves rigidly by the offset (phase correlation of the contact images)
    diffs = [np.abs(f.astype(np.float32) - ref).sum(axis=2) for f in frames]
    (dx, dy), _ = cv2.phaseCorrelate(diffs[0], diffs[1])
    assert np.allclose([dx, dy], expect, atol=2.0)


def test_in_hand_yaw_rotates_the_imprint() -> None:
    env = make_env("key_insertion", seed=0)
    imgs = []
    for yaw in (-10.0, 10.0):
        env.reset(seed=3, in_hand=(4.0, 0.0, math.radians(yaw)))
        imgs.append(env.step(np.zeros(4)).samples["gelsight"][0][1].astype(int))
    assert np.abs(imgs[0] - imgs[1]).mean() > 5.0
    assert np.abs(imgs[0] - np.flipud(imgs[1])).mean() < np.abs(imgs[0] - imgs[1]).mean()


@pytest.mark.parametrize(
    ("task", "poses"),
    [
        ("key_insertion", ((1.5, -0.8, math.radians(-11)), (6.5, 0.9, math.radians(10)))),
        ("wiping", ((-2.5, 0.4, math.radians(-9)), (2.5, -0.4, math.radians(9)))),
    ],
)
def test_in_hand_pose_reaches_gelsight_but_not_the_wrist_camera(task: str, poses: tuple) -> None:
    """SIM.md: the camera cannot see inside the grasp, so the in-hand pose is tactile-only."""
    env = make_env(task, seed=0)
    wrist, gel = [], []
    for pose in poses:
        env.reset(seed=5, in_hand=pose)
        r = env.step(np.zeros(4))
        wrist.append(np.stack([img for _, img in r.samples["wrist"]]))
        gel.append(np.stack([img for _, img in r.samples["gelsight"]]))
    assert np.array_equal(wrist[0], wrist[1])
    assert np.abs(gel[0].astype(int) - gel[1]).mean() > 1.0


def _episode_arrays(task: str, seed: int, steps: int) -> list[np.ndarray]:
    env = make_env(task, seed=123)
    r = env.reset(seed=seed)
    arrays = [p for name in STREAM_NAMES for _, p in r.samples[name]]
    for _ in range(steps):
        r = env.step(env.expert_action())
        for name in STREAM_NAMES:
            for t, p in r.samples[name]:
                arrays += [np.array([t]), p]
    return arrays


@pytest.mark.parametrize("task", ["key_insertion", "wiping"])
def test_same_seed_same_episode(task: str) -> None:
    a = _episode_arrays(task, 5, 12)
    b = _episode_arrays(task, 5, 12)
    c = _episode_arrays(task, 6, 12)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert len(a) != len(c) or not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))


def test_bad_actions_and_misuse_raise_sim_errors() -> None:
    with pytest.raises(SimError, match="unknown task"):
        make_env("juggling", seed=0)
    env = make_env("wiping", seed=0)
    with pytest.raises(SimError, match="reset"):
        env.step(np.zeros(4))
    env.reset(seed=0)
    with pytest.raises(SimError, match="4 finite"):
        env.step(np.zeros(3))
    with pytest.raises(SimError, match="4 finite"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(SimError, match="hard limit"):
        env.step(np.array([0.1, 0.0, 0.0, 0.0]))
    r = env.step(np.array([0.05, 0.0, 0.0, 0.0]))  # inside the hard limit: clipped to sim limit
    moved = r.samples["ee_pose"][-1][1][:3] - env.reset(seed=0).samples["ee_pose"][0][1][:3]
    assert np.linalg.norm(moved) <= env.config.max_step_mm / 1000 + 1e-9


def test_key_expert_backs_off_a_bound_blade_and_the_arm_yields_towards_the_keyway() -> None:
    # seed 0: the expert's first aim is 2.1 deg off in yaw, so the blade binds short of the
    # success depth; it must notice the stall, back off and retry, and while the blade is in the
    # keyway the walls push the tip towards the keyway's centre (bounded lateral error)
    env = make_env("key_insertion", seed=0)
    env.reset(seed=0)
    task = env.task
    task.expert_style = "scripted"  # type: ignore[attr-defined]  # the one that re-aims
    worst = 0.0
    while True:
        r = env.step(env.expert_action())
        _, ey, ez, _ = task.errors(task.ee)  # type: ignore[attr-defined]
        if task.mode != "free":  # type: ignore[attr-defined]
            worst = max(worst, abs(ey), abs(ez))
        if r.done:
            break
    assert r.success
    assert task._attempt >= 1  # type: ignore[attr-defined]
    assert worst < 1.0  # mm: clearance + chamfer + the arm's give


@pytest.mark.parametrize("style", ["steady", "feedback"])
def test_key_feedback_expert_is_memoryless(style: str) -> None:
    """The default key expert (and its gated variant) is a function of the state alone (no
    phase, no random aim): the same state gives the same action whatever the random stream,
    and it succeeds without a rim catch."""
    env = make_env("key_insertion", seed=0)
    env.reset(seed=0)
    task = env.task
    assert type(task).expert_style == "steady"  # type: ignore[attr-defined]
    task.expert_style = style  # type: ignore[attr-defined]
    while True:
        a = task.expert(np.random.default_rng(1), know_in_hand=True)
        b = task.expert(np.random.default_rng(2), know_in_hand=True)
        np.testing.assert_array_equal(a, b)
        r = env.step(env.expert_action())
        if r.done:
            break
    assert r.success and task.catches == 0  # type: ignore[attr-defined]


def test_physics_only_steps_log_pose_and_render_nothing() -> None:
    """``render=False`` (a rig with its own sensors): pose, gripper and action only, and the
    same seed still gives the same trajectory."""
    runs = []
    for _ in range(2):
        env = make_env("key_insertion", seed=0)
        env.reset(seed=4)
        poses = []
        for _ in range(5):
            r = env.step(env.expert_action(), render=False)
            assert not r.samples["wrist"] and not r.samples["gelsight"]
            assert not r.samples["evetac"] and not r.samples["evetac_frames"]
            assert len(r.samples["ee_pose"]) == len(r.samples["action"]) == 1
            poses.append(r.samples["ee_pose"][0][1])
        runs.append(np.stack(poses))
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0][0], runs[0][-1])  # the arm moved


def test_wrist_camera_tells_a_yaw_from_a_sideways_shift() -> None:
    """key_insertion's tiled wall: a 5° pan and a sideways shift that put the lock at the same
    image column give different views (on a featureless wall they would agree everywhere but
    at the lock, and the policy, which gets no robot state, could not read its yaw)."""
    from mitas_data.sim.tasks.base import rot

    env = make_env("key_insertion", seed=0)
    env.reset(seed=5)
    task, cam = env.task, env._camera
    lx, ly, lz = task.lock  # type: ignore[attr-defined]

    def lock_column(ee: tuple[float, float, float, float]) -> float:
        dx, dy = rot(-ee[3], lx - ee[0], ly - ee[1])
        pc = cam._to_cam(np.array([[dx, dy, lz - ee[2]]]))[0]
        return float(cam._k[1] + cam._k[0] * pc[0] / pc[2])

    def view(ee: tuple[float, float, float, float]) -> np.ndarray:
        rng = np.random.default_rng(0)  # the same noise frame for both views
        args = (task.polygons(), task.outline(), task.nominal_in_hand, env._obj_top, rng)
        return cam.render(ee, *args).astype(float)

    straight = (lx - 120.0, ly, lz, 0.0)
    yaw = math.radians(5.0)
    target = lock_column(straight)

    def offset(y: float) -> float:
        return lock_column((straight[0], y, lz, yaw)) - target

    lo, hi = ly - 40.0, ly + 40.0  # bisect the sideways shift that re-centres the lock
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if offset(mid) * offset(hi) <= 0 else (lo, mid)
    panned = (straight[0], lo, lz, yaw)
    assert abs(lock_column(panned) - lock_column(straight)) < 0.05
    wall = np.abs(view(panned) - view(straight))[:30]  # top rows: wall only
    assert wall.mean() > 3.0


def test_key_steady_expert_advances_near_the_wall_where_the_gated_one_holds() -> None:
    """Within 10 mm of the wall and 0.5 mm off the keyway (inside the 0.65 mm chamfer window):
    the steady expert advances 0.7 mm per step while servoing; the gated one holds (advance 0)
    until it is aligned to 0.15 mm."""
    env = make_env("key_insertion", seed=0)
    env.reset(seed=0)
    task = env.task
    while task.errors(task.ee)[0] < -8.0:  # type: ignore[attr-defined]
        env.step(env.expert_action())
    x, y, z, yaw = task.ee
    task.ee = (x, y, z + 0.5, yaw)  # 0.5 mm above the keyway
    steady = task._expert_feedback(know_in_hand=True, gate=False)  # type: ignore[attr-defined]
    gated = task._expert_feedback(know_in_hand=True, gate=True)  # type: ignore[attr-defined]
    assert steady[0] == pytest.approx(0.7, abs=0.05)  # mm, forward
    assert gated[0] == pytest.approx(0.0, abs=0.05)
    assert steady[2] == pytest.approx(gated[2]) and steady[2] < -0.3  # both servo down


def test_keyway_walls_hold_the_blade_and_a_twist_turns_the_key_in_the_fingers() -> None:
    """The keyway walls are rigid: a blade 6 mm in turns at most atan(clearance / depth). A
    commanded turn beyond that twists the gel up to the grasp's torsional friction limit, the
    couple of wall forces jams the push, and past the limit the key turns in the fingers (the
    in-hand yaw changes, GelSight casts the new pose). Turning back frees the blade."""
    from mitas_data.sim.tasks.key_insertion import CLEARANCE_MM

    env = make_env("key_insertion", seed=0)
    env.reset(seed=0)
    task: Any = env.task
    while task.mode != "inserted" or task.depth < 6.0:
        assert not env.step(env.expert_action()).done
    g = task.grasp
    cap = g.friction * 2 * task.grip_n * g.torque_radius_mm / g.rot_stiffness_nmm_per_rad
    before, depth, e0 = task.in_hand[2], task.depth, task.errors(task.ee)[3]
    turned = 0.0
    for _ in range(4):  # 4 x 1.7 deg against the walls, no push
        env.step(np.array([0.0, 0.0, 0.0, 0.03]))
        turned += 0.03
        limit = math.atan2(CLEARANCE_MM, task.depth)
        assert abs(task.key_yaw_error()) <= limit + 1e-9
        assert abs(task.twist) <= cap + 1e-12
    slip = task.in_hand[2] - before
    # held at the walls' limit with the gel at its friction limit: the rest of the turn slipped
    assert slip == pytest.approx(-(e0 + turned - limit - cap), abs=1e-9)
    assert abs(slip) > math.radians(2.0)
    assert env._height_pose == task.in_hand  # GelSight casts the slipped grasp
    assert task.metrics()["in_hand_slip_deg"] == f"{math.degrees(slip):.3f}"
    for _ in range(3):  # pushing 2 mm per step with the gel twisted at its limit: jammed
        env.step(np.array([0.002, 0.0, 0.0, 0.0]))
    assert task.depth < depth + 0.5
    while True:  # the expert reads the new grasp, turns back and finishes
        r = env.step(env.expert_action())
        if r.done:
            break
    assert r.success and task.depth >= 12.0
    assert task._wall_twist(math.radians(100.0), 0.0) == (0.0, 0.0)  # at the mouth: no hold


def test_wiping_ink_fades_with_wear_so_the_stroke_under_way_shows() -> None:
    # revision 2: after the expert's forward stroke at the 5 N target every bin of the line holds
    # 5 of the 7 N dose (2/7 of the ink: drawn at half), nothing is wiped yet, and the drawn line
    # changes colour; after the back stroke most of it is gone
    env = make_env("wiping", seed=0)
    env.reset(seed=3)
    task = env.task
    assert task.revision == 2
    full = {c for _, c in task.polygons()}
    assert np.all(task.ink_left() == 4)  # type: ignore[attr-defined]
    after_forward: np.ndarray | None = None
    while True:
        r = env.step(env.expert_action())
        if task._expert_phase == "sweep_back" and after_forward is None:  # type: ignore[attr-defined]
            after_forward = task.ink_left()  # type: ignore[attr-defined]
            half = {c for _, c in task.polygons()}
        if r.done:
            break
    assert after_forward is not None and r.success
    assert np.all(after_forward == 2)
    ink = (30, 60, 160)
    assert ink in full and ink not in half and len(half - full) == 1  # one faded shade, no ink
    left = task.ink_left()  # type: ignore[attr-defined]
    assert np.mean(left == 0) >= 0.9 and left.max() <= 1  # success: >= 90 % wiped
