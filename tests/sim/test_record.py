"""Recording the simulated rig into episode files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mitas_data.episode import EpisodeReader
from mitas_data.errors import EpisodeWriteError, SimError
from mitas_data.sim import episode_seed, record_sim, record_sim_episode
from mitas_data.sim.config import SimConfig


def test_record_two_episodes_then_read_back(tmp_path: Path) -> None:
    seen = []
    rs = record_sim(
        tmp_path,
        task="wiping",
        episodes=2,
        seed=4,
        progress=lambda i, n, r: seen.append((i, n, r.path.name)),
    )
    assert [p for _, _, p in seen] == ["episode_000000.mcap", "episode_000001.mcap"]
    assert rs[0].seed == episode_seed(4, 0) != rs[1].seed
    with EpisodeReader(rs[0].path) as rd:
        assert rd.info.task == "wiping" and rd.info.episode_index == 0
        t, frames = rd.read_images("gelsight")
        assert frames.shape[1:] == (120, 160, 3) and len(t) == rs[0].counts["gelsight"]
        ev = rd.read_events()
        assert len(ev) == rs[0].events and np.all(np.diff(ev["t"]) >= 0)
        assert rd.reference("gelsight") is not None
    with pytest.raises(EpisodeWriteError, match="exists"):
        record_sim(tmp_path, task="wiping", episodes=1, seed=4)


def test_same_seed_gives_identical_file_bytes(tmp_path: Path) -> None:
    cfg = SimConfig()
    a = record_sim_episode(tmp_path / "a.mcap", task="key_insertion", seed=9, config=cfg)
    b = record_sim_episode(tmp_path / "b.mcap", task="key_insertion", seed=9, config=cfg)
    c = record_sim_episode(tmp_path / "c.mcap", task="key_insertion", seed=9, episode_index=1)
    assert a.path.read_bytes() == b.path.read_bytes()
    assert a.path.read_bytes() != c.path.read_bytes()


def test_unknown_task_is_a_sim_error(tmp_path: Path) -> None:
    with pytest.raises(SimError, match="unknown task"):
        record_sim(tmp_path, task="nope", episodes=1)


def test_demo_noise_is_executed_while_the_expert_action_is_recorded(tmp_path: Path) -> None:
    """DART-style demos: the motion differs from the recorded action by noise of the asked
    size; without noise the recorded action is the motion (z is world-aligned, the EE moves
    freely before contact)."""
    from mitas_data.sim import DemoNoise

    def dz_residual(noise: DemoNoise | None) -> tuple[np.ndarray, dict[str, str]]:
        (r,) = record_sim(tmp_path / str(noise), episodes=1, seed=3, noise=noise)
        with EpisodeReader(r.path) as ep:
            poses, acts = ep.read_poses(), ep.read_actions()
            extra = dict(ep.info.extra)
        z = poses.position[:, 2]
        moved = np.diff(z)[: len(acts.delta)]  # poses: one at reset, then one after each step
        return (moved - acts.delta[: len(moved), 2])[:20] * 1e3, extra  # mm

    clean, clean_extra = dz_residual(None)
    noisy, noisy_extra = dz_residual(DemoNoise(mm=0.5, deg=0.0))
    assert np.abs(clean).max() < 1e-6 and "demo_noise_mm" not in clean_extra
    assert 0.25 < noisy.std() < 1.0, noisy  # 0.5 mm asked
    assert noisy_extra["demo_noise_mm"] == "0.5" and noisy_extra["demo_noise_deg"] == "0"
    assert clean_extra["expert_style"] == "steady" and clean_extra["expert_push_mm"] == "2"
    with pytest.raises(SimError, match="noise"):
        DemoNoise(mm=-1.0)


def test_demo_kicks_are_rare_large_perturbations(tmp_path: Path) -> None:
    """Kicks: on about ``kick_rate`` of the steps the executed dz differs from the recorded
    action by about ``kick_mm``; on the others not at all (no per-step noise asked)."""
    from mitas_data.sim import DemoNoise

    noise = DemoNoise(kick_rate=0.2, kick_mm=1.0, kick_deg=2.0)
    (r,) = record_sim(tmp_path / "kicks", episodes=1, seed=3, noise=noise)
    with EpisodeReader(r.path) as ep:
        poses, acts = ep.read_poses(), ep.read_actions()
        extra = dict(ep.info.extra)
    moved = np.diff(poses.position[:, 2])[: len(acts.delta)]
    res = np.abs(moved - acts.delta[: len(moved), 2])[:40] * 1e3  # mm, free motion
    kicked = res > 0.05
    assert 2 <= kicked.sum() <= 16, res  # 8 expected in 40 steps
    assert np.median(res[kicked]) > 0.2 and res[~kicked].max() < 1e-6
    assert extra["demo_kick_rate"] == "0.2" and extra["demo_kick_deg"] == "2"
    assert not DemoNoise(kick_rate=0.5).active  # a rate without a size kicks nothing
    with pytest.raises(SimError, match="kick rate"):
        DemoNoise(kick_rate=1.5, kick_mm=1.0)


def test_demo_aim_is_one_offset_until_the_first_contact(tmp_path: Path) -> None:
    """Aiming error: every executed dz differs from the recorded action by one constant until
    the key first touches the wall, and not at all afterwards; the rim then catches the key
    more often than with the clean expert, which still inserts it."""
    from mitas_data.sim import DemoNoise

    noise = DemoNoise(aim_mm=0.4, aim_deg=1.0)
    (r,) = record_sim(tmp_path / "aim", episodes=1, seed=3, noise=noise)
    with EpisodeReader(r.path) as ep:
        poses, acts = ep.read_poses(), ep.read_actions()
        extra = dict(ep.info.extra)
    moved = np.diff(poses.position[:, 2])[: len(acts.delta)]
    res = (moved - acts.delta[: len(moved), 2]) * 1e3  # mm
    offset = np.abs(res) > 1e-6
    k = int(np.argmin(offset))  # the first step without the offset: after the first contact
    assert k > 10 and offset[:k].all() and not offset[k:].any(), res
    assert np.ptp(res[:k]) < 1e-6 and abs(res[0]) > 0.01
    assert extra["demo_aim_mm"] == "0.4" and extra["demo_aim_deg"] == "1"
    assert noise.active and not DemoNoise().active
    catches = {}
    for name, n in (("clean", None), ("aimed", noise)):
        rs = record_sim(tmp_path / name, episodes=6, seed=11, noise=n)
        assert all(x.success for x in rs)
        catches[name] = 0
        for x in rs:
            with EpisodeReader(x.path) as ep:
                catches[name] += int((ep.outcome or {})["rim_catches"])
    assert catches["aimed"] >= catches["clean"] + 2, catches
    with pytest.raises(SimError, match="aim"):
        DemoNoise(aim_deg=-1.0)


def test_demo_late_reaction_holds_the_last_action_after_each_contact_onset(
    tmp_path: Path,
) -> None:
    """Late reaction: after each contact onset the executed action is the one executed at the
    onset for ``late_steps`` steps (seen by a pass-through spy on the env), while the recorded
    labels are the expert's own; where the rim caught the key the labels back off while the
    key is still pushed on, and the expert still inserts it."""
    from mitas_data.sim import DemoNoise, make_env

    env = make_env("key_insertion", seed=0)
    seen: list[tuple[np.ndarray, float]] = []
    step = env.step

    def spy(action: np.ndarray, **kw: bool):  # type: ignore[no-untyped-def]
        out = step(action, **kw)
        seen.append((np.array(action, np.float64), env.task.force_n))
        return out

    env.step = spy  # type: ignore[method-assign]
    noise = DemoNoise(mm=0.2, deg=0.3, kick_rate=0.1, kick_mm=0.6, kick_deg=4.0, late_steps=4)
    r = record_sim_episode(tmp_path / "late.mcap", seed=21, env=env, noise=noise)
    with EpisodeReader(r.path) as ep:
        labels = ep.read_actions().delta
        extra, outcome = dict(ep.info.extra), ep.outcome or {}
    assert r.success and extra["demo_late_steps"] == "4" and int(outcome["rim_catches"]) >= 1
    acts = np.array([a for a, _ in seen])
    touching = np.array([f > 0.0 for _, f in seen])
    onsets = [i for i in range(len(seen)) if touching[i] and (i == 0 or not touching[i - 1])]
    assert onsets
    held = 0
    for i in onsets:
        if i < held:
            continue  # an onset inside a hold does not restart it
        for j in range(i + 1, min(i + 5, len(acts))):
            assert np.array_equal(acts[j], acts[i]), (i, j)
        held = i + 5
    backed = [j for i in onsets for j in range(i + 1, i + 5) if j < len(acts)]
    assert any(labels[j, 0] < 0 < acts[j, 0] for j in backed)  # pushed on, labelled back off
    with pytest.raises(SimError, match="whole number"):
        DemoNoise(late_steps=1.5)  # type: ignore[arg-type]


def test_a_late_press_holds_only_the_onsets_advance(tmp_path: Path) -> None:
    """``late_press``: after a contact onset one action is executed while held, with no dyaw
    (a spy on the env); it moves the hand into the wall only (no sideways or vertical command:
    the EE's y and z move by the rim's friction alone), and the episode says so in its
    metadata; without late steps, or on a task with no press direction, it is refused."""
    from mitas_data.sim import DemoNoise, make_env

    env = make_env("key_insertion", seed=0)
    seen: list[tuple[np.ndarray, float, float]] = []
    step = env.step

    def spy(action: np.ndarray, **kw: bool):  # type: ignore[no-untyped-def]
        out = step(action, **kw)
        seen.append((np.array(action, np.float64), env.task.force_n, env.task.ee[1]))
        return out

    env.step = spy  # type: ignore[method-assign]
    kw = dict(mm=0.2, deg=0.3, kick_rate=0.1, kick_mm=0.6, kick_deg=4.0, late_steps=4)
    r = record_sim_episode(
        tmp_path / "press.mcap", seed=21, env=env, noise=DemoNoise(**kw, late_press=True)
    )
    with EpisodeReader(r.path) as ep:
        extra = dict(ep.info.extra)
    assert r.success and extra["demo_late_hold"] == "press"
    acts = np.array([a for a, _, _ in seen])
    touching = np.array([f > 0.0 for _, f, _ in seen])
    onset = next(i for i in range(len(seen)) if touching[i])
    held = acts[onset + 1]
    assert held[3] == 0.0 and held[0] > 0.0
    for j in range(onset + 2, onset + 5):
        assert np.array_equal(acts[j], held), (onset, j, acts[j])
    lateral = [y for _, _, y in seen[onset + 1 : onset + 5]]
    assert np.ptp(lateral) < 0.05, lateral  # mm (it moved 0.26 mm per step along the tool axis)
    with pytest.raises(SimError, match="late_steps"):
        DemoNoise(late_press=True)
    wipe = make_env("wiping", seed=0)
    with pytest.raises(SimError, match="press direction"):
        record_sim_episode(
            tmp_path / "w.mcap",
            task="wiping",
            seed=1,
            env=wipe,
            noise=DemoNoise(late_steps=2, late_press=True),
        )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["press.mcap"]  # nothing left behind


def test_expert_labels_record_the_experts_action_for_the_actors_states(tmp_path: Path) -> None:
    """DAgger data: an actor drives (here one that only creeps forward), and each recorded
    action is what the expert would do in the state the actor reached (checked by replaying the
    actor with the expert queried at every step); the motion is the actor's, not the label."""
    from mitas_data.sim import ExpertLabels, make_env

    creep = np.array([1e-3, 0.0, 0.0, 0.0])
    r = record_sim_episode(
        tmp_path / "dagger.mcap",
        task="key_insertion",
        seed=3,
        act=lambda _: creep,
        max_steps=30,
        labels=ExpertLabels(),
    )
    with EpisodeReader(r.path) as ep:
        poses, acts = ep.read_poses(), ep.read_actions()
        extra = dict(ep.info.extra)
    assert extra["action_labels"] == "expert" and extra["expert_mix"] == "0"
    env = make_env("key_insertion", seed=3)
    env.reset(seed=episode_seed(3, 0))
    expert = []
    for _ in range(30):
        expert.append(env.expert_action())
        env.step(creep)
    np.testing.assert_allclose(acts.delta, np.array(expert), atol=1e-9)
    assert np.abs(np.diff(poses.position[:, 2])).max() < 1e-9  # the creeper never moved in z
    assert np.abs(acts.delta[:, 2]).max() > 1e-4  # while the expert would have


def test_expert_mix_one_executes_the_expert(tmp_path: Path) -> None:
    """``expert_mix=1``: every step executes the label, so the episode is the expert's own."""
    from mitas_data.sim import ExpertLabels

    r = record_sim_episode(
        tmp_path / "mix.mcap",
        task="key_insertion",
        seed=3,
        act=lambda _: np.zeros(4),
        labels=ExpertLabels(expert_mix=1.0),
    )
    assert r.success
    with EpisodeReader(r.path) as ep:
        poses, acts = ep.read_poses(), ep.read_actions()
    moved = np.diff(poses.position[:, 2])[:20]
    np.testing.assert_allclose(moved, acts.delta[:20, 2], atol=1e-9)
    with pytest.raises(SimError, match="expert_mix"):
        ExpertLabels(expert_mix=1.5)
    with pytest.raises(SimError, match="pass act"):
        record_sim_episode(tmp_path / "x.mcap", seed=1, labels=ExpertLabels())
    assert not (tmp_path / "x.mcap").exists()


def test_record_sim_chooses_the_expert_and_records_it(tmp_path: Path) -> None:
    """``expert_style`` / ``expert_push_mm`` reach the task's expert (the gated, gentler one
    takes longer on the same reset) and each episode's metadata names them."""
    (steady,) = record_sim(tmp_path / "steady", episodes=1, seed=4)
    (gated,) = record_sim(
        tmp_path / "gated", episodes=1, seed=4, expert_style="feedback", expert_push_mm=0.7
    )
    assert steady.success and gated.success and gated.steps > steady.steps
    with EpisodeReader(gated.path) as ep:
        extra = dict(ep.info.extra)
    assert extra["expert_style"] == "feedback" and extra["expert_push_mm"] == "0.7"
    with pytest.raises(SimError, match="push"):
        record_sim(tmp_path / "bad", episodes=1, expert_push_mm=0.0)
    with pytest.raises(SimError, match="one expert"):
        record_sim(tmp_path / "wipe", task="wiping", episodes=1, expert_style="steady")
    assert not (tmp_path / "bad").exists() or not any((tmp_path / "bad").iterdir())


def test_a_rollouts_recorded_actions_replayed_from_its_seed_reproduce_it(tmp_path: Path) -> None:
    # examples/contact_trace.py reads the privileged state of rollouts by replaying them: the
    # executed actions of a file, stepped in a fresh rig reset with the file's seed, must give
    # back the recorded poses and outcome exactly (sensor noise included in the rig's rng);
    # seed 21: the jittered expert catches the rim twice, then inserts the key in 42 steps
    from mitas_data.sim import make_env

    env = make_env("key_insertion", seed=0)
    jitter = np.random.default_rng(5)  # the actor's own randomness: not in the file

    def act(_: object) -> np.ndarray:
        noise = jitter.normal(0.0, [4e-4, 1.5e-3, 2e-4, 0.02])
        return np.asarray(env.expert_action(), np.float64) + noise

    rec = record_sim_episode(
        tmp_path / "r.mcap", task="key_insertion", seed=21, env=env, act=act, max_steps=60
    )
    with EpisodeReader(rec.path) as ep:
        seed, actions, poses = int(ep.info.extra["seed"]), ep.read_actions(), ep.read_poses()
        outcome = dict(ep.outcome or {})
    replay = make_env("key_insertion", seed=1)
    replay.reset(seed=seed)
    ee = [replay.step(a).samples["ee_pose"][-1][1] for a in actions.delta]
    assert len(ee) == len(actions.times) == rec.steps
    np.testing.assert_allclose(np.array(ee)[:, :3], poses.position[1:], atol=1e-9)
    assert outcome["rim_catches"] != "0"  # the rim was met: contact replays too
    assert str(replay.task.catches) == outcome["rim_catches"]  # type: ignore[attr-defined]
    assert replay.task.success() == rec.success
    other = make_env("key_insertion", seed=1)
    other.reset(seed=seed + 1)
    moved = [other.step(a).samples["ee_pose"][-1][1] for a in actions.delta]
    assert not np.allclose(np.array(moved)[:, :3], poses.position[1:])
