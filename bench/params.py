"""Parameter table of the paper's nine policy variants, ours next to the paper's.

For each variant (model, sensors, co-train) it prints the perception-encoder and total trainable
parameter counts, the tokens per observation the head attends to, and the paper's figures with
the relative difference. Co-trained variants hold the Evetac branch (it is trained), so they
count like V+G+E; their tokens are those of the deployed V+G policy.

Run: ``PYTHONPATH=. .venv/bin/python bench/params.py [--json]``. With ``--json`` it prints a list of
objects with keys ``model``, ``sensors``, ``cotrain``, ``perception``, ``total``, ``tokens`` (plus
``paper_perception``, ``paper_total``, ``paper_tokens``). The exit status is 1 when a count is off
by more than 1 % or a token count differs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mitas_data.model import build_model, preset
from mitas_data.model.paper import PAPER_HEAD, PAPER_PARAMETERS

PAPER = PAPER_PARAMETERS


def rows() -> list[dict[str, object]]:
    out: list[dict[str, object]] = []
    for model, sensors, cotrain, perc, total, tokens in PAPER:
        policy = build_model(preset(model, sensors=sensors, cotrain=cotrain))
        n = policy.count_parameters()
        out.append(
            {
                "model": model,
                "sensors": sensors,
                "cotrain": cotrain,
                "perception": n["perception"],
                "total": n["total"],
                "tokens": policy.config.tokens_per_obs(),
                "head": n["head"],
                "paper_perception": perc,
                "paper_total": total,
                "paper_tokens": tokens,
            }
        )
    return out


def _rel(a: object, b: object) -> float:
    return (int(a) - int(b)) / int(b)  # type: ignore[call-overload]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print a JSON list instead of a table")
    args = ap.parse_args()
    table = rows()
    ok = all(
        abs(_rel(r["perception"], r["paper_perception"])) <= 0.01
        and abs(_rel(r["total"], r["paper_total"])) <= 0.01
        and r["tokens"] == r["paper_tokens"]
        for r in table
    )
    if args.json:
        print(json.dumps(table, indent=1))
        return 0 if ok else 1
    hdr = (
        f"{'model':<9} {'sensors':<6} {'co':<3} {'perception':>11} {'paper':>11} {'diff':>7} "
        f"{'total':>11} {'paper':>11} {'diff':>7} {'tok':>4} {'paper':>5}"
    )
    print(hdr)
    print("-" * len(hdr))
    for r in table:
        print(
            f"{r['model']:<9} {r['sensors']:<6} {'yes' if r['cotrain'] else '-':<3} "
            f"{r['perception']:>11,} {r['paper_perception']:>11,} "
            f"{_rel(r['perception'], r['paper_perception']):>+7.2%} "
            f"{r['total']:>11,} {r['paper_total']:>11,} "
            f"{_rel(r['total'], r['paper_total']):>+7.2%} "
            f"{r['tokens']:>4} {r['paper_tokens']:>5}"
        )
    heads = {int(r["head"]) for r in table}  # type: ignore[call-overload]
    print(f"head parameters: {sorted(heads)} (paper {PAPER_HEAD:,})")
    worst = max(
        max(
            abs(_rel(r["perception"], r["paper_perception"])),
            abs(_rel(r["total"], r["paper_total"])),
        )
        for r in table
    )
    print(f"max_abs_rel_diff: {worst:.4%}")
    print(f"within_1pct: {ok}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
