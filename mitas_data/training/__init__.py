"""Training: the paper's recipe as library functions (``mitas train`` wraps :func:`.loop.train`).

* :mod:`.config` — :class:`~.config.TrainConfig` (every option, the keys of ``--config``) and
  the architecture it trains.
* :mod:`.loop` — :func:`~.loop.train`: run folder, optimiser, steps, validation, checkpoints.
* :mod:`.objective` — the loss of one step's shard (per-sample draws, DDP scaling).
* :mod:`.sampling` — stateless batch order and per-step generators.
* :mod:`.checkpoint` — safetensors + JSON checkpoints (never pickle).
* :mod:`.distributed` — ranks under ``torchrun``, the DDP wrapper.

Inference (:mod:`mitas_data.evaluation`) reads ``config`` and ``checkpoint`` only, never the loop.
"""
