"""The layout's promises (README "Layout"): imports run downward only, no cycles, inference never
imports the training loop, and the pure layers import no heavy library."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Layer of each top-level part of mitas_data (higher may import lower, never the reverse).
LAYER = {
    "errors": 0,
    "sensors": 1,
    "outputs": 1,
    "functional": 2,
    "episode": 2,
    "model": 3,
    "sim": 3,
    "rig": 3,
    "convert": 3,
    "export": 3,
    "data": 4,
    "training": 5,
    "evaluation": 6,
    "viz": 7,
}
#: What inference may not import (the loop and its DDP machinery).
TRAINING_ONLY = (
    "mitas_data.training.loop",
    "mitas_data.training.objective",
    "mitas_data.training.distributed",
)


def _imports() -> dict[str, set[str]]:
    """Module → the mitas_data / mitas_cli modules it imports, read from the source as
    ``shared/tools/import_cycles.py`` reads it: lazy imports inside functions count, imports
    under ``if TYPE_CHECKING:`` do not, ``from pkg import sub`` is an import of ``pkg.sub``, and
    a package importing its own submodules (or a module its parent package) is no edge."""
    files: dict[str, tuple[Path, bool]] = {}
    for pkg in ("mitas_data", "mitas_cli"):
        for f in (ROOT / pkg).rglob("*.py"):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            files[".".join(parts[:-1] if is_pkg else parts)] = (f, is_pkg)
    graph: dict[str, set[str]] = {}
    for mod, (f, is_pkg) in files.items():
        tree = ast.parse(f.read_text())
        typing_only = {
            id(sub)
            for node in ast.walk(tree)
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
            for sub in ast.walk(node)
        }
        deps: set[str] = set()
        for node in ast.walk(tree):
            if id(node) in typing_only:
                continue
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    up = up[: len(up) - (node.level - 1)]
                    base = ".".join([*up, *([node.module] if node.module else [])])
                targets = [base, *(f"{base}.{a.name}" for a in node.names)]
            for t in targets:
                while t and t not in files:
                    t = t.rpartition(".")[0]
                if t and t != mod and not t.startswith(mod + ".") and not mod.startswith(t + "."):
                    deps.add(t)
        graph[mod] = deps
    return graph


def _part(mod: str) -> str | None:
    bits = mod.split(".")
    return bits[1] if bits[0] == "mitas_data" and len(bits) > 1 else None


def test_mitas_data_imports_run_downward_and_never_into_the_cli() -> None:
    wrong = []
    for mod, deps in _imports().items():
        src = _part(mod)
        if not mod.startswith("mitas_data"):
            continue
        for dep in deps:
            if dep.startswith("mitas_cli"):
                wrong.append(f"{mod} -> {dep}")
            dst = _part(dep)
            if src in LAYER and dst in LAYER and LAYER[dst] > LAYER[src]:
                wrong.append(f"{mod} (layer {LAYER[src]}) -> {dep} (layer {LAYER[dst]})")
    assert not wrong, "\n".join(sorted(wrong))


def test_every_part_of_mitas_data_has_a_layer() -> None:
    here = ROOT / "mitas_data"
    top = {p.stem for p in here.glob("*.py")} | {p.parent.name for p in here.glob("*/__init__.py")}
    top -= {"__init__"}
    assert top <= set(LAYER), sorted(top - set(LAYER))
    files = [p for p in (ROOT / "mitas_data").glob("*.py")]
    assert len(files) <= 8, sorted(p.name for p in files)  # only cross-cutting modules on top


def test_no_import_cycles() -> None:
    graph = _imports()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycle = [*stack[stack.index(d) :], d]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def _fresh_modules(code: str) -> list[str]:
    probe = f"import sys\n{code}\nprint('\\n'.join(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, check=True
    )
    return out.stdout.split()


@pytest.mark.slow
def test_inference_never_imports_the_training_loop() -> None:
    mods = _fresh_modules(
        "import mitas_data.evaluation.runs, mitas_data.evaluation.closed_loop, "
        "mitas_data.evaluation.offline, mitas_data.evaluation.attention, mitas_data.evaluation.rig"
    )
    assert not [m for m in mods if m in TRAINING_ONLY]
    assert "torch" in mods  # the probe did import the inference path


def test_attention_reductions_need_neither_torch_nor_rerun() -> None:
    mods = _fresh_modules("import mitas_data.evaluation.attention, mitas_data.functional")
    assert "mitas_data.evaluation.attention" in mods
    assert "rerun" not in mods and "torch" not in mods
