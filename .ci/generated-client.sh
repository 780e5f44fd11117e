#!/usr/bin/env bash
# Generates a Python client from the committed spec with openapi-python-client (from the
# Python package index) and runs .ci/client_check.py with it against the real server; then
# checks with pyuff the UFF file that `hedpf run --results` writes for a synthetic cantilever.
set -euo pipefail
cd "$(dirname "$0")/.."
work=target/ci-client
rm -rf "$work"
mkdir -p "$work"
python3 -m venv "$work/venv"
"$work/venv/bin/pip" install --quiet openapi-python-client==0.29.1 pyuff==2.5.8
"$work/venv/bin/openapi-python-client" generate --path openapi/openapi.json \
  --output-path "$work/hedpf-client" --config .ci/client-config.yaml --overwrite
"$work/venv/bin/pip" install --quiet "$work/hedpf-client"

port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
cargo build --locked --quiet
target/debug/hedpf serve --bind "127.0.0.1:$port" --data-dir "$work/data" > "$work/server.log" 2>&1 &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
for _ in $(seq 1 100); do
  curl -fsS "http://127.0.0.1:$port/healthz" > /dev/null 2>&1 && break
  kill -0 $server 2>/dev/null || { cat "$work/server.log"; exit 1; }
  sleep 0.2
done
"$work/venv/bin/python" .ci/client_check.py "http://127.0.0.1:$port"

# A cantilever with four modes, its UFF file in mm, read back by pyuff.
target/debug/hedpf synth --kind cantilever --frames 400 --seed 1 --out "$work/cantilever" > /dev/null
fps=$(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["fps"])' "$work/cantilever/truth.json")
target/debug/hedpf run "$work/cantilever/job.json" --frames "$work/cantilever" --fps "$fps" \
  --results "$work/cantilever-results" --pixel-size-mm 0.25 > /dev/null
"$work/venv/bin/python" .ci/uff_check.py "$work/cantilever-results" "$work/cantilever/job.json" 0.25
