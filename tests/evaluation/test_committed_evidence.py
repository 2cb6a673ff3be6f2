"""The committed evidence checkpoints (docs/evidence/<task>/<variant>/) load as the README says,
hold the sensor set their folder names, and their committed rollout summaries add up."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pytest
import torch

from mitas_data.evaluation.runs import load_run
from mitas_data.sensors import parse_sensors

EVIDENCE = Path(__file__).resolve().parents[2] / "docs" / "evidence"
RUNS = sorted(p.parent for p in EVIDENCE.glob("*/*/config.json"))

#: V+G+E warm-started from the folder's V+G with the copied weights frozen
#: (examples/train_evidence_frozen.toml): only Evetac's stem, embedding and readout trained
FROZEN = (
    "key_insertion-rigid1600-frozen",
    "key_insertion-rigid1600-seed1-frozen",
    "key_insertion-rigid1600-seed2-frozen",
    "key_insertion-rigid1600-seed3-frozen",  # its V+G trained in the same folder (seed 3)
)
#: the V+G+E warm starts made since the stem-centre count is copied with the centres
WARM_FIXED = (
    "key_insertion-rigid1600-seed1-warmfix",
    "key_insertion-rigid1600-seed1-gentle",
    "key_insertion-rigid1600-gentle",
    "key_insertion-rigid1600-seed2-gentle",
    *FROZEN,
)


def test_there_are_committed_runs() -> None:
    assert any(r.parent.name == "key_insertion-prior" for r in RUNS), RUNS


@pytest.mark.parametrize("run", RUNS, ids=lambda r: f"{r.parent.name}/{r.name}")
def test_committed_run_loads_with_the_sensors_it_is_named_after(run: Path) -> None:
    loaded = load_run(run)
    # V+G+E, V+G+E-step1500, V+G-cotrain, V+G+E-dagger: the sensor set before any suffix
    variant = run.name.split("-")[0]
    assert loaded.sensors == parse_sensors(variant)
    assert loaded.train_config.cotrain == run.name.endswith("-cotrain")
    summary = run / "eval_sim.json"
    if summary.exists():
        js = json.loads(summary.read_text())
        rollouts = js["rollouts"]
        assert len(rollouts) == js["episodes"]
        assert sum(bool(r["success"]) for r in rollouts) == js["successes"]
        assert all(not str(r.get("path", "")).startswith("/") for r in rollouts)  # no local paths


def test_a_run_trained_before_task_revisions_warns_at_eval(tmp_path: Path) -> None:
    """Checkpoints written before runs recorded the sim task revision (every folder before
    key_insertion's rigid keyway walls) cannot tell which physics they learnt: `mitas eval
    --sim` says so instead of silently scoring them on the current physics."""
    from mitas_data.evaluation.closed_loop import evaluate_sim
    from mitas_data.sim.tasks.key_insertion import KeyInsertion

    run = EVIDENCE / "key_insertion-push1600-warm" / "V"
    assert load_run(run).trained_revisions is None
    assert KeyInsertion.revision >= 2
    with pytest.warns(UserWarning, match="does not record the key_insertion revision"):
        evaluate_sim(run, episodes=1, out=tmp_path / "sim", max_steps=2, seed=1)


def test_the_faded_ink_wiping_table_was_trained_on_wiping_revision_2() -> None:
    """wiping-fade800's demos were recorded with the ink that fades as it wears (wiping
    revision 2), and its checkpoints say so; the folders before it do not record a revision."""
    from mitas_data.sim.tasks.wiping import Wiping

    assert Wiping.revision == 2
    for v in ("V+G", "V+G+E"):
        assert load_run(EVIDENCE / "wiping-fade800" / v).trained_revisions == {"wiping": ["2"]}
    assert load_run(EVIDENCE / "wiping" / "V+G").trained_revisions is None


def test_dagger_rollouts_warn_as_eval_does(tmp_path: Path) -> None:
    """`mitas record --policy RUN` (DAgger) checks the run's trained task and revision as
    `mitas eval --sim` does: an old checkpoint warns, and one trained on key insertion warns
    when it drives the wiping rig."""
    from mitas_data.evaluation.dagger import record_dagger

    old = EVIDENCE / "key_insertion-push1600-warm" / "V"
    with pytest.warns(UserWarning, match="does not record the key_insertion revision"):
        record_dagger(old, tmp_path / "old", episodes=1, seed=1)
    new = EVIDENCE / "key_insertion-rigid1600" / "V"
    with pytest.warns(UserWarning, match="a task this run was never trained on"):
        record_dagger(new, tmp_path / "wipe", task="wiping", episodes=1, seed=1)


def test_the_rigid_wall_table_was_trained_on_the_sims_revision(tmp_path: Path) -> None:
    """key_insertion-rigid1600 (its co-trained V+G and its training seed 1 too) was recorded and
    trained on the current key_insertion revision: its checkpoints say so, and evaluating one
    raises no revision warning."""
    import warnings

    from mitas_data.evaluation.closed_loop import evaluate_sim
    from mitas_data.sim.tasks.key_insertion import KeyInsertion

    folder = EVIDENCE / "key_insertion-rigid1600"
    runs = [folder / v for v in ("V", "V+G", "V+G+E")]
    runs.append(EVIDENCE / "key_insertion-rigid1600-cotrain" / "V+G-cotrain")
    runs += [EVIDENCE / "key_insertion-rigid1600-seed1" / v for v in ("V+G", "V+G+E")]
    runs += [EVIDENCE / f / "V+G+E" for f in WARM_FIXED]
    for run in runs:
        revs = load_run(run).trained_revisions
        assert revs == {"key_insertion": [str(KeyInsertion.revision)]}, run
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        evaluate_sim(folder / "V", episodes=1, out=tmp_path / "sim", max_steps=2, seed=1)


def test_the_warm_starts_since_the_fix_copied_the_centre_count() -> None:
    """The V+G+E of these folders were warm-started with the stem-centre count copied (so the
    copied centres were not reset to a batch mean at their first step); the earlier warm starts
    (rigid1600, rigid1600-seed1) were not."""
    from mitas_data.training.checkpoint import load_checkpoint

    def copied(folder: str) -> list[str]:
        meta = load_checkpoint(EVIDENCE / folder / "V+G+E", weights_only=True).meta
        return list(meta["init_from"]["copied"])

    for folder in WARM_FIXED:
        assert "encoder.centre_updates" in copied(folder), folder
    assert "encoder.centre_updates" not in copied("key_insertion-rigid1600-seed1")


def test_a_frozen_warm_start_kept_its_source_weights_bit_for_bit() -> None:
    """The frozen V+G+E of these folders computes V+G's wrist and GelSight features and DiT head
    with V+G's very weights (and its stem centres): what it adds is Evetac's branch alone."""
    from mitas_data.training.checkpoint import load_checkpoint

    for folder in FROZEN:
        vge = load_checkpoint(EVIDENCE / folder / "V+G+E", weights_only=True)
        vg = load_checkpoint(EVIDENCE / folder / "V+G", weights_only=True)
        init = vge.meta["init_from"]
        copied = set(init["copied"])
        assert init["frozen"] > 0 and len(copied) > 50, folder
        source = (vg.path / "model.safetensors").read_bytes()  # the very V+G it started from
        assert init["weights"] == hashlib.sha256(source).hexdigest(), folder
        params = dict(load_run(EVIDENCE / folder / "V+G+E").policy.named_parameters())
        assert {k for k in params if k in copied} == {k for k in params if k in vg.model}
        fresh = set(vge.model) - copied
        assert fresh and all("evetac" in k for k in fresh), sorted(fresh)
        for k in sorted(copied):
            if k in params or k in ("encoder.centre_wrist", "encoder.centre_gelsight"):
                assert torch.equal(vge.model[k], vg.model[k]), f"{folder}: {k} moved"
        readout = vge.model["prior.readouts.evetac.weight"]  # starts at zero (warm.py)
        assert readout.abs().max() > 0, f"{folder}: Evetac's branch did not train"


def test_fresh_reset_summaries_add_up_and_share_no_reset_with_the_table() -> None:
    """The 200-reset re-evaluations (<folder>/fresh950/<variant>.json) are of that folder's
    committed checkpoints, add up, and draw none of the table's resets."""
    files = sorted(EVIDENCE.glob("*/fresh950/*.json"))
    assert {f"{f.parent.parent.name}/{f.stem}" for f in files} >= {
        "key_insertion-rigid1600/V",
        "key_insertion-rigid1600/V+G+E",
    }
    for f in files:
        folder = f.parent.parent
        js = json.loads(f.read_text())
        assert js["run"].endswith(f"{folder.name}/{f.stem}")
        rollouts = js["rollouts"]
        assert len(rollouts) == js["episodes"] == 200
        assert sum(bool(r["success"]) for r in rollouts) == js["successes"]
        table = json.loads((folder / f.stem / "eval_sim.json").read_text())["rollouts"]
        assert not {r["seed"] for r in rollouts} & {r["seed"] for r in table}


def _sweep(name: str) -> list[tuple[Path, dict[str, Any], str]]:
    """The summaries of a sweep folder (<name>/<folder>__<variant>__<setting>.json), each
    checked to rerun a committed checkpoint on the very resets of its fresh950 summary and to
    add up; with its JSON and its setting (the name's last part)."""
    files = sorted((EVIDENCE / name).glob("*__*__*.json"))
    assert len(files) >= 4, name
    out = []
    for f in files:
        folder, variant, setting = f.stem.split("__")
        js = json.loads(f.read_text())
        assert js["run"].endswith(f"{folder}/{variant}"), f.name
        rollouts = js["rollouts"]
        assert len(rollouts) == js["episodes"] == 200
        assert sum(bool(r["success"]) for r in rollouts) == js["successes"]
        base = json.loads((EVIDENCE / folder / "fresh950" / f"{variant}.json").read_text())
        assert [r["seed"] for r in rollouts] == [r["seed"] for r in base["rollouts"]], f.name
        out.append((f, js, setting))
    return out


def test_noise_scale_summaries_are_of_committed_runs_on_the_fresh_resets() -> None:
    """The start-noise sweep (key_insertion-noise-scale/<folder>__<variant>__x<S>.json) reruns
    committed checkpoints on the very resets of their scale-1 summary (fresh950), at the scale
    its name gives and its file records."""
    for f, js, scale in _sweep("key_insertion-noise-scale"):
        assert js["noise_scale"] == float(scale.removeprefix("x")), f.name


def test_n_act_summaries_are_of_committed_runs_on_the_fresh_resets() -> None:
    """The replanning sweep (key_insertion-n-act/<folder>__<variant>__n<N>.json) reruns
    committed checkpoints on the very resets of their n_act = 2 summary (fresh950), with the
    n_act its name gives and its file records, and within the paper's 1-3."""
    for f, js, n in _sweep("key_insertion-n-act"):
        assert js["n_act"] == int(n.removeprefix("n")) in (1, 3), f.name
        assert (js["flow_steps"], js["noise_scale"], js["seed"]) == (10, 1.0, 950_000), f.name


def test_the_committed_vision_only_policy_is_blind_to_the_grasp_at_the_reset(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The reset-window probe of ANALYSIS.md (key_insertion-rigid1600), on 20 new demos: at the
    reset the wrist tokens of the committed V do not determine the in-hand yaw (R² < 0.2),
    while the GelSight tokens of the committed V+G do (R² > 0.6). Later windows of an expert
    demo would show the expert's correction for the grasp to the camera instead."""
    from mitas_data.evaluation.probe import probe_run
    from mitas_data.sim import record_sim

    monkeypatch.setenv("MITAS_CACHE_DIR", str(tmp_path / "cache"))
    eps = tmp_path / "eps"
    record_sim(eps, task="key_insertion", episodes=20, seed=6_000_000, expert_push_mm=2.0)
    folder = EVIDENCE / "key_insertion-rigid1600"
    blind = probe_run(folder / "V", [eps], windows_per_episode=1)
    seeing = probe_run(folder / "V+G", [eps], windows_per_episode=1)
    assert (blind.episodes, blind.windows) == (20, 20)
    assert blind.scores["wrist"]["tokens"]["in_hand_yaw_deg"].r2 < 0.2
    assert seeing.scores["gelsight"]["tokens"]["in_hand_yaw_deg"].r2 > 0.6
