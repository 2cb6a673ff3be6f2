"""Mutated copies of valid episodes (``fuzz.py``: byte flips, zeroed runs, truncations, duplicated
slices, inflated length fields, corrupted summaries, damaged indexes) never give a traceback or a
hang in ``validate`` or ``info``, and ``validate`` accepts none whose decoded content differs."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import pytest

from . import fuzz


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return fuzz.build_corpus(tmp_path_factory.mktemp("fuzz"))


def check(figures: fuzz.Figures) -> None:
    report = "\n".join(figures.lines())
    bad = (figures.tracebacks, figures.count("hang"), figures.count("accepted_differing"))
    assert bad == (0, 0, 0), f"tracebacks, hangs, accepted_differing = {bad}\n{report}"


def test_kernels_and_oracle(corpus: list[Path]) -> None:
    data = [p.read_bytes() for p in corpus]
    layouts = [fuzz.layout(d) for d in data]
    lay = layouts[0]
    assert lay.records[-1][1] == 0x02 and lay.footer_at == lay.records[-1][0]
    assert 0 < lay.summary_start < lay.footer_at and lay.index_entries
    for i in range(3 * len(fuzz.KINDS)):
        source, kind, mutant, what = fuzz.make_mutant(data, layouts, 5, i)
        assert mutant != data[source], what
        assert fuzz.make_mutant(data, layouts, 5, i)[2] == mutant  # rebuilt from its number
        if kind in ("summary", "summary_recrc"):  # only the summary section and footer change
            start = layouts[source].summary_start
            assert mutant[:start] == data[source][:start], what
    # the oracle sees a changed payload in a chunk whose CRC was made to match
    assert fuzz.decode_all(corpus[0]) == fuzz.decode_all(corpus[0])
    buf = bytearray(data[0])
    at, _, n = next(r for r in lay.records if r[1] == 0x06 and buf[r[0] + 9 + 28] == 0)
    buf[at + 9 + n - 1] ^= 0xFF  # last byte of the chunk's last message
    records = bytes(buf[at + 9 + 40 : at + 9 + n])
    struct.pack_into("<I", buf, at + 9 + 24, zlib.crc32(records))
    crafted = corpus[0].with_name("crafted.mcap")
    crafted.write_bytes(bytes(buf))
    differs = {k for k, v in fuzz.decode_all(crafted).items() if v != fuzz.decode_all(corpus[0])[k]}
    assert any(k.startswith("messages.") for k in differs), differs


def test_mutants_are_refused_cleanly(corpus: list[Path]) -> None:
    """CI-sized: 208 mutants (26 per kind), a few also through the real CLI."""
    figures = fuzz.run_campaign(corpus, mutants=208, seed=14, cli_sample=3, cli_extra=2)
    assert len(figures.outcomes) == 208 and figures.cli_runs >= 6
    check(figures)


@pytest.mark.slow
def test_many_mutants_are_refused_cleanly(corpus: list[Path]) -> None:
    figures = fuzz.run_campaign(corpus, mutants=1000, seed=1414, jobs=2)
    check(figures)
