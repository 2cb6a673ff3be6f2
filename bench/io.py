"""Benchmark of episode write and read throughput against a raw-file reference (issue 2's
``bench/io.py``); the code lives in ``episode_io.py`` so that importing it never shadows the
standard library's ``io``. Same options: ``PYTHONPATH=. .venv/bin/python bench/io.py --help``.
"""

from __future__ import annotations

import sys

from episode_io import main

if __name__ == "__main__":
    sys.exit(main())
