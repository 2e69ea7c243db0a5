#!/usr/bin/env bash
# Generate the Python module of the EGM schema (src/tube_exec/egm/abb_egm.proto) into
# build/gen/abb_egm_pb2.py, importable as `abb_egm_pb2` (build/gen is on sys.path via a .pth
# written by the Makefile). Never committed. Needs `protoc` (Debian: protobuf-compiler).
set -euo pipefail
top=$(cd "$(dirname "$0")/.." && pwd)
out="$top/build/gen"
src="$top/src/tube_exec/egm"
if ! command -v protoc >/dev/null 2>&1; then
  echo "gen_proto: protoc not found; install the Debian package protobuf-compiler" >&2
  exit 1
fi
mkdir -p "$out"
rm -f "$out/abb_egm_pb2.py"
protoc -I "$src" --python_out="$out" "$src/abb_egm.proto"
# The runtime (protobuf in .venv) must load what this protoc generated.
py="$top/.venv/bin/python"
[ -x "$py" ] || py=python3
PYTHONPATH="$out" "$py" -c "import abb_egm_pb2 as m; m.EgmRobot(); m.EgmSensor()" \
  || { echo "gen_proto: generated abb_egm_pb2 does not load with the installed protobuf" >&2; exit 1; }
