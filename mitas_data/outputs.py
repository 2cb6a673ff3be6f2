"""The one output policy of every command that writes files.

* An existing target is refused unless the caller passes ``overwrite`` (``--overwrite``):
  :func:`refuse_existing` raises one :class:`~mitas_data.errors.OutputExistsError` (a usage
  error, exit code 2) naming it.
* A file is written under a temporary name beside its target and renamed into place only when
  complete (:func:`atomic_output`), so a failure or an interrupt never leaves a file that looks
  finished, and an earlier file survives until its replacement is whole.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from mitas_data.errors import OutputExistsError


def refuse_existing(targets: Iterable[Path], *, overwrite: bool) -> None:
    """Raise ``OutputExistsError`` for the first of ``targets`` that exists, unless ``overwrite``.

    A folder counts as existing when it holds anything."""
    if overwrite:
        return
    for target in targets:
        target = Path(target)
        if target.is_dir() and not any(target.iterdir()):
            continue
        if target.exists():
            raise OutputExistsError(
                "exists; nothing was written", path=target, hint="pass --overwrite to replace it"
            )


def temporary_name(target: Path) -> Path:
    """The name a file is written under before it is renamed to ``target`` (hidden, same
    folder, same suffix: ``.out.partial-PID.rrd`` for ``out.rrd``)."""
    return target.with_name(f".{target.stem}.partial-{os.getpid()}{target.suffix}")


@contextmanager
def atomic_output(target: Path) -> Iterator[Path]:
    """Yield a temporary path to write ``target`` to; rename it into place when the block ends
    without an error, delete it otherwise."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_name(target)
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, target)
