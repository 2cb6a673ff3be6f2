"""Bad input to train and eval: a clear error, non-zero exit, nothing written or overwritten."""

from __future__ import annotations

from pathlib import Path

from tests.cli.test_bad_input import assert_clean_failure, mitas
from tests.episode.conftest import write_synthetic


def test_missing_and_empty_data(tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert_clean_failure(
        mitas("train", str(tmp_path / "none"), "--out", str(run)), "no such episode"
    )
    (tmp_path / "empty").mkdir()
    assert_clean_failure(
        mitas("train", str(tmp_path / "empty"), "--out", str(run)), "no episode files"
    )
    assert not run.exists()


def test_unknown_model_preset_and_sensor(tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert_clean_failure(
        mitas("train", str(tmp_path), "--out", str(run), "--model", "resnet"),
        "model: unknown model",
    )
    assert_clean_failure(
        mitas("train", str(tmp_path), "--out", str(run), "--preset", "huge"), "preset"
    )
    assert_clean_failure(
        mitas("train", str(tmp_path), "--out", str(run), "--sensors", "V+X"), "unknown sensor 'X'"
    )
    assert not run.exists()


def test_sensor_the_data_lacks(tmp_path: Path) -> None:
    data = tmp_path / "data"
    write_synthetic(
        data / "ep.mcap", duration_s=1.0, streams=("wrist", "gelsight", "ee_pose", "action")
    )
    proc = mitas(
        "train", str(data), "--out", str(tmp_path / "run"), "--sensors", "V+G+E", "--steps", "1"
    )
    assert_clean_failure(proc, "stream evetac")
    assert not (tmp_path / "run").exists()


def test_eval_needs_one_mode(tmp_path: Path) -> None:
    assert_clean_failure(mitas("eval", str(tmp_path)), "exactly one of --data")
    assert_clean_failure(mitas("eval", str(tmp_path), "--sim"), "not a mitas checkpoint")
