"""Generate the Python code of protos/ (the one way it is made; tests/wire/test_generated_code.py checks it).

    .venv/bin/python scripts/gen_protos.py            # rewrite the committed code in protos/sosmarl/v1/
    .venv/bin/python scripts/gen_protos.py --out DIR  # write it under DIR instead (what the test does)

The .proto files are compiled with the repository root as the include path,
so the generated modules import each other as ``protos.sosmarl.v1.*`` (a bare
``sosmarl.v1`` would collide with the ``sosmarl`` command package).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROTO_DIR = Path("protos") / "sosmarl" / "v1"


def proto_files() -> list[str]:
    """The .proto sources, relative to the repository root, sorted (a stable protoc command line)."""
    return sorted(str(p.relative_to(ROOT)) for p in (ROOT / PROTO_DIR).glob("*.proto"))


def generate(out: Path) -> list[Path]:
    """Run protoc (grpcio-tools' bundled one: its version is pinned) into ``out``; returns the files written."""
    from grpc_tools import protoc

    out.mkdir(parents=True, exist_ok=True)
    include = str(Path(protoc.__file__).parent / "_proto")  # google/protobuf/*.proto shipped with grpcio-tools
    args = ["protoc", f"-I{ROOT}", f"-I{include}", f"--python_out={out}", f"--pyi_out={out}",
            f"--grpc_python_out={out}", *proto_files()]
    if protoc.main(args) != 0:
        raise SystemExit("protoc failed (see the message above)")
    return sorted((out / PROTO_DIR).glob("*_pb2*.py*"))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT,
                        help="root folder of the generated tree (default: the repository)")
    args = parser.parse_args()
    for path in generate(args.out.resolve()):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
