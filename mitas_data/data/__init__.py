"""Training data: episodes → the windows a model sees (the torch boundary).

* :mod:`.windows` — :class:`~.windows.WindowConfig` and the reference cut of windows from a file
  (numpy; no torch).
* :mod:`.cache` — the on-disk cache of decoded, resized frames and event counts per episode.
* :mod:`.stats` — normalisation statistics (:class:`~.stats.NormStats`), stored as JSON.
* :mod:`.dataset` — :class:`~.dataset.WindowDataset` (torch) and its whole-batch loader.
* :mod:`.live` — :class:`~.live.ObservationBuffer`: the same windows from live sensor samples.

Importing this package imports nothing heavy; ``dataset`` imports torch.
"""
