"""Training checkpoints: safetensors for tensors, JSON for everything else. Never pickle.

A run folder holds::

    RUN/config.json                      the resolved training configuration
    RUN/checkpoints/step_00001000/       one checkpoint:
        model.safetensors                  model weights (the whole model: a co-trained one keeps
                                           its Evetac branch), float32, contiguous, on the CPU
        optimizer.safetensors              the optimiser's tensor state: Adam's ``exp_avg``,
                                           ``exp_avg_sq`` and ``step`` per parameter, as
                                           ``state.<param id>.<key>``
        meta.json                          JSON: ``format`` ("mitas-checkpoint"),
                                           ``format_version``, ``step``; ``train_config`` and
                                           ``model_config`` (resolved); ``sensors`` (deployed);
                                           ``stats`` (normalisation of the training split);
                                           ``data`` (training episode paths and the content
                                           fingerprint ``--resume`` checks); ``windows`` (window
                                           parameters, counts, shapes); ``optimizer`` (param
                                           groups and non-tensor state); ``loss``, ``val_loss``
    RUN/checkpoints/LATEST               name of the newest complete checkpoint

An *inference copy* (:func:`copy_for_inference`, e.g. the committed evidence checkpoints) keeps
only ``model.safetensors`` and ``meta.json`` of the newest checkpoint, with the training episode
paths reduced to file names; it loads for evaluation (``weights_only``) but cannot be resumed.

No random-number-generator state is saved: every draw of a run is a pure function of its seed
and step (:mod:`mitas_data.training.sampling`), so a resumed run continues exactly without one.

A checkpoint folder is written under a temporary name, fsynced and renamed; ``LATEST`` is then
replaced atomically. A kill at any moment therefore leaves the previous checkpoint intact and
``LATEST`` pointing at a complete one.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from mitas_data.errors import CheckpointError, UsageError

FORMAT = "mitas-checkpoint"
FORMAT_VERSION = 1
LATEST = "LATEST"


@dataclass(frozen=True, slots=True)
class Checkpoint:
    """A loaded checkpoint: tensors and metadata (nothing is applied until asked)."""

    path: Path
    meta: dict[str, Any]
    model: dict[str, torch.Tensor]
    optimizer: dict[str, torch.Tensor]

    @property
    def step(self) -> int:
        return int(self.meta["step"])


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2, sort_keys=True)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def save_checkpoint(
    run: Path,
    *,
    step: int,
    model: Mapping[str, torch.Tensor],
    optimizer: Mapping[str, torch.Tensor],
    meta: Mapping[str, Any],
    keep: int = 3,
) -> Path:
    """Write checkpoint ``step`` atomically and point ``LATEST`` at it; keep the newest ``keep``."""
    root = run / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    name = f"step_{step:08d}"
    final = root / name
    tmp = root / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    tensors = {k: v.detach().contiguous().cpu() for k, v in model.items()}
    save_file(tensors, str(tmp / "model.safetensors"))
    save_file(
        {k: v.contiguous().cpu() for k, v in optimizer.items()}, str(tmp / "optimizer.safetensors")
    )
    _write_json(
        tmp / "meta.json",
        {**meta, "format": FORMAT, "format_version": FORMAT_VERSION, "step": step},
    )
    for f in tmp.iterdir():
        with open(f, "rb") as fh:
            os.fsync(fh.fileno())
    _fsync_dir(tmp)
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    _fsync_dir(root)
    pointer = root / LATEST
    tmp_pointer = root / f".{LATEST}.tmp"
    tmp_pointer.write_text(name + "\n")
    os.replace(tmp_pointer, pointer)
    _fsync_dir(root)
    old = sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith("step_"))
    for p in old[:-keep] if keep > 0 else []:
        if p.name != name:
            shutil.rmtree(p, ignore_errors=True)
    return final


def latest_checkpoint(run: Path) -> Path | None:
    """The checkpoint ``LATEST`` names, or None when the run has none."""
    pointer = run / "checkpoints" / LATEST
    if not pointer.exists():
        return None
    path = run / "checkpoints" / pointer.read_text().strip()
    if not path.is_dir():
        raise CheckpointError("LATEST names a checkpoint that does not exist", path=path)
    return path


def load_checkpoint(path: Path, *, weights_only: bool = False) -> Checkpoint:
    """Load a checkpoint folder (or a run folder: its latest checkpoint).

    With ``weights_only`` the optimiser state is not read (it may be absent, as in an inference
    copy) and ``optimizer`` is empty. Raises ``CheckpointError`` for anything corrupt or foreign.
    Never unpickles. A path that does not exist is a ``UsageError``.
    """
    path = Path(path)
    if not path.exists():
        raise UsageError("no such run or checkpoint folder", path=path)
    if (path / "checkpoints").is_dir():
        found = latest_checkpoint(path)
        if found is None:
            raise CheckpointError("run has no checkpoint yet", path=path)
        path = found
    meta_path = path / "meta.json"
    try:
        meta = json.loads(meta_path.read_text())
    except FileNotFoundError as err:
        raise CheckpointError("not a mitas checkpoint (no meta.json)", path=path) from err
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"corrupt meta.json: {err}", path=meta_path) from err
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError("not a mitas checkpoint (foreign meta.json)", path=meta_path)
    if int(meta.get("format_version", 0)) > FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint format {meta.get('format_version')} is newer than this mitas reads",
            path=meta_path,
        )
    tensors: list[dict[str, torch.Tensor]] = []
    names = ["model.safetensors"] + ([] if weights_only else ["optimizer.safetensors"])
    for name in names:
        try:
            tensors.append(load_file(str(path / name)))
        except FileNotFoundError as err:
            raise CheckpointError(f"checkpoint lacks {name}", path=path) from err
        except (SafetensorError, OSError, ValueError) as err:
            raise CheckpointError(f"corrupt {name}: {err}", path=path / name) from err
    optimizer = tensors[1] if len(tensors) > 1 else {}
    return Checkpoint(path=path, meta=meta, model=tensors[0], optimizer=optimizer)


def copy_for_inference(run: Path, dest: Path, *, extra: tuple[str, ...] = ()) -> Path:
    """Copy ``run``'s newest checkpoint into ``dest`` as an inference run folder: model weights,
    ``meta.json`` (training episode paths reduced to file names), the run's ``config.json`` and
    the files named in ``extra`` (e.g. ``metrics.jsonl``). ``dest`` must not exist. Returns the
    checkpoint folder written."""
    src = latest_checkpoint(run)
    if src is None:
        raise CheckpointError("run has no checkpoint yet", path=run)
    if dest.exists():
        raise CheckpointError("destination exists", path=dest, hint="remove it first")
    meta = json.loads((src / "meta.json").read_text())
    data = meta.get("data")
    if isinstance(data, dict) and isinstance(data.get("episodes"), list):
        data["episodes"] = [Path(str(p)).name for p in data["episodes"]]
    tmp = dest.with_name(f".{dest.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    ck = tmp / "checkpoints" / src.name
    ck.mkdir(parents=True)
    shutil.copyfile(src / "model.safetensors", ck / "model.safetensors")
    _write_json(ck / "meta.json", meta)
    (tmp / "checkpoints" / LATEST).write_text(src.name + "\n")
    for name in ("config.json", *extra):
        if (run / name).exists():
            shutil.copyfile(run / name, tmp / name)
    os.replace(tmp, dest)
    return dest / "checkpoints" / src.name


# --- optimiser and RNG state as tensors + JSON ------------------------------------------------


def optimizer_to_tensors(
    opt: torch.optim.Optimizer,
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Split an optimiser's state dict into tensors (for safetensors) and JSON scalars."""
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, Any] = {"param_groups": sd["param_groups"], "state": {}}
    for pid, state in sd["state"].items():
        for key, value in state.items():
            if isinstance(value, torch.Tensor):
                tensors[f"state.{pid}.{key}"] = value
            else:
                scalars["state"].setdefault(str(pid), {})[key] = value
    return tensors, scalars


def optimizer_from_tensors(
    opt: torch.optim.Optimizer, tensors: Mapping[str, torch.Tensor], scalars: Mapping[str, Any]
) -> None:
    """Inverse of :func:`optimizer_to_tensors`; loads into ``opt``."""
    state: dict[int, dict[str, Any]] = {}
    for name, value in tensors.items():
        if not name.startswith("state."):
            continue
        _, pid, key = name.split(".", 2)
        state.setdefault(int(pid), {})[key] = value
    for pid, extra in scalars.get("state", {}).items():
        state.setdefault(int(pid), {}).update(extra)
    try:
        opt.load_state_dict({"state": state, "param_groups": scalars["param_groups"]})
    except (KeyError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"optimiser state does not fit this model: {err}") from err
