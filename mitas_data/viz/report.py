"""``mitas attention-report``: a policy's attention trace (:mod:`mitas_data.evaluation.attention`)
rendered as CSV, PNG plot, HTML page and Rerun recording."""

from __future__ import annotations

import base64
import csv
import html
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import rerun as rr

from mitas_data.errors import DataError
from mitas_data.evaluation.attention import (
    MODALITIES,
    AttentionConfig,
    AttentionTrace,
    replay_attention,
)
from mitas_data.functional.activation import PHASES, phase_means
from mitas_data.outputs import atomic_output, refuse_existing

from .plot import SERIES_COLORS, attention_plot

#: CSV columns, in order.
CSV_COLUMNS = (
    "step", "time_ns", "time_s", "vision", "gelsight", "evetac", "extra_raw", "activation",
    "phase",
)  # fmt: skip


@dataclass(frozen=True, slots=True)
class ReportFiles:
    """Where the report went."""

    rrd: Path
    png: Path
    csv: Path
    html: Path


def step_activation(trace: AttentionTrace) -> np.ndarray:
    """The activation at each control step (latest sample at or before it; 0 without any)."""
    if len(trace.activation_times_ns) == 0:
        return np.zeros(len(trace.times_ns), np.float32)
    idx = np.searchsorted(trace.activation_times_ns, trace.times_ns, side="right") - 1
    return trace.activation[np.clip(idx, 0, None)]


def write_csv(trace: AttentionTrace, path: Path, *, t0_ns: int) -> None:
    """One row per control step; ``vision``, ``gelsight``, ``evetac`` sum to 1."""
    act = step_activation(trace)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for i, t in enumerate(trace.times_ns.tolist()):
            w.writerow(
                [
                    i,
                    t,
                    f"{(t - t0_ns) / 1e9:.6f}",
                    *(f"{v:.6f}" for v in trace.shares[i]),
                    f"{trace.extra[i]:.6f}",
                    f"{float(act[i]):.6f}",
                    PHASES[int(trace.step_phase[i])],
                ]
            )


def plot_png(trace: AttentionTrace, *, t0_ns: int, title: str) -> bytes:
    """The attention plot as PNG bytes."""

    label = {
        "frames": "Evetac activation (L1 to base image, grey levels/px)",
        "events": "Evetac activation (events per bin)",
    }.get(trace.activation_source, "Evetac activation (none recorded)")
    img = attention_plot(
        (trace.times_ns - t0_ns) / 1e9,
        trace.shares,
        MODALITIES,
        activation_s=(trace.activation_times_ns - t0_ns) / 1e9,
        activation=trace.activation,
        threshold=trace.phases.threshold,
        intervals=[(n, (a - t0_ns) / 1e9, (b - t0_ns) / 1e9) for n, a, b in trace.phases.intervals],
        title=title,
        activation_label=label,
    )
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise DataError("cannot encode the plot as PNG")
    return buf.tobytes()


def write_html(
    trace: AttentionTrace,
    path: Path,
    *,
    png: bytes,
    title: str,
    facts: dict[str, str],
    config: AttentionConfig,
) -> None:
    """A self-contained page: facts, the plot (base64 PNG) and mean attention per phase."""

    means = phase_means(trace.step_phase, trace.shares)
    extra = phase_means(trace.step_phase, trace.extra[:, None])
    dt = float(np.median(np.diff(trace.times_ns))) / 1e9 if len(trace.times_ns) > 1 else 0.0
    rows = []
    for name in (*PHASES, "all"):
        if name not in means:
            continue
        n, m = means[name]
        cells = "".join(f"<td>{v:.3f}</td>" for v in m)
        rows.append(
            f"<tr><th>{name}</th><td>{n}</td><td>{n * dt:.2f}</td>{cells}"
            f"<td>{extra[name][1][0]:.3f}</td></tr>"
        )
    swatch = "".join(
        f'<th><span class="sw" style="background:rgb({c[2]},{c[1]},{c[0]})"></span>{m}</th>'
        for m, c in zip(MODALITIES, SERIES_COLORS, strict=True)
    )
    fact_rows = "".join(
        f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in facts.items()
    )
    averaging = "every Euler step" if config.capture == "all" else "the last Euler step only"
    b64 = base64.b64encode(png).decode()
    phase_window_s = trace.phases.window_ns / 1e9
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; color: #222; max-width: 1250px; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
th, td {{ border: 1px solid #ccc; padding: 0.3em 0.8em; text-align: right; }}
th {{ background: #f4f4f4; }} table.facts th, table.facts td {{ text-align: left; }}
img {{ max-width: 100%; border: 1px solid #ddd; }}
.sw {{ display: inline-block; width: 0.9em; height: 0.9em; margin-right: 0.4em; }}
p.note {{ color: #555; font-size: 0.9em; max-width: 60em; }}
</style></head><body>
<h1>{html.escape(title)}</h1>
<table class="facts">{fact_rows}</table>
<img alt="attention per modality over time" src="data:image/png;base64,{b64}">
<h2>Mean attention per modality and phase</h2>
<table><tr><th>phase</th><th>steps</th><th>s</th>{swatch}<th>extra (raw)</th></tr>
{"".join(rows)}</table>
<p class="note">Cross-attention from the executed action token (index {config.action_token} of the
chunk) to the conditioning tokens, averaged over heads, DiT blocks and {averaging}
({config.flow_steps} steps), summed over each modality's tokens, and renormalised over the
sensor tokens (each row's three modality columns sum to 1; <em>extra</em> is the raw share of the
learnt extra tokens before renormalising). Phases come from the Evetac activation
(threshold {trace.phases.threshold:.3g}): <em>reach</em> before the first contact,
<em>contact</em> while the activation (running maximum over {phase_window_s:g} s) exceeds
the threshold, <em>free</em> otherwise.</p>
</body></html>
"""
    path.write_text(page, encoding="utf-8")


def log_attention(
    rec: rr.RecordingStream, trace: AttentionTrace, *, prefix: str, t0_ns: int
) -> None:
    """Per-modality attention (``attention/shares``) and the phase changes
    (``attention/phase``, text) on the episode's timeline."""

    from .episode import TIMELINE

    colors = [(c[2], c[1], c[0]) for c in SERIES_COLORS]
    rec.log(f"{prefix}/attention/shares", rr.SeriesLines(names=list(MODALITIES), colors=colors),
            static=True)  # fmt: skip
    col = rr.TimeColumn(TIMELINE, duration=(trace.times_ns - t0_ns).view("m8[ns]"))
    rec.send_columns(
        f"{prefix}/attention/shares",
        indexes=[col],
        columns=rr.Scalars.columns(scalars=trace.shares),
    )
    for name, a, _b in trace.phases.intervals:
        rec.set_time(TIMELINE, duration=np.timedelta64(a - t0_ns, "ns"))
        rec.log(f"{prefix}/attention/phase", rr.TextLog(name))
    rec.reset_time()


def attention_report(
    run: str | Path,
    episode: str | Path,
    out: str | Path,
    config: AttentionConfig | None = None,
    *,
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> ReportFiles:
    """Replay ``run`` over ``episode`` and write ``<stem>_attention.{rrd,png,csv,html}`` into
    ``out``: the sensor streams and attention on one timeline, the plot, one CSV row per
    control step and a page with the plot and mean attention per phase.

    Existing report files are refused unless ``overwrite``; each file is written under a
    temporary name and renamed when complete (:mod:`mitas_data.outputs`)."""
    from mitas_data.episode import EpisodeReader
    from mitas_data.viz import VizConfig, layouts_for, open_recording
    from mitas_data.viz.episode import EpisodeLogger

    cfg = config or AttentionConfig()
    episode, out = Path(episode), Path(out)
    stem = episode.stem
    files = ReportFiles(
        rrd=out / f"{stem}_attention.rrd",
        png=out / f"{stem}_attention.png",
        csv=out / f"{stem}_attention.csv",
        html=out / f"{stem}_attention.html",
    )
    refuse_existing([files.rrd, files.png, files.csv, files.html], overwrite=overwrite)
    trace = replay_attention(run, episode, cfg, progress=progress)
    with EpisodeReader(episode) as ep:
        t0, task, success = ep.start_ns, ep.info.task, ep.success
    out.mkdir(parents=True, exist_ok=True)
    outcome = {True: "success", False: "failure", None: "unknown"}[success]
    title = f"Cross-attention per modality: {stem} ({task}, {outcome})"
    with atomic_output(files.csv) as tmp:
        write_csv(trace, tmp, t0_ns=t0)
    png = plot_png(trace, t0_ns=t0, title=title)
    with atomic_output(files.png) as tmp:
        tmp.write_bytes(png)
    facts = {
        "run": str(Path(run)),
        "episode": str(episode),
        "task": task,
        "outcome": outcome,
        "sensors": "+".join(trace.sensors),
        "control steps": str(len(trace.times_ns)),
        "flow steps": f"{cfg.flow_steps} (attention averaged over {cfg.capture})",
        "seed": str(cfg.seed),
        "activation": trace.activation_source,
    }
    with atomic_output(files.html) as tmp:
        write_html(trace, tmp, png=png, title=title, facts=facts, config=cfg)
    viz_cfg = VizConfig()
    ((_, name, layout),) = layouts_for([episode], attention=True)
    with atomic_output(files.rrd) as tmp:
        rec = open_recording([layout], save=tmp, config=viz_cfg, spawn=False)
        try:
            logged = EpisodeLogger(rec, viz_cfg).log(episode, name)
            log_attention(rec, trace, prefix=logged.prefix, t0_ns=logged.t0_ns)
        finally:
            rec.flush()
            rec.disconnect()
    return files
