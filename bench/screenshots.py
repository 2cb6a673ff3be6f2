"""Real viewers: the saved recording in the Rerun viewer under Xvfb, the HTML report in headless
Chromium, each to a screenshot.

Installs Debian's ``xvfb xauth mesa-vulkan-drivers chromium`` when missing (``apt-get update``
first; needs root and the package mirror). Without ``--rrd``/``--html`` it makes them: two sim
episodes, ``mitas viz --save`` of both, a tiny training run and ``mitas attention-report``.

Run: ``PYTHONPATH=. .venv/bin/python bench/screenshots.py [--out docs/viz] [--rrd X.rrd]
[--html X.html] [--run RUN]``. Writes ``rerun_viewer.png`` and ``report_chromium.png`` into
``--out`` (and ``rerun_attention.png``, the report's recording, when it made the report) and
prints their paths and sizes. The Rerun screenshot is taken after the viewer has
loaded the file (``--screenshot-to``), with the file's default blueprint.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PACKAGES = ("xvfb", "xauth", "mesa-vulkan-drivers", "chromium")
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
)


def ensure_packages() -> None:
    """Install the viewers' system packages from Debian when a tool is missing."""
    if shutil.which("xvfb-run") and shutil.which("chromium"):
        return
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    subprocess.run(["apt-get", "update"], check=True, env=env)
    subprocess.run(
        ["apt-get", "install", "-y", "--no-install-recommends", *PACKAGES], check=True, env=env
    )


def make_artefacts(work: Path, run: Path | None) -> tuple[Path, Path, Path]:
    """A recording of two sim episodes, and an attention report (its .rrd and .html)."""
    from mitas_data.evaluation.attention import AttentionConfig
    from mitas_data.sim import record_sim
    from mitas_data.training.config import TrainConfig
    from mitas_data.training.loop import train
    from mitas_data.viz import visualize
    from mitas_data.viz.report import attention_report

    os.environ.setdefault("MITAS_CACHE_DIR", str(work / "cache"))
    ep, ep2 = record_sim(work / "data", episodes=2, seed=0)
    rrd = work / "episodes.rrd"
    visualize([ep.path, ep2.path], save=rrd, overwrite=True)
    if run is None:
        run = work / "run"
        train([ep.path], run, TrainConfig(steps=20, batch_size=8, val_fraction=0.0))
    files = attention_report(run, ep.path, work / "report", AttentionConfig(), overwrite=True)
    return rrd, files.rrd, files.html


def rerun_screenshot(rrd: Path, png: Path, *, size: str = "1600x1000") -> float:
    """The Rerun viewer (Xvfb, software Vulkan) loads ``rrd`` and writes a screenshot."""
    rerun = Path(sys.executable).with_name("rerun")
    t0 = time.perf_counter()
    subprocess.run(
        ["xvfb-run", "-a", "-s", f"-screen 0 {size}x24", str(rerun), "--new",
         "--screenshot-to", str(png), "--window-size", size, str(rrd)],
        check=True, timeout=300, env={**os.environ, "RERUN_ANALYTICS": "0"},
    )  # fmt: skip
    return time.perf_counter() - t0


def chromium_screenshot(html: Path, png: Path, *, size: str = "1300,1500") -> float:
    """Headless Chromium renders ``html`` to ``png`` (fresh profile, no network features)."""
    exe = shutil.which("chromium") or "chromium"
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="chromium-") as profile:
        subprocess.run(
            [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={size}",
             f"--screenshot={png}", html.resolve().as_uri()],
            check=True, timeout=300, capture_output=True,
        )  # fmt: skip
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("docs/viz"))
    ap.add_argument("--rrd", type=Path, help="recording to show (default: made from the sim)")
    ap.add_argument("--html", type=Path, help="report page to render (default: made)")
    ap.add_argument("--run", type=Path, help="trained run for the report (default: tiny, 20 steps)")
    args = ap.parse_args()
    ensure_packages()
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="screens-") as tmp:
        rrd, html, report_rrd = args.rrd, args.html, None
        if rrd is None or html is None:
            made_rrd, report_rrd, made_html = make_artefacts(Path(tmp), args.run)
            rrd, html = rrd or made_rrd, html or made_html
        shots = {
            "rerun_viewer.png": lambda p: rerun_screenshot(rrd, p),
            "report_chromium.png": lambda p: chromium_screenshot(html, p),
        }
        if report_rrd is not None:
            shots["rerun_attention.png"] = lambda p: rerun_screenshot(report_rrd, p)
        for name, shoot in shots.items():
            path = args.out / name
            seconds = shoot(path)
            print(f"{path}: {path.stat().st_size / 1e3:.0f} kB in {seconds:.1f} s")


if __name__ == "__main__":
    main()
