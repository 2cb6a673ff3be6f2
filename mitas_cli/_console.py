"""Shared rich consoles and the progress display of every long command.

On a terminal, progress is a rich bar on stderr. Off a terminal (output to a file, a pipe, CI),
rich would print the bar only at the end, so a slow run could not be told from a hung one:
there, :class:`LogProgress` writes one plain line per task instead, at most every
``MITAS_PROGRESS_S`` seconds (default 15) and when a task completes — stage, done/total, rate,
ETA and the task's fields. ``mitas --quiet`` silences progress either way.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

console = Console()
err_console = Console(stderr=True, soft_wrap=True)

#: Set by ``mitas --quiet``: no progress output at all.
QUIET = False
DEFAULT_INTERVAL_S = 15.0


def _duration(seconds: float) -> str:
    s = round(seconds)
    if s >= 3600:
        return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"
    return f"{s // 60}:{s % 60:02d}"


class LogProgress(Progress):
    """A rich ``Progress`` that, off a terminal, prints plain periodic lines instead of a bar.

    Used exactly like ``Progress``. ``interval_s`` is the least time between two lines of a task
    (a task's completion is always printed); ``quiet`` prints nothing.
    """

    def __init__(
        self,
        *columns: str | ProgressColumn,
        console: Console | None = None,
        interval_s: float | None = None,
        quiet: bool | None = None,
        **kwargs: Any,
    ) -> None:
        console = console or err_console
        self.quiet = QUIET if quiet is None else quiet
        self.plain = not console.is_terminal
        if interval_s is None:
            interval_s = float(os.environ.get("MITAS_PROGRESS_S", DEFAULT_INTERVAL_S))
        self.interval_s = interval_s
        self._last_line: dict[TaskID, float] = {}
        self._done_printed: set[TaskID] = set()
        disable = self.quiet or self.plain or bool(kwargs.pop("disable", False))
        super().__init__(*columns, console=console, disable=disable, **kwargs)

    def add_task(self, description: str, *args: Any, **kwargs: Any) -> TaskID:
        task_id = super().add_task(description, *args, **kwargs)
        self._last_line[task_id] = time.monotonic()
        return task_id

    def update(self, task_id: TaskID, *args: Any, **kwargs: Any) -> None:
        super().update(task_id, *args, **kwargs)
        self._maybe_line(task_id)

    def advance(self, task_id: TaskID, advance: float = 1) -> None:
        super().advance(task_id, advance)
        self._maybe_line(task_id)

    def line(self, task_id: TaskID) -> str:
        """The plain line of one task: ``stage: done/total (pct), rate/s, elapsed, ETA, fields``."""
        with self._lock:
            task = self._tasks[task_id]
            done, total = task.completed, task.total
            parts = [f"{task.description}: {done:g}" + (f"/{total:g}" if total else "")]
            if total:
                parts[0] += f" ({100 * done / total:.0f}%)"
            speed = task.finished_speed or task.speed
            if speed:
                parts.append(f"{speed:.3g}/s")
            parts.append(f"elapsed {_duration(task.elapsed or 0.0)}")
            if total and speed and done < total:
                parts.append(f"ETA {_duration((total - done) / speed)}")
            for key, value in task.fields.items():
                text = f"{value:.4g}" if isinstance(value, float) else str(value)
                parts.append(f"{key} {text}")
        return ", ".join(parts)

    def _maybe_line(self, task_id: TaskID) -> None:
        if self.quiet or not self.plain or task_id in self._done_printed:
            return
        task = self._tasks[task_id]
        now = time.monotonic()
        finished = task.total is not None and task.completed >= task.total
        if finished or now - self._last_line.get(task_id, 0.0) >= self.interval_s:
            self._last_line[task_id] = now
            if finished:
                self._done_printed.add(task_id)
            self.console.print(self.line(task_id), markup=False, highlight=False, soft_wrap=True)


@contextmanager
def progress_bar() -> Iterator[LogProgress]:
    """The progress display of one command, on stderr (``--json`` output on stdout stays clean)."""
    with LogProgress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=False,
    ) as progress:
        yield progress
