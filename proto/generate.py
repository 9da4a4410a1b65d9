"""Generate the Python protobuf modules beside the .proto files, or check they are current.

python proto/generate.py          # regenerate proto/stereogrid/v1/*_pb2.py(i)
python proto/generate.py --check  # exit 1 when the committed code differs from the schemas
"""

from __future__ import annotations

import argparse
import filecmp
import sys
import tempfile
from pathlib import Path

from grpc_tools import protoc

PROTO_ROOT = Path(__file__).resolve().parent
PACKAGE_DIR = PROTO_ROOT / "stereogrid" / "v1"


def _generate(out_dir: Path) -> list[Path]:
    protos = sorted(PACKAGE_DIR.glob("*.proto"))
    args = [
        "protoc",
        f"-I{PROTO_ROOT}",
        f"--python_out={out_dir}",
        f"--pyi_out={out_dir}",
        *[str(p) for p in protos],
    ]
    if protoc.main(args) != 0:
        raise SystemExit("protoc failed")
    return protos


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--check", action="store_true", help="only check, write nothing")
    args = parser.parse_args()
    if not args.check:
        _generate(PROTO_ROOT)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        _generate(Path(tmp))
        fresh = Path(tmp) / "stereogrid" / "v1"
        stale = []
        names = {p.name for p in fresh.iterdir()} | {p.name for p in PACKAGE_DIR.glob("*_pb2.py*")}
        for name in sorted(names):
            a, b = fresh / name, PACKAGE_DIR / name
            if not (a.exists() and b.exists() and filecmp.cmp(a, b, shallow=False)):
                stale.append(name)
    if stale:
        print("generated protobuf code is out of date with the .proto files:", ", ".join(stale))
        print("run: make proto")
        return 1
    print("generated protobuf code is up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
