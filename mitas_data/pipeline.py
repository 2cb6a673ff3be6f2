"""The main job on the simulated rig, end to end: what ``mitas demo`` (and ``make demo``) runs.

Steps so far: record expert episodes in the simulated rig for each task, validate every file,
summarise them. Later steps (train, eval, viz, attention report) extend the same function.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .episode.summary import EpisodeSummary, summarize_episode
from .episode.validate import Problem, validate_episode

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

    @property
    def valid(self) -> bool:
        return not any(self.problems.values())


def run_demo(
    out: str | Path,
    *,
    tasks: Sequence[str] | None = None,
    episodes: int = 3,
    seed: int = 0,
    overwrite: bool = True,
    progress: Progress | None = None,
) -> DemoResult:
    """Record ``episodes`` sim episodes per task into ``out/episodes/<task>/``, validate and
    summarise them. Deterministic for ``seed``."""
    from .sim import TASKS, record_sim

    out = Path(out)
    names = list(tasks) if tasks else list(TASKS)
    files: list[Path] = []
    success: dict[str, tuple[int, int]] = {}
    total = episodes * len(names)
    done = 0
    for k, task in enumerate(names):

        def tick(*_: object, _base: int = done) -> None:
            nonlocal done
            done += 1
            if progress:
                progress("record", done, total)

        results = record_sim(
            out / "episodes" / task,
            task=task,
            episodes=episodes,
            seed=seed + 1000 * k,
            overwrite=overwrite,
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
    return DemoResult(out, files, problems, summaries, success)
