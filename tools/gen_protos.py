"""Regenerate cfkit/io/proto/cfkit/*_pb2.py from the .proto files (developers only; needs grpcio-tools).

Run from the repository root: `python tools/gen_protos.py`. The generated modules are committed so that
installing cfkit needs no protobuf compiler.
"""

from __future__ import annotations

import sys
from pathlib import Path

from grpc_tools import protoc

ROOT = Path(__file__).resolve().parent.parent
PROTO_ROOT = ROOT / "cfkit" / "io" / "proto"


def main() -> int:
    protos = sorted(str(p.relative_to(PROTO_ROOT)) for p in (PROTO_ROOT / "cfkit").glob("*.proto"))
    include = Path(protoc.__file__).parent / "_proto"
    args = ["protoc", f"-I{PROTO_ROOT}", f"-I{include}", f"--python_out={PROTO_ROOT}", f"--pyi_out={PROTO_ROOT}",
            *protos]
    return protoc.main(args)


if __name__ == "__main__":
    sys.exit(main())
