"""``mitas record --policy RUN``: policy rollouts labelled by the privileged expert (DAgger)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mitas_cli.main import main
from mitas_data.episode import EpisodeReader

ROOT = Path(__file__).resolve().parents[2]
RUN = ROOT / "docs" / "evidence" / "key_insertion-prior" / "V"  # a committed V checkpoint


def test_record_policy_writes_expert_labelled_rollouts(tmp_path: Path) -> None:
    out = tmp_path / "dagger"
    args = ["record", "--policy", str(RUN), "--out", str(out), "--seed", "31", "--threads", "1"]
    assert main(args) == 0
    (path,) = sorted(out.glob("*.mcap"))
    with EpisodeReader(path) as ep:
        info, poses, acts = ep.info, ep.read_poses(), ep.read_actions()
    assert info.operator == "policy:V+expert-labels"
    assert info.extra["action_labels"] == "expert" and info.extra["run"] == str(RUN)
    # the motion is the policy's: the labels (the expert's) differ from it in free space
    moved = np.diff(poses.position[:, 2])[:10]
    assert np.abs(moved - acts.delta[:10, 2]).max() > 1e-4
    assert main(["validate", str(path)]) == 0
    assert main(args) == 2  # the rollout exists: refused without --overwrite
