"""Oracles of the simulated rig: the privileged expert succeeds, and the same expert without the
in-hand pose (what GelSight tells a policy) fails: GelSight information is necessary."""

from __future__ import annotations

import pytest

from mitas_data.sim import TASKS, make_env


def _success_rate(task: str, seeds: range, *, know_in_hand: bool) -> float:
    env = make_env(task, seed=0)
    wins = 0
    for s in seeds:
        env.reset(seed=s)
        while True:
            r = env.step(env.expert_action(know_in_hand=know_in_hand))
            if r.done:
                break
        assert type(r.success) is bool  # not numpy's bool_: results go into JSON as they are
        wins += r.success
    return wins / len(seeds)


@pytest.mark.parametrize("task", sorted(TASKS))
def test_expert_succeeds_fast(task: str) -> None:
    assert _success_rate(task, range(2000, 2003), know_in_hand=True) == 1.0


@pytest.mark.parametrize("task", sorted(TASKS))
def test_expert_blind_to_in_hand_pose_fails_fast(task: str) -> None:
    assert _success_rate(task, range(1000, 1004), know_in_hand=False) <= 0.5


@pytest.mark.slow
@pytest.mark.parametrize("task", sorted(TASKS))
def test_expert_succeeds_on_95_percent(task: str) -> None:
    assert _success_rate(task, range(30), know_in_hand=True) >= 0.95


#: Measured: the expert 40/40 on seeds 0-39 for both tasks; blind, seeds 100-139: key_insertion
#: 3/40, wiping 3/40 (2/20 each on the 20 seeds below). Key: an uncorrected offset or yaw misses
#: the keyway or binds. Wiping: an uncorrected offset along the finger leaves too little force
#: or slips the grasp; an uncorrected tilt crushes one edge of the felt, so the wiping share of
#: the force drops and, on the stroke whose friction adds to the edge's torque, the grasp slips:
#: either sign fails.
BLIND_MAX = 0.3


@pytest.mark.slow
@pytest.mark.parametrize("task", sorted(TASKS))
def test_expert_blind_to_in_hand_pose_fails_on_most(task: str) -> None:
    assert _success_rate(task, range(100, 120), know_in_hand=False) <= BLIND_MAX
