"""Worker of tests/test_ddp.py: ``torchrun --nproc-per-node 2 tests/ddp_train.py DATA RUN``."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mitas_data.train import train
from tests.test_ddp import CFG

if __name__ == "__main__":
    train([Path(sys.argv[1])], Path(sys.argv[2]), CFG)
