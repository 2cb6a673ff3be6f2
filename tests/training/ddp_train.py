"""Worker of tests/training/test_ddp.py:
``torchrun --nproc-per-node 2 tests/training/ddp_train.py DATA RUN [cotrain]``."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from mitas_data.training.loop import train
from tests.training.test_ddp import config

if __name__ == "__main__":
    train([Path(sys.argv[1])], Path(sys.argv[2]), config(sys.argv[3]))
