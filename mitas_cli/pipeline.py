"""The main job on the simulated rig, end to end: what ``mitas demo`` (and ``make demo``) runs.

Steps: record expert episodes in the simulated rig for each task → validate every file →
summarise them → train a policy (the ``tiny`` preset unless told otherwise) → offline metrics on
the held-out episodes → closed-loop rollouts in the simulated rig for each task → a Rerun
recording of one episode per task → an attention report of the policy over a held-out episode.
Every step writes under ``out``; :class:`DemoResult` says where.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mitas_data.episode.summary import EpisodeSummary, summarize_episode
from mitas_data.episode.validate import Problem, validate_episode

#: Training options of the demo (the same as ``examples/train_tiny.toml``): the paper's recipe
#: needs ~100k steps; a few hundred CPU steps need larger learning rates and a smaller batch.
DEMO_TRAIN_OPTIONS: dict[str, Any] = {
    "model": "mitas",
    "preset": "tiny",
    "sensors": "V+G+E",
    "batch_size": 32,
    "lr_policy": 1e-3,
    "lr_encoder": 3e-4,
    "warmup_steps": 20,
    "val_every": 100,
    "checkpoint_every": 200,
    "val_fraction": 0.2,
}

#: progress(step, done, total): called as each unit of work of a step finishes.
Progress = Callable[[str, int, int], None]


@dataclass(frozen=True, slots=True)
class DemoResult:
    """Where everything the demo made lies, and what it found."""

    out: Path
    episodes: list[Path]
    problems: dict[Path, list[Problem]]
    summaries: list[EpisodeSummary]
    expert_success: dict[str, tuple[int, int]] = field(default_factory=dict)
    run: Path | None = None
    train: Any = None  # mitas_data.training.loop.TrainResult
    offline: Any = None  # mitas_data.evaluation.offline.OfflineMetrics
    offline_path: Path | None = None
    closed_loop: dict[str, Any] = field(default_factory=dict)  # task -> SimEvaluation
    recording: Path | None = None  # Rerun .rrd of the first episode of each task
    attention: Any = None  # mitas_data.viz.report.ReportFiles

    @property
    def valid(self) -> bool:
        return not any(self.problems.values())


def run_demo(
    out: str | Path,
    *,
    tasks: Sequence[str] | None = None,
    episodes: int = 3,
    seed: int = 0,
    overwrite: bool = False,
    train_steps: int = 0,
    train_options: dict[str, Any] | None = None,
    rollouts: int = 0,
    progress: Progress | None = None,
) -> DemoResult:
    """Record ``episodes`` sim episodes per task into ``out/episodes/<task>/``, validate and
    summarise them; with ``train_steps`` > 0 also train into ``out/run`` and evaluate offline;
    with ``rollouts`` > 0 evaluate closed loop per task. Deterministic for ``seed``. A folder
    ``out`` that holds anything is refused unless ``overwrite``."""
    from mitas_data.outputs import refuse_existing
    from mitas_data.sim import TASKS, record_sim

    out = Path(out)
    refuse_existing([out], overwrite=overwrite)
    names = list(tasks) if tasks else list(TASKS)
    files: list[Path] = []
    success: dict[str, tuple[int, int]] = {}
    total = episodes * len(names)
    done = 0
    for k, task in enumerate(names):

        def tick(*_: object) -> None:
            nonlocal done
            done += 1
            if progress:
                progress("record", done, total)

        results = record_sim(
            out / "episodes" / task,
            task=task,
            episodes=episodes,
            seed=seed + 1000 * k,
            overwrite=True,  # the folder is the demo's own (refused above unless overwrite)
            progress=tick,
        )
        files.extend(Path(r.path) for r in results)
        success[task] = (sum(1 for r in results if r.success), len(results))
    problems: dict[Path, list[Problem]] = {}
    for i, path in enumerate(files):
        problems[path] = validate_episode(path)
        if progress:
            progress("validate", i + 1, len(files))
    summaries = [summarize_episode(p) for p in files]
    result = DemoResult(out, files, problems, summaries, success)
    if train_steps <= 0 or not result.valid:
        return result
    return _train_and_evaluate(
        result, names, seed, train_steps, train_options or {}, rollouts, progress
    )


def _train_and_evaluate(
    result: DemoResult,
    tasks: list[str],
    seed: int,
    steps: int,
    options: dict[str, Any],
    rollouts: int,
    progress: Progress | None,
) -> DemoResult:
    from dataclasses import replace

    from mitas_data.data.dataset import find_episodes, split_episodes
    from mitas_data.evaluation.closed_loop import evaluate_sim
    from mitas_data.evaluation.offline import evaluate_offline
    from mitas_data.training.config import TrainConfig
    from mitas_data.training.loop import train

    data = result.out / "episodes"
    run = result.out / "run"
    cfg = TrainConfig.from_dict({"steps": steps, "seed": seed, **options})
    trained = train(
        [data],
        run,
        cfg,
        force=True,
        on_step=(lambda m: progress("train", m.step, m.steps)) if progress else None,
    )
    held_out = split_episodes(
        find_episodes([data]), split="val", val_fraction=cfg.val_fraction, seed=cfg.seed
    )
    offline_path = run / "eval_offline.json"
    offline = evaluate_offline(
        run,
        held_out,
        seed=seed,
        out=offline_path,
        progress=(lambda d, n: progress("eval offline", d, n)) if progress else None,
    )
    closed: dict[str, Any] = {}
    for task in tasks if rollouts > 0 else []:

        def on_rollout(d: int, n: int, _r: object, t: str = task) -> None:
            if progress:
                progress(f"rollouts {t}", d, n)

        closed[task] = evaluate_sim(
            run,
            task=task,
            episodes=rollouts,
            out=run / f"eval_sim_{task}",
            seed=seed + 7,
            overwrite=True,
            progress=on_rollout,
        )
    from mitas_data.viz import visualize
    from mitas_data.viz.report import attention_report

    firsts = [next(p for p in result.episodes if p.parent.name == t) for t in tasks]
    recording = result.out / "episodes.rrd"
    visualize(firsts, save=recording, spawn=False, overwrite=True)
    if progress:
        progress("viz", 1, 1)
    report = attention_report(
        run,
        held_out[0],
        result.out / "attention",
        overwrite=True,
        progress=(lambda d, n: progress("attention report", d, n)) if progress else None,
    )
    return replace(
        result,
        recording=recording,
        attention=report,
        run=run,
        train=trained,
        offline=offline,
        offline_path=offline_path,
        closed_loop=closed,
    )
