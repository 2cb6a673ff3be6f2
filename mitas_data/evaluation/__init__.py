"""Evaluation: trained runs loaded for inference, offline metrics, closed-loop rollouts and
attention traces. Nothing here imports the training loop.

* :mod:`.runs` — :func:`~.runs.load_run`: a checkpoint made ready to act.
* :mod:`.offline` — action errors on held-out episodes (``mitas eval RUN --data``).
* :mod:`.closed_loop` — :class:`~.closed_loop.PolicyActor`, the one closed-loop evaluator,
  and its simulated-rig driver (``mitas eval RUN --sim``).
* :mod:`.rig` — the same actor as a rig's teleop (``mitas eval RUN --rig FILE.toml``).
* :mod:`.attention` — cross-attention per modality over an episode (numpy reductions and the
  replay); :mod:`mitas_data.viz.report` renders it.
"""
