"""Fuzzing campaign over mutated copies of valid episodes (issue 14, point 6).

Mutation kinds, the oracle and the verdicts are described in ``tests/episode/fuzz.py``. Every
mutant goes through what ``mitas validate FILE`` and ``mitas info FILE --json`` call, in worker
processes with a per-mutant time limit, then is decoded in full and compared with its original;
a sample (and every mutant that gave a traceback, up to ``--cli-extra``) also runs through the
real CLI (``python -m mitas_cli.main``).

Run: ``PYTHONPATH=. .venv/bin/python bench/fuzz.py [--mutants N] [--seed S] [--jobs J]``.
Ends with ``name: value`` lines: mutants, tracebacks, hangs, accepted_differing,
accepted_identical, rejected, opened_differing (the reader decodes without error but differs),
then the same per kind (``flip.rejected`` ...). A mutant is rebuilt from ``--seed`` and its
number: ``--only I`` reruns one and prints what it does.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.episode import fuzz  # noqa: E402 - the repository root first


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mutants", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=20.0, help="per mutant, s (a hang beyond)")
    ap.add_argument("--cli-sample", type=int, default=20, help="mutants also run via the CLI")
    ap.add_argument("--cli-extra", type=int, default=20, help="failing mutants via the CLI")
    ap.add_argument("--only", type=int, default=None, help="rerun one mutant and describe it")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="mitas-fuzz-corpus-") as folder:
        corpus = fuzz.build_corpus(Path(folder))
        print(f"corpus: {', '.join(f'{p.name} {p.stat().st_size / 1e6:.2f} MB' for p in corpus)}")
        print(f"kinds: {', '.join(fuzz.KINDS)}")
        if args.only is not None:
            data = [p.read_bytes() for p in corpus]
            source, kind, mutant, what = fuzz.make_mutant(
                data, [fuzz.layout(d) for d in data], args.seed, args.only
            )
            path = Path(folder) / f"mutant-{args.only}.mcap"
            path.write_bytes(mutant)
            out = fuzz.run_one(
                path,
                fuzz.decode_all(corpus[source]),
                fuzz.Outcome(args.only, source, kind, what),
                args.timeout,
            )
            print(out)
            print(f"verdict: {out.verdict}")
            return 0

        def progress(done: int, total: int) -> None:
            if done % max(1, total // 10) == 0:
                print(f"  {done}/{total} mutants", flush=True)

        figures = fuzz.run_campaign(
            corpus,
            mutants=args.mutants,
            seed=args.seed,
            jobs=args.jobs,
            timeout_s=args.timeout,
            cli_sample=args.cli_sample,
            cli_extra=args.cli_extra,
            progress=progress,
        )
    print("\n".join(figures.lines()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
