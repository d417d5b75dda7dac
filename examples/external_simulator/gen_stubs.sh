#!/usr/bin/env bash
# Generates the Python gRPC stubs of proto/sacmrl/v1/sacmrl.proto into
# examples/external_simulator/_gen/<digest>/ (ignored by git; never commit generated code).
# <digest> is the first 16 hex digits of the proto file's SHA-256, so stubs of an edited proto
# never mix with old ones; client.py computes the same folder and runs this step itself when the
# folder is missing, so calling this script is optional.
#
# Usage: examples/external_simulator/gen_stubs.sh [PYTHON]   (default: <repo>/.venv/bin/python)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
python="${1:-$repo/.venv/bin/python}"
proto="$repo/proto/sacmrl/v1/sacmrl.proto"

digest="$(sha256sum "$proto" | cut -c1-16)"
out="$here/_gen/$digest"
if [ -f "$out/sacmrl/v1/sacmrl_pb2_grpc.py" ]; then
  echo "$out"
  exit 0
fi
mkdir -p "$here/_gen"
tmp="$(mktemp -d "$here/_gen/.tmp.XXXXXX")"
trap 'rm -rf "$tmp"' EXIT
"$python" -m grpc_tools.protoc -I "$repo/proto" --python_out="$tmp" --grpc_python_out="$tmp" \
  "$proto"
# Another run may have made the same folder meanwhile: theirs is identical, keep it.
mv -T "$tmp" "$out" 2>/dev/null || true
echo "$out"
