"""``mitas attention-report``: artefacts verify, attention sums to 1 at every step, and the
attention to a modality falls when that modality carries no information."""

from __future__ import annotations

import base64
import csv
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import typer
from typer.testing import CliRunner

from mitas_cli.commands import attention_report as report_cmd
from mitas_data.episode import EpisodeReader
from mitas_data.errors import ConfigError, DataError
from mitas_data.evaluation.attention import (
    MODALITIES,
    AttentionConfig,
    modality_shares,
    replay_attention,
)
from mitas_data.model import build_model
from mitas_data.training.config import TrainConfig
from mitas_data.training.loop import train
from mitas_data.viz.report import ReportFiles
from tests.viz.test_viz import read_rrd, rrd_verify


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MITAS_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from mitas_data.sim import record_sim

    (result,) = record_sim(tmp_path_factory.mktemp("sim"), episodes=1, seed=5)
    return result.path


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory, episode: Path) -> Path:
    out = tmp_path_factory.mktemp("runs") / "tiny"
    cache = tmp_path_factory.getbasetemp() / "cache"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MITAS_CACHE_DIR", str(cache))
        train([episode], out, TrainConfig(steps=2, batch_size=4, val_fraction=0.0))
    return out


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory, run: Path, episode: Path) -> ReportFiles:
    """The report, made through the command line (one replay serves every check)."""
    app = typer.Typer()
    report_cmd.register(app)
    app.command("noop")(lambda: None)  # a second command keeps 'attention-report' a sub-command
    out = tmp_path_factory.mktemp("report")
    args = ["attention-report", str(run), str(episode), "--out", str(out)]
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MITAS_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))
        res = CliRunner().invoke(app, [*args, "--flow-steps", "2", "--batch-size", "64"])
    assert res.exit_code == 0, res.output
    assert sorted(p.suffix for p in out.iterdir()) == [".csv", ".html", ".png", ".rrd"]
    stem = f"{episode.stem}_attention"
    return ReportFiles(*(out / f"{stem}.{k}" for k in ("rrd", "png", "csv", "html")))


def test_existing_report_files_are_refused_unless_overwrite(
    tmp_path: Path, run: Path, episode: Path
) -> None:
    app = typer.Typer()
    report_cmd.register(app)
    app.command("noop")(lambda: None)
    csv_file = tmp_path / f"{episode.stem}_attention.csv"
    csv_file.write_text("an earlier report")
    args = ["attention-report", str(run), str(episode), "--out", str(tmp_path)]
    args += ["--flow-steps", "1", "--batch-size", "64"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code != 0 and "exists" in str(res.exception), res.output
    assert csv_file.read_text() == "an earlier report"
    assert sorted(p.name for p in tmp_path.iterdir()) == [csv_file.name]  # nothing else written
    res = CliRunner().invoke(app, [*args, "--overwrite"])
    assert res.exit_code == 0, res.output
    assert csv_file.read_text().startswith("step,time_ns")
    assert len(list(tmp_path.iterdir())) == 4  # the four report files, no temporaries


def test_csv_has_one_row_per_step_summing_to_one(report: ReportFiles, episode: Path) -> None:
    with EpisodeReader(episode) as ep:
        action_ns = ep.read_actions().times
    with report.csv.open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["time_ns"]) for r in rows] == action_ns.tolist()
    shares = np.array([[float(r[m]) for m in MODALITIES] for r in rows])
    np.testing.assert_allclose(shares.sum(axis=1), 1.0, atol=1e-5)
    assert (shares > 0).all()
    assert {r["phase"] for r in rows} <= {"reach", "contact", "free"}
    assert rows[0]["phase"] == "reach"


def test_png_and_html(report: ReportFiles) -> None:
    img = cv2.imread(str(report.png))
    assert img is not None and img.shape[2] == 3
    page = report.html.read_text()
    b64 = re.search(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert b64 is not None
    assert base64.b64decode(b64.group(1)) == report.png.read_bytes()
    with report.csv.open() as f:
        phases = {r["phase"] for r in csv.DictReader(f)}
    for phase in phases | {"all"}:
        assert f"<tr><th>{phase}</th><td>" in page


def test_rrd_verifies_with_streams_and_attention(report: ReportFiles, episode: Path) -> None:
    proc = rrd_verify(report.rrd)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    back = read_rrd(report.rrd)
    prefix = f"/{episode.stem}"
    with EpisodeReader(episode) as ep:
        n_steps = ep.streams["action"].count
        n_frames = ep.streams["evetac_frames"].count
    assert back.rows[f"{prefix}/attention/shares"] == n_steps
    assert back.items[f"{prefix}/attention/shares:scalars"] == 3 * n_steps
    assert back.rows[f"{prefix}/evetac/frames"] == n_frames
    assert back.rows[f"{prefix}/wrist"] > 0


def test_replay_with_last_step_capture(run: Path, episode: Path) -> None:
    trace = replay_attention(run, episode, AttentionConfig(flow_steps=1, capture="last"))
    with EpisodeReader(episode) as ep:
        assert trace.times_ns.tolist() == ep.read_actions().times.tolist()
    np.testing.assert_allclose(trace.shares.sum(axis=1), 1.0, atol=1e-9)
    assert ((trace.extra > 0) & (trace.extra < 1)).all()
    assert trace.activation_source == "frames"
    assert len(trace.step_phase) == len(trace.times_ns)


def test_modality_shares_reduction() -> None:
    rng = np.random.default_rng(0)
    tags = ["wrist"] * 5 + ["gelsight"] * 3 + ["evetac"] * 2 + ["extra"] * 2
    logits = rng.standard_normal((3, 2, 4, 2, 6, len(tags)))  # S, L, B, heads, H, N
    w = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    shares, extra = modality_shares(w, tags, action_token=1)
    mean = w[:, :, :, :, 1].mean(axis=(0, 1, 3))  # (B, N)
    t = np.array(tags)
    mass = np.stack([mean[:, t == s].sum(1) for s in ("wrist", "gelsight", "evetac")], 1)
    np.testing.assert_allclose(extra, mean[:, t == "extra"].sum(1))
    np.testing.assert_allclose(shares, mass / (1 - extra[:, None]))
    np.testing.assert_allclose(shares.sum(1), 1.0)
    # a run without Evetac: its column is 0, the others still sum to 1
    vg = [m for m in tags if m != "evetac"]
    s2, _ = modality_shares(w[..., : len(vg)], vg)
    assert (s2[:, 2] == 0).all()
    np.testing.assert_allclose(s2.sum(1), 1.0)
    with pytest.raises(DataError):
        modality_shares(w[..., :-1], tags)
    with pytest.raises(ConfigError):
        modality_shares(w, tags, action_token=6)
    with pytest.raises(ConfigError):
        AttentionConfig(capture="first")


def _batch(signal: str, n: int, g: torch.Generator) -> dict[str, torch.Tensor]:
    """Random wrist and GelSight images; the action (±0.8) is told by the brightness of the left
    half of the ``signal`` modality only."""
    wrist = torch.rand(n, 6, 128, 128, generator=g)
    gel = torch.rand(n, 6, 120, 160, generator=g)
    key = torch.randint(0, 2, (n,), generator=g).float() * 2 - 1
    src = gel if signal == "gelsight" else wrist
    src[..., : src.shape[-1] // 2] += 0.3 * key[:, None, None, None]
    src.clamp_(0, 1)
    return {
        "wrist": wrist,
        "gelsight": gel,
        "action": (0.8 * key)[:, None, None].expand(n, 16, 4).contiguous(),
        "action_mask": torch.ones(n, 16, dtype=torch.bool),
    }


def _gelsight_share(signal: str, steps: int = 30) -> float:
    """Train a tiny V+G policy where ``signal`` carries the action; GelSight's attention share."""
    torch.manual_seed(0)
    model = build_model(TrainConfig(sensors="V+G").model_config())
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(1)
    for _ in range(steps):
        loss = model.loss(_batch(signal, 16, g), generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    test = _batch(signal, 16, torch.Generator().manual_seed(99))
    with torch.inference_mode():
        _, cap = model.sample_with_attention(
            test, steps=4, generator=torch.Generator().manual_seed(0), capture_steps="all"
        )
    shares, _ = modality_shares(cap.weights.numpy(), cap.modality)
    return float(shares[:, MODALITIES.index("gelsight")].mean())


def test_attention_to_an_uninformative_modality_falls() -> None:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        informative = _gelsight_share("gelsight")
        uninformative = _gelsight_share("wrist")  # GelSight is now pure noise
    finally:
        torch.set_num_threads(threads)
    assert informative > uninformative + 0.05, (informative, uninformative)
