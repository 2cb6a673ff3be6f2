"""``mitas record --rig sim|FILE.toml``: record episodes from the simulated rig or a rig config."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from mitas_data.errors import UsageError

from .._console import console, err_console, progress_bar

if TYPE_CHECKING:
    from mitas_data.rig import RigEpisode


def _task_list() -> str:
    from mitas_data.sim import TASKS

    return "; ".join(f"{name}: {task.description}" for name, task in TASKS.items())


def record(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the episode files.")],
    rig: Annotated[
        str, typer.Option(help="'sim' (the simulated rig) or a rig config file.")
    ] = "sim",
    task: Annotated[
        str | None, typer.Option(help="Sim task (default key_insertion); see the list below.")
    ] = None,
    episodes: Annotated[int, typer.Option(min=1, help="How many episodes to record.")] = 1,
    seed: Annotated[
        int, typer.Option(help="Seed of the first episode; the same seed gives the same files.")
    ] = 0,
    overwrite: Annotated[bool, typer.Option(help="Replace existing episode files.")] = False,
    duration: Annotated[
        float | None,
        typer.Option(help="Seconds per episode (rig config); required without a terminal."),
    ] = None,
    keys: Annotated[
        bool | None,
        typer.Option(
            "--keys/--no-keys",
            help="Episode control keys (default: when stdin is a terminal): space start/stop, "
            "y success, n failure, x discard, q quit.",
        ),
    ] = None,
    view: Annotated[
        str | None,
        typer.Option(help="Live Rerun view (rig config): 'spawn', 'serve' or a FILE.rrd."),
    ] = None,
    noise_mm: Annotated[
        float,
        typer.Option(
            min=0.0,
            help="--rig sim: std of Gaussian noise added to the expert's executed dx, dy, dz, "
            "in mm (DART-style demos; the recorded action stays the expert's).",
        ),
    ] = 0.0,
    noise_deg: Annotated[
        float, typer.Option(min=0.0, help="--rig sim: the same for dyaw, in degrees.")
    ] = 0.0,
    kick_rate: Annotated[
        float,
        typer.Option(
            min=0.0,
            max=1.0,
            help="--rig sim: probability per control step of a larger kick to the executed "
            "dy, dz and dyaw (the demos then show the expert recovering from clear errors).",
        ),
    ] = 0.0,
    kick_mm: Annotated[
        float, typer.Option(min=0.0, help="--rig sim: std of a kick's dy and dz, in mm.")
    ] = 0.0,
    kick_deg: Annotated[
        float, typer.Option(min=0.0, help="--rig sim: std of a kick's dyaw, in degrees.")
    ] = 0.0,
    aim_mm: Annotated[
        float,
        typer.Option(
            min=0.0,
            help="--rig sim: std of a per-episode aiming error added to the executed dy and dz "
            "of every step until the first contact, in mm per step (the demos then show the "
            "expert meeting the target misaligned and recovering).",
        ),
    ] = 0.0,
    aim_deg: Annotated[
        float, typer.Option(min=0.0, help="--rig sim: the same for dyaw, in degrees per step.")
    ] = 0.0,
    late_steps: Annotated[
        int,
        typer.Option(
            min=0,
            help="--rig sim: a late reaction to touch: after each contact onset the expert's "
            "last executed action is held for this many control steps (the demos then show "
            "the expert backing off a key pushed on into the rim).",
        ),
    ] = 0,
    late_press: Annotated[
        bool,
        typer.Option(
            "--late-press",
            help="--late-steps: hold only the onset action's advance (the press), with no "
            "sideways or yaw motion until the reaction (the repeated full step otherwise sweeps "
            "a caught key across the lock face).",
        ),
    ] = False,
    expert: Annotated[
        str | None,
        typer.Option(
            help="--rig sim: which of the task's experts demonstrates (key_insertion: steady "
            "[default], feedback, scripted; recorded in each episode's metadata).",
        ),
    ] = None,
    expert_push_mm: Annotated[
        float | None,
        typer.Option(
            help="--rig sim: the expert's advance per step once in contact, in mm "
            "(key_insertion: with the blade in the keyway; default 2.0).",
        ),
    ] = None,
    policy: Annotated[
        Path | None,
        typer.Option(
            help="--rig sim: a trained run (or .onnx policy) drives instead of the expert, and "
            "every recorded action is the privileged expert's for the state reached (DAgger "
            "data: train on it with the demos; report such runs apart from plain cloning).",
        ),
    ] = None,
    expert_mix: Annotated[
        float,
        typer.Option(
            min=0.0,
            max=1.0,
            help="--policy: probability per step that the expert's action is executed instead "
            "of the policy's (DAgger's beta).",
        ),
    ] = 0.0,
    threads: Annotated[
        int | None, typer.Option(min=1, help="--policy: CPU threads of the policy.")
    ] = None,
) -> None:
    """Record episodes from a rig (default: the simulated rig).

    With --rig sim, a scripted expert with privileged state acts in the simulated rig and every
    sensor stream is rendered at its own rate; with --policy RUN a trained policy acts and the
    expert labels its steps (DAgger). With --rig FILE.toml, the devices of the rig
    config are recorded live (examples/rigs/dry-run.toml runs on any machine); Ctrl-C finishes
    the current episode cleanly.
    """
    if out.exists() and not out.is_dir():
        raise UsageError("--out is the folder for the episode files, and this is a file", path=out)
    perturbed = (
        any((noise_mm, noise_deg, kick_rate, kick_mm, kick_deg, aim_mm, aim_deg, late_steps))
        or late_press
    )
    if late_press and not late_steps:
        raise UsageError("--late-press holds the press of a late reaction: give --late-steps N")
    if rig != "sim" and perturbed:
        raise UsageError(
            "--noise-mm, --noise-deg, --kick-*, --aim-* and --late-steps apply to --rig sim "
            "(the sim's expert)"
        )
    if (rig != "sim" or policy is not None) and (expert is not None or expert_push_mm is not None):
        raise UsageError("--expert and --expert-push-mm choose the sim's demonstrating expert")
    if rig != "sim" and policy is not None:
        raise UsageError("--policy applies to --rig sim (the expert labels come from the sim)")
    if policy is None and (expert_mix or threads is not None):
        raise UsageError("--expert-mix and --threads apply to --policy")
    if policy is not None and perturbed:
        raise UsageError(
            "--noise-mm, --noise-deg, --kick-*, --aim-* and --late-steps perturb the expert, "
            "not --policy"
        )
    if rig != "sim":
        _record_rig(Path(rig), out, episodes, duration, overwrite, keys, view, task)
        return
    if duration is not None or view is not None:
        raise UsageError("--duration and --view apply to a rig config, not to --rig sim")
    if policy is not None:
        _record_policy(policy, out, task or "key_insertion", episodes, seed, expert_mix, threads)
        return
    from mitas_data.sim import DemoNoise, record_sim

    with progress_bar() as bar:
        job = bar.add_task(f"recording {task or 'key_insertion'}", total=episodes)
        results = record_sim(
            out,
            task=task or "key_insertion",
            episodes=episodes,
            seed=seed,
            overwrite=overwrite,
            noise=DemoNoise(
                mm=noise_mm,
                deg=noise_deg,
                kick_rate=kick_rate,
                kick_mm=kick_mm,
                kick_deg=kick_deg,
                aim_mm=aim_mm,
                aim_deg=aim_deg,
                late_steps=late_steps,
                late_press=late_press,
            ),
            expert_style=expert,
            expert_push_mm=expert_push_mm,
            progress=lambda *_: bar.advance(job),
        )
    ok = sum(1 for r in results if r.success)
    for r in results:
        mark = "[green]success[/]" if r.success else "[red]failure[/]"
        console.print(f"  {r.path}  {r.duration_s:.1f} s  {mark}", highlight=False)
    console.print(
        f"recorded {len(results)} episode(s) in {out}; expert success {ok}/{len(results)}"
    )


def _record_policy(
    run: Path,
    out: Path,
    task: str,
    episodes: int,
    seed: int,
    expert_mix: float,
    threads: int | None,
) -> None:
    from mitas_data.evaluation.dagger import record_dagger

    with progress_bar() as bar:
        job = bar.add_task(f"policy rollouts on {task}", total=episodes)
        results = record_dagger(
            run,
            out,
            task=task,
            episodes=episodes,
            seed=seed,
            expert_mix=expert_mix,
            threads=threads,
            progress=lambda *_: bar.advance(job),
        )
    ok = sum(1 for r in results if r.success)
    console.print(
        f"recorded {len(results)} rollout(s) of {run} in {out}, labelled by the expert; "
        f"success {ok}/{len(results)} (expert mix {expert_mix:g})"
    )


def _record_rig(
    rig: Path,
    out: Path,
    episodes: int,
    duration: float | None,
    overwrite: bool,
    keys: bool | None,
    view: str | None,
    task: str | None,
) -> None:
    from mitas_data.rig import load_rig_config, record_rig
    from mitas_data.rig.teleop import KeyInput

    if task is not None:
        raise UsageError("--task is for --rig sim; a rig config names its task")
    config = load_rig_config(rig)
    use_keys = sys.stdin.isatty() if keys is None else keys
    with contextlib.ExitStack() as stack:
        key_input = stack.enter_context(KeyInput(sys.stdin.fileno())) if use_keys else None
        observers = []
        if view is not None:
            from mitas_data.rig.view import LiveView

            observers.append(stack.enter_context(LiveView(view, name=config.name)).offer)
        results = record_rig(
            config,
            out,
            episodes=episodes,
            duration_s=duration,
            keys=key_input,
            overwrite=overwrite,
            observers=observers,
            status=lambda msg: err_console.print(f"[dim]{msg}[/]", highlight=False),
            on_episode=render_episode,
        )
    kept = [r for r in results if not r.discarded]
    console.print(f"recorded {len(kept)} episode(s) in {out} from rig {config.name}")


def render_episode(ep: RigEpisode) -> None:
    """The end-of-episode table: per stream, messages written and dropped."""
    if ep.discarded:
        console.print(f"episode {ep.index} discarded ({ep.duration_s:.1f} s)")
        return
    mark = {True: "[green]success[/]", False: "[red]failure[/]", None: "outcome unknown"}
    table = Table(
        title=f"{ep.path}  {ep.duration_s:.1f} s  {mark[ep.success]}  ({ep.stop_reason})",
        box=None,
    )
    for col in ("stream", "written", "dropped (queue)", "dropped (sensor)", "rate Hz"):
        table.add_column(col, justify="left" if col == "stream" else "right")
    for name, st in ep.streams.items():
        rate = st.written / ep.duration_s if ep.duration_s > 0 else 0.0
        style = "red" if st.dropped else ""
        table.add_row(
            name,
            str(st.written),
            str(st.dropped_queue),
            str(st.dropped_sensor),
            f"{rate:.1f}",
            style=style,
        )
    console.print(table)
    peak = max(ep.queue_peak.values(), default=0.0)
    console.print(
        f"  queue peak {peak:.0%}, writer CPU {ep.writer_cpu_s / max(ep.duration_s, 1e-9):.0%} "
        f"of one core, clipped actions {ep.clipped}, late control steps {ep.late_steps}",
        highlight=False,
    )


def register(app: typer.Typer) -> None:
    cmd = app.command("record", epilog="Sim tasks: " + _safe_task_list())
    cmd(record)


def _safe_task_list() -> str:
    try:
        return _task_list()
    except ImportError:  # the sim is optional at import time of the CLI
        return "key_insertion"
