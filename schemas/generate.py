"""Regenerate the Python bindings of the mitas protos: ``python schemas/generate.py``.

Writes ``mitas_data/episode/proto/mitas_pb2.py`` (and ``.pyi``) from ``schemas/mitas/v1/*.proto``
with grpcio-tools' bundled protoc. ``tests/episode/test_schemas.py`` checks they are in step.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PROTO = "mitas/v1/mitas.proto"
OUT = ROOT / "mitas_data" / "episode" / "proto"


def main() -> int:
    from grpc_tools import protoc

    well_known = Path(protoc.__file__).parent / "_proto"
    with tempfile.TemporaryDirectory() as tmp:
        rc = protoc.main(
            [
                "protoc",
                f"-I{ROOT / 'schemas'}",
                f"-I{well_known}",
                f"--python_out={tmp}",
                f"--pyi_out={tmp}",
                PROTO,
            ]
        )
        if rc != 0:
            return int(rc)
        for suffix in (".py", ".pyi"):
            shutil.copy(Path(tmp) / f"mitas/v1/mitas_pb2{suffix}", OUT / f"mitas_pb2{suffix}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
