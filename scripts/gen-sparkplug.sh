#!/usr/bin/env bash
# Regenerate adapters/sparkplug/sparkplug_b_pb2.py (+ .pyi) from adapters/sparkplug/sparkplug_b.proto
# with grpcio-tools' protoc (a dev dependency). The generated module is committed: importing it
# needs only the `protobuf` runtime pinned in pyproject.toml.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
"$PY" -m grpc_tools.protoc --proto_path=adapters/sparkplug --python_out=adapters/sparkplug \
    --pyi_out=adapters/sparkplug adapters/sparkplug/sparkplug_b.proto
echo "gen-sparkplug: adapters/sparkplug/sparkplug_b_pb2.py regenerated ($("$PY" -m grpc_tools.protoc --version))"
