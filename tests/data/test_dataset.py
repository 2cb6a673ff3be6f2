"""WindowDataset: equality with the reference path, subsets, split, workers, cache, stats."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from mitas_data.data.dataset import WindowDataset, find_episodes, split_episodes, to_model_inputs
from mitas_data.data.stats import NormStats
from mitas_data.data.windows import WindowConfig, cut_windows, index_episode
from mitas_data.episode import EpisodeReader
from mitas_data.errors import MissingStreamError, StatsMismatchError, UsageError
from mitas_data.sensors import parse_sensors
from tests.data.test_windows import build_cache_in_child, write_episode


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("data")
    for i in range(4):
        write_episode(root / f"ep{i:02d}.mcap", duration_s=0.8 + 0.2 * i, seed=i, index=i)
    return root


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cache")


def test_items_equal_reference_path(data: Path, cache: Path):
    ds = WindowDataset(data, sensors="V+G+E", cache_dir=cache)
    assert ds.episodes == find_episodes(data)
    lo, hi = ds.stats.action.min, ds.stats.action.max
    sensors = parse_sensors("V+G+E")
    start = 0
    for e, path in enumerate(ds.episodes):
        with EpisodeReader(path) as r:
            idx = index_episode(r, ds.config, sensors)
            rows = np.array([0, 3, len(idx) - 1])
            ref = cut_windows(r, idx, ds.config, sensors, rows, action_min=lo, action_max=hi)
        for k, row in enumerate(rows):
            item = ds[start + int(row)]
            assert item["episode"] == e and item["time_ns"] == int(ref["time_ns"][k])
            for key in ("wrist", "gelsight", "evetac", "action", "action_mask"):
                np.testing.assert_array_equal(item[key].numpy(), ref[key][k], err_msg=key)
        start += len(idx)
    assert len(ds) == start
    shapes = ds.config.shapes(sensors)
    item = ds[0]
    assert {k: tuple(item[k].shape) for k in shapes} == shapes
    assert item["wrist"].dtype == torch.float32 and item["action_mask"].dtype == torch.bool


@pytest.mark.parametrize("subset", ["V", "V+G", "V+E", "V+G+E"])
def test_sensor_subsets(data: Path, cache: Path, subset: str):
    ds = WindowDataset(data, sensors=subset, cache_dir=cache)
    want = {*parse_sensors(subset), "action", "action_mask", "episode", "time_ns"}
    assert set(ds[1]) == want


def test_split_by_episode_is_deterministic(data: Path, cache: Path):
    files = [Path(f"e{i}") for i in range(10)]
    a = split_episodes(files, split="val", val_fraction=0.2, seed=3)
    assert a == split_episodes(files, split="val", val_fraction=0.2, seed=3) and len(a) == 2
    train = split_episodes(files, split="train", val_fraction=0.2, seed=3)
    assert set(a).isdisjoint(train) and set(a) | set(train) == set(files)
    assert any(split_episodes(files, split="val", val_fraction=0.2, seed=s) != a for s in range(5))
    tr = WindowDataset(data, sensors="V", split="train", val_fraction=0.25, seed=1, cache_dir=cache)
    va = WindowDataset(data, sensors="V", split="val", val_fraction=0.25, seed=1, cache_dir=cache)
    assert len(va.episodes) == 1 and len(tr.episodes) == 3
    assert set(tr.episodes).isdisjoint(va.episodes)
    assert len(tr) + len(va) == len(WindowDataset(data, sensors="V", cache_dir=cache))
    np.testing.assert_array_equal(tr.stats.action.min, va.stats.action.min)  # one file for both


def test_dataloader_workers_match_single_process(data: Path, cache: Path):
    ds = WindowDataset(data, sensors="V+G+E", cache_dir=cache)
    kw = dict(batch_size=5, shuffle=False)
    single = list(torch.utils.data.DataLoader(ds, num_workers=0, **kw))
    multi = list(torch.utils.data.DataLoader(ds, num_workers=2, **kw))
    fast = list(ds.loader(batch_size=5, shuffle=False, num_workers=2))
    shuffled = [list(ds.loader(batch_size=5, seed=7, num_workers=w)) for w in (0, 2)]
    assert len(single) == len(multi) == len(fast)
    for a, b, c in zip(single, multi, fast, strict=True):
        for k in a:
            assert torch.equal(a[k], b[k]) and torch.equal(a[k], c[k]), k
    for a, b in zip(*shuffled, strict=True):
        assert torch.equal(a["time_ns"], b["time_ns"]) and torch.equal(a["evetac"], b["evetac"])
    order = torch.cat([b["time_ns"] for b in shuffled[0]])
    assert sorted(order.tolist()) == sorted(torch.cat([b["time_ns"] for b in single]).tolist())


@pytest.mark.parametrize("source", ["events", "frames"])
def test_compact_batches_convert_to_the_same_inputs(data: Path, cache: Path, source: str):
    cfg = WindowConfig(evetac_source=source, n_obs=2)  # type: ignore[arg-type]
    ds = WindowDataset(data, sensors="V+G+E", config=cfg, cache_dir=cache)
    rows = [0, 5, len(ds) - 1]
    full = ds.batch(rows)
    small = ds.batch(rows, compact=True)
    assert small["wrist"].dtype == torch.uint8
    assert small["evetac"].dtype == (torch.int8 if source == "events" else torch.uint8)
    assert small["evetac"].nbytes * 4 == full["evetac"].nbytes
    conv = to_model_inputs(small, cfg)
    assert conv.keys() == full.keys()
    for k in full:
        assert torch.equal(conv[k], full[k]), k
    item = ds[rows[1]]
    for k in ("wrist", "gelsight", "evetac", "action", "action_mask"):
        assert torch.equal(item[k], full[k][1]), k
    (batch,) = list(ds.loader(batch_size=len(ds), shuffle=False, num_workers=0, compact=True))
    assert torch.equal(to_model_inputs(batch, cfg)["evetac"][rows], full["evetac"])


def test_cache_reused_then_invalidated(tmp_path: Path):
    root = tmp_path / "d"
    for i in range(2):
        write_episode(root / f"e{i}.mcap", seed=10 + i, index=i)
    cdir = tmp_path / "c"
    first = WindowDataset(root, cache_dir=cdir)
    assert len(first.cache_built) == 2 * 4  # episode meta, wrist, gelsight, events
    again = WindowDataset(root, cache_dir=cdir)
    assert again.cache_built == []
    assert torch.equal(again[7]["evetac"], first[7]["evetac"])
    # new content in one episode: only its entries are rebuilt
    write_episode(root / "e1.mcap", seed=99, index=1, overwrite=True)
    changed = WindowDataset(root, cache_dir=cdir)
    assert len(changed.cache_built) == 4
    # new parameters: only the arrays they shape are rebuilt
    small = WindowDataset(root, config=WindowConfig(wrist_hw=(64, 64)), cache_dir=cdir)
    assert len(small.cache_built) == 2 and all("wrist" in k for k in small.cache_built)
    assert tuple(small[0]["wrist"].shape) == (6, 64, 64)
    assert not [p for p in cdir.iterdir() if p.name.startswith(".tmp-")]


def test_cache_is_bounded(tmp_path: Path):
    root = tmp_path / "d"
    write_episode(root / "e0.mcap", seed=1)
    cdir = tmp_path / "c"
    WindowDataset(root, sensors="V", cache_dir=cdir)
    size = sum(f.stat().st_size for d in cdir.iterdir() for f in d.iterdir())
    # a second parameter set under a bound that fits only it: the old wrist entry goes
    small = WindowConfig(wrist_hw=(32, 32))
    WindowDataset(root, sensors="V", config=small, cache_dir=cdir, cache_max_bytes=size // 2)
    names = sorted(p.name.split("-")[0] for p in cdir.iterdir())
    assert names == ["ep", "img", "stats"]  # statistics (a few kB) are not trimmed
    assert "32x32" in next(p.name for p in cdir.iterdir() if p.name.startswith("img"))
    # entries in use are never removed; a bound they exceed is reported
    with pytest.warns(UserWarning, match="over its bound"):
        ds = WindowDataset(root, sensors="V", cache_dir=cdir, cache_max_bytes=1)
    assert ds[0]["wrist"].shape == (6, 128, 128)
    assert sorted(p.name.split("-")[0] for p in cdir.iterdir()) == ["ep", "img", "stats"]


def test_cache_trim_skips_entries_that_vanish_meanwhile(tmp_path: Path):
    """Another training's builder renames its temporary entry while this one lists the cache
    (a second run once died with FileNotFoundError on such an entry); a dangling link is an
    entry that the listing shows and that is gone when stat'ed."""
    root = tmp_path / "d"
    write_episode(root / "e0.mcap", seed=1)
    cdir = tmp_path / "c"
    WindowDataset(root, sensors="V", cache_dir=cdir)
    (cdir / ".tmp-ev-gone-123-abc").symlink_to(tmp_path / "renamed-meanwhile")
    (cdir / "img-gone").symlink_to(tmp_path / "trashed-meanwhile")
    ds = WindowDataset(root, sensors="V", cache_dir=cdir)
    assert len(ds) > 0


def test_two_concurrent_builders(tmp_path: Path):
    root = tmp_path / "d"
    for i in range(2):
        write_episode(root / f"e{i}.mcap", seed=20 + i, index=i)
    cdir = tmp_path / "c"
    ctx = mp.get_context("spawn")  # fresh interpreters, torch-free helper: no fork hazards
    with ctx.Pool(2) as pool:
        a, b = pool.map(build_cache_in_child, [(str(root), str(cdir), "V+G+E")] * 2)
    assert a == b and len(a) == 2 * 4
    assert not [p for p in cdir.iterdir() if p.name.startswith(".")]
    ds = WindowDataset(root, cache_dir=cdir)
    assert ds.cache_built == []  # everything the two builders left is reused as is
    ref = WindowDataset(root, cache_dir=tmp_path / "fresh")
    for i in (0, len(ds) - 1):
        assert torch.equal(ds[i]["evetac"], ref[i]["evetac"])
        assert torch.equal(ds[i]["wrist"], ref[i]["wrist"])


def test_stats_stored_in_the_cache_and_checked(data: Path, cache: Path, tmp_path: Path):
    before = sorted(p.name for p in data.iterdir())
    ds = WindowDataset(data, sensors="V+G+E", cache_dir=cache)
    assert sorted(p.name for p in data.iterdir()) == before  # nothing written into the data
    fingerprint = ds.stats.meta["fingerprint"]
    stored = NormStats.load(cache / "stats" / f"{fingerprint}.json")
    assert stored.to_dict() == ds.stats.to_dict() and stored.meta["episodes"] == 4
    np.testing.assert_array_equal(stored.action.max, ds.stats.action.max)
    acts = np.concatenate([index_episode(EpisodeReader(p), ds.config, ("wrist",)).actions
                           for p in ds.episodes])  # fmt: skip
    np.testing.assert_allclose(stored.action.min, acts.min(axis=0), rtol=1e-6)
    np.testing.assert_allclose(stored.action.std, acts.std(axis=0), rtol=1e-4)
    assert stored.images["wrist"].channels == 3 and stored.images["evetac"].channels == 1
    assert stored.images["gelsight"].min.min() >= 0 and stored.images["gelsight"].max.max() <= 1
    d = stored.to_dict()
    bad_key = {**d, "action": {k: v for k, v in d["action"].items() if k != "std"}}
    bad_shape = {**d, "images": {**d["images"], "wrist": {**d["images"]["wrist"], "mean": [0.5]}}}
    for bad in (bad_key, bad_shape, {**d, "extra": 1}):
        p = tmp_path / "bad.json"
        p.write_text(json.dumps(bad))
        with pytest.raises(StatsMismatchError):
            WindowDataset(data, sensors="V", cache_dir=cache, stats_path=p)
    vg = NormStats(
        action=stored.action, images={k: stored.images[k] for k in ("wrist", "gelsight")}
    )
    with pytest.raises(StatsMismatchError, match="evetac"):
        WindowDataset(data, sensors="V+G+E", cache_dir=cache, stats=vg)
    assert WindowDataset(data, sensors="V+G", cache_dir=cache, stats=vg).stats is vg


def test_stats_cover_the_training_split_only(data: Path, cache: Path):
    common = dict(sensors="V", cache_dir=cache, val_fraction=0.25, seed=3)
    train = WindowDataset(data, split="train", **common)
    val = WindowDataset(data, split="val", **common)
    assert not set(train.episodes) & set(val.episodes) and len(val.episodes) == 1
    acts = [index_episode(EpisodeReader(p), train.config, ("wrist",)).actions
            for p in train.episodes]  # fmt: skip
    held = index_episode(EpisodeReader(val.episodes[0]), train.config, ("wrist",)).actions
    both = np.concatenate([*acts, held])
    # the held-out episode changes the statistics, so the check below can fail
    assert not np.allclose(both.std(axis=0), np.concatenate(acts).std(axis=0), rtol=1e-3)
    for ds in (train, val):  # both splits normalise with the training episodes' statistics
        assert ds.stats.meta["episodes"] == 3
        np.testing.assert_allclose(ds.stats.action.min, np.concatenate(acts).min(axis=0), rtol=1e-6)
        np.testing.assert_allclose(ds.stats.action.std, np.concatenate(acts).std(axis=0), rtol=1e-4)
    every = WindowDataset(data, split="all", **common)
    np.testing.assert_allclose(every.stats.action.std, both.std(axis=0), rtol=1e-4)


def test_missing_sensor_error_or_skip(tmp_path: Path):
    root = tmp_path / "d"
    write_episode(root / "full.mcap", seed=1)
    write_episode(root / "nogel.mcap", seed=2, streams=("wrist", "evetac"))
    with pytest.raises(MissingStreamError) as err:
        WindowDataset(root, sensors="V+G", cache_dir=tmp_path / "c")
    assert err.value.stream == "gelsight" and err.value.path.name == "nogel.mcap"
    with pytest.warns(UserWarning, match="nogel.mcap.*gelsight"):
        ds = WindowDataset(root, sensors="V+G", cache_dir=tmp_path / "c", on_missing="skip")
    assert [p.name for p in ds.episodes] == ["full.mcap"]
    assert len(WindowDataset(root, sensors="V+E", cache_dir=tmp_path / "c").episodes) == 2
    with pytest.raises(UsageError, match="no such episode file"):
        WindowDataset(tmp_path / "nothing-here", cache_dir=tmp_path / "c")
    os.makedirs(tmp_path / "empty")
    with pytest.raises(UsageError, match="no episode files"):
        WindowDataset(tmp_path / "empty", cache_dir=tmp_path / "c")


def test_cli_windows_json(data: Path, cache: Path):
    import typer
    from typer.testing import CliRunner

    from mitas_cli.commands import windows as cmd

    app = typer.Typer()
    cmd.register(app)
    app.command("noop")(lambda: None)  # a second command keeps "windows" as a sub-command
    res = CliRunner().invoke(app, ["windows", str(data), "--json", "--cache-dir", str(cache)])
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)
    ds = WindowDataset(data, cache_dir=cache)
    assert report["count"] == len(ds)
    assert report["shapes"] == {
        "wrist": [6, 128, 128],
        "gelsight": [6, 120, 160],
        "evetac": [1, 16, 120, 160],
        "action": [16, 4],
        "action_mask": [16],
    }
    assert NormStats.from_dict(report["stats"]).images.keys() == {"wrist", "gelsight", "evetac"}
    assert report["params"]["window_ns"] == 60_000_000 and report["params"]["horizon"] == 16
    assert report["params"]["sensors"] == ["wrist", "gelsight", "evetac"]
    res = CliRunner().invoke(app, ["windows", str(data), "--sensors", "V+G", "--cache-dir",
                                   str(cache)])  # fmt: skip
    assert res.exit_code == 0 and "windows from 4 episode(s)" in res.stdout


@pytest.mark.parametrize("lag_ms", [5, 300])
def test_cached_windows_equal_direct_ones_whatever_the_event_log_lag(
    tmp_path: Path, lag_ms: int
) -> None:
    """Real rigs log (receive) event packets after their own time: cached windows (read in
    groups of 32) equal windows cut directly from the file without lag, event for event."""
    from dataclasses import replace
    from typing import Any

    from tests.episode.conftest import rewrite

    src = write_episode(tmp_path / "src.mcap", duration_s=3.0, seed=9).path
    (tmp_path / "lagged").mkdir()

    def late(stream: str, msg: Any) -> Any:
        return (
            replace(msg, log_time=msg.log_time + lag_ms * 1_000_000) if stream == "evetac" else msg
        )

    lagged = rewrite(src, tmp_path / "lagged" / "ep.mcap", message=late)
    ds = WindowDataset(lagged.parent, sensors="V+G+E", cache_dir=tmp_path / "cache")
    sensors = parse_sensors("V+G+E")
    with EpisodeReader(src) as r:
        idx = index_episode(r, ds.config, sensors)
        rows = np.arange(len(idx))
        lo, hi = ds.stats.action.min, ds.stats.action.max
        ref = cut_windows(r, idx, ds.config, sensors, rows, action_min=lo, action_max=hi)
    assert len(ds) == len(idx) > 32
    for row in rows:
        item = ds[int(row)]
        np.testing.assert_array_equal(item["evetac"].numpy(), ref["evetac"][row], err_msg=str(row))


def test_stats_memory_does_not_grow_with_the_episodes(data: Path, tmp_path: Path):
    """Image statistics stream one episode's samples at a time (600 sim episodes once held
    22 GB of Evetac samples at once and were killed for memory)."""
    import tracemalloc

    paths = sorted(data.glob("*.mcap"))  # the last is the longest
    peaks = []
    for subset in (paths[-1:], paths):
        common = dict(sensors="V+G+E", cache_dir=tmp_path / "cache")
        WindowDataset(subset, **common)  # windows cached, outside the measurement
        for f in (tmp_path / "cache" / "stats").iterdir():
            f.unlink()
        tracemalloc.start()
        WindowDataset(subset, **common)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    assert peaks[1] < 1.5 * peaks[0], peaks


def test_event_windows_are_stored_sparse_and_index_like_a_dense_array(data: Path, cache: Path):
    """The ``ev-*`` entry holds only the non-zero counts (CSR rows), and indexing it with an
    array of any shape gives the dense windows (zero where no event fell)."""
    from mitas_data.data.cache import EventCounts

    ds = WindowDataset(data, sensors="V+G+E", cache_dir=cache)
    entry = ds._episodes[0].dirs["evetac"]
    counts = EventCounts(entry)
    n, bins, h, w = counts.shape
    dense = counts[np.arange(n)]
    assert dense.shape == (n, bins, h, w) and dense.dtype == np.int8
    stored = sum(f.stat().st_size for f in entry.iterdir())
    assert np.count_nonzero(dense) > 0 and stored < dense.nbytes / 10
    rows = np.array([[n - 1, 0], [0, 0]])
    np.testing.assert_array_equal(counts[rows], dense[rows])
    np.testing.assert_array_equal(counts[np.zeros(0, np.int64)], dense[:0])


def test_event_counts_densify_into_a_used_buffer_of_any_dtype(data: Path, cache: Path):
    """``EventCounts.read_into`` (what a batch fill uses) overwrites the whole destination,
    zeros included, in the destination's dtype: a reused float32 buffer holds the counts."""
    from mitas_data.data.cache import EventCounts

    ds = WindowDataset(data, sensors="V+G+E", cache_dir=cache)
    counts = EventCounts(ds._episodes[0].dirs["evetac"])
    n = len(counts)
    rows = np.array([n - 1, 0, n // 2])
    want = counts[rows]
    for dtype in (np.int8, np.float32):
        out = np.full((len(rows), *counts.shape[1:]), 99, dtype)  # stale values everywhere
        counts.read_into(rows, out)
        np.testing.assert_array_equal(out, want.astype(dtype))
    empty = np.full((0, *counts.shape[1:]), 5, np.int8)
    counts.read_into(np.zeros(0, np.int64), empty)  # no rows: nothing to do, no error
