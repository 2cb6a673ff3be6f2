"""Warm starts (``TrainConfig.init_from``): a new run that begins from another run's weights.

The typical use is a larger sensor set started from a smaller one, e.g. V+G+E from a trained
V+G: the wrist and GelSight stems, their embeddings, the DiT head and the mean prior's readouts
are copied; Evetac's stem and embedding keep their fresh initialisation. Only weights
move: the optimiser state, the learning-rate schedule and the step count start afresh, and the
new run computes its own normalisation statistics (the same as the source's when both train on
the same episodes with the same seed and validation share).

A fresh branch starts silent: its mean-prior readout (``prior.readouts.<sensor>``,
``mitas_data/model/prior.py``) is zeroed, so the warm-started model computes the chunk the source
computed, and the readout learns from there (its gradient does not depend on its own weights).
Measured on ``docs/evidence/key_insertion-rigid1600-seed1/V+G`` and 30 held-out episodes (5
batches of 32 windows, the same flow noise): V+G loss 0.3794, V+G+E warm-started with the
readout as initialised 0.5428, zeroed 0.3795. Evetac's tokens in the head's cross-attention
change it by less than that 1e-4: the jump was the readout's random chunk.

Stem centres (``ModelConfig.centre_stems``) are copied with the stems and move on at the
running-mean pace; only a fresh stem's centre is set to its first batch's mean
(``MitasEncoder.restart_centres``). Until 2026-12-24 the count of centre updates was not copied,
so the first step set *every* centre to its batch's mean, the copied ones too, and took away the
offset the copied stems had been trained with (``mitas_data/model/encoder.py``): measured on
the V+G+E warm starts from ``docs/evidence/key_insertion-rigid1600-seed1/V+G``, the training
loss went from 0.348 at step 1 to 1.02 and 1.46 at steps 2 and 3, at a learning rate of 1e-6.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch
from torch import nn

from mitas_data.errors import CheckpointError
from mitas_data.model.encoder import MitasEncoder
from mitas_data.training.checkpoint import Checkpoint, load_checkpoint

#: fresh parameters under this prefix start at zero in a warm start: the mean prior's readouts
SILENT_PREFIX = "prior.readouts."


def load_source(source: Path, *, model_kind: str) -> Checkpoint:
    """The newest weights of ``source`` (a run or checkpoint folder), checked to be of the
    architecture ``model_kind`` (e.g. ``mitas``). Raises ``CheckpointError`` for another
    architecture or a corrupt checkpoint; a missing folder is a ``UsageError``."""
    src = load_checkpoint(Path(source), weights_only=True)
    kind = src.meta.get("model_config", {}).get("model")
    if kind != model_kind:
        raise CheckpointError(
            f"warm start from a {kind!r} checkpoint into a {model_kind!r} model", path=src.path
        )
    return src


def warm_start(model: nn.Module, src: Checkpoint) -> dict[str, Any]:
    """Copy into ``model`` every tensor of ``src`` (:func:`load_source`) whose name and shape it
    shares, and return what was done: the source's ``path``, ``step`` and ``weights`` (sha256 of
    its ``model.safetensors``), and the names ``copied``, ``fresh`` (this model's, not in the
    source) and ``mismatched`` (same name, another shape). Fresh mean-prior readouts are
    zeroed and fresh stem centres restarted (above). Raises ``CheckpointError`` when the two
    share no tensor."""
    own = model.state_dict()
    shared = [k for k in src.model if k in own]
    copied = sorted(k for k in shared if src.model[k].shape == own[k].shape)
    if not copied:
        raise CheckpointError("no weights of this model's names and shapes", path=src.path)
    model.load_state_dict({k: src.model[k] for k in copied}, strict=False)
    uncopied = set(own) - set(copied)  # fresh and mismatched: as initialised
    encoder = getattr(model, "encoder", None)
    if isinstance(encoder, MitasEncoder):
        encoder.restart_centres(_centred(encoder, uncopied))
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name in uncopied and name.startswith(SILENT_PREFIX):
                p.zero_()
    digest = hashlib.sha256((src.path / "model.safetensors").read_bytes()).hexdigest()
    return {
        "path": str(src.path),
        "step": src.step,
        "weights": digest,
        "copied": copied,
        "fresh": sorted(set(own) - set(src.model)),
        "mismatched": sorted(set(shared) - set(copied)),
    }


def _centred(encoder: MitasEncoder, names: Iterable[str]) -> list[str]:
    """The sensors of ``encoder`` whose stem-centre buffer is among the state ``names``."""
    chosen = set(names)
    return [s for s in encoder.sensors if f"encoder.centre_{s}" in chosen]


def freeze(model: nn.Module, names: list[str]) -> int:
    """Stop training the parameters of ``model`` named in ``names`` (a :func:`warm_start`'s
    ``copied``) and hold the stem centres among them; returns how many parameters were
    frozen."""
    chosen = set(names)
    encoder = getattr(model, "encoder", None)
    if isinstance(encoder, MitasEncoder):
        encoder.hold_centres(_centred(encoder, chosen))
    frozen = 0
    for name, p in model.named_parameters():
        if name in chosen:
            p.requires_grad_(False)
            frozen += 1
    return frozen
