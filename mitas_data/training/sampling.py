"""Deterministic, stateless randomness for training: the batch of step ``s`` depends only on
(seed, s, dataset size), so a resumed run sees exactly the batches the uninterrupted run would,
and each DDP rank can take its own shard of the same global batch; :func:`step_generator` gives
the torch generator of any (seed, step, salt), used for every other draw (noise, co-training
split, evaluation noise).

Windows are shuffled once per epoch (a fresh permutation of all windows, seeded by
``(seed, epoch)``); the global batch of step ``s`` is the slice ``[s·B, (s+1)·B)`` of the
concatenated epoch permutations. With a ``pool`` (:func:`start_pool`) an epoch is a permutation
of the pool, in which some windows appear several times: those are drawn as often.
"""

from __future__ import annotations

from collections.abc import Iterator
from functools import lru_cache

import numpy as np
import torch
from numpy.typing import NDArray

from mitas_data.errors import ConfigError


def step_generator(seed: int, step: int, salt: int = 0) -> torch.Generator:
    """The torch generator (CPU) of one step: a pure function of (seed, step, salt)."""
    mixed = np.random.SeedSequence([seed, step, salt]).generate_state(2, np.uint32)
    return torch.Generator().manual_seed(int(mixed[0]) << 32 | int(mixed[1]))


@lru_cache(maxsize=4)
def _epoch_permutation(seed: int, epoch: int, n: int) -> NDArray[np.int64]:
    return np.random.default_rng([seed, epoch]).permutation(n).astype(np.int64)


def start_pool(
    episode_lengths: NDArray[np.int64] | list[int], *, start_steps: int, repeat: int
) -> NDArray[np.int64] | None:
    """Window indices in which the first ``start_steps`` windows of every episode (windows are
    numbered episode after episode, one per control step) appear ``repeat`` times and every
    other window once; None when that is every window once."""
    lengths = np.asarray(episode_lengths, np.int64)
    if start_steps < 1 or repeat <= 1:
        return None
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    starts = np.concatenate(
        [o + np.arange(min(start_steps, n)) for o, n in zip(offsets, lengths, strict=True)]
    ).astype(np.int64)
    return np.concatenate(
        [np.arange(int(lengths.sum()), dtype=np.int64), np.tile(starts, repeat - 1)]
    )


def global_batch(
    step: int, *, n: int, batch_size: int, seed: int, pool: NDArray[np.int64] | None = None
) -> NDArray[np.int64]:
    """Indices (batch_size,) of the windows of training step ``step`` (from ``pool`` when
    given: its permutations instead of those of ``range(n)``)."""
    if pool is not None:
        return pool[global_batch(step, n=len(pool), batch_size=batch_size, seed=seed)]
    if n < 1 or batch_size < 1:
        raise ConfigError(f"need windows and a batch size >= 1 (n={n}, batch={batch_size})")
    start = step * batch_size
    out = np.empty(batch_size, np.int64)
    filled = 0
    while filled < batch_size:
        epoch, offset = divmod(start + filled, n)
        take = min(batch_size - filled, n - offset)
        out[filled : filled + take] = _epoch_permutation(seed, epoch, n)[offset : offset + take]
        filled += take
    return out


def rank_shard(indices: NDArray[np.int64], *, rank: int, world: int) -> NDArray[np.int64]:
    """This rank's contiguous shard of a global batch (global batch divisible by ``world``)."""
    if len(indices) % world:
        raise ConfigError(
            f"batch size {len(indices)} is not divisible by {world} processes", field="batch_size"
        )
    per = len(indices) // world
    return indices[rank * per : (rank + 1) * per]


class StepBatchSampler:
    """A ``batch_sampler`` for ``DataLoader``: yields this rank's indices for steps
    ``start, start + 1, ..., steps - 1``."""

    def __init__(
        self,
        *,
        n: int,
        batch_size: int,
        seed: int,
        start: int,
        steps: int,
        rank: int = 0,
        world: int = 1,
        pool: NDArray[np.int64] | None = None,
    ) -> None:
        self.n, self.batch_size, self.seed = n, batch_size, seed
        self.start, self.steps, self.rank, self.world = start, steps, rank, world
        self.pool = pool

    def __len__(self) -> int:
        return max(0, self.steps - self.start)

    def __iter__(self) -> Iterator[list[int]]:
        for step in range(self.start, self.steps):
            idx = global_batch(
                step, n=self.n, batch_size=self.batch_size, seed=self.seed, pool=self.pool
            )
            yield rank_shard(idx, rank=self.rank, world=self.world).tolist()
