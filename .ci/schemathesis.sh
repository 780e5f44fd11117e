#!/usr/bin/env bash
# Schemathesis (from the Python package index) against the real server and the committed
# spec, without API keys and with them (once with the key, once without it): fails on
# any 5xx, any status the spec does not list, any body off its schema or content type.
set -euo pipefail
cd "$(dirname "$0")/.."
work=target/ci-schemathesis
rm -rf "$work"
mkdir -p "$work"
python3 -m venv "$work/venv"
"$work/venv/bin/pip" install --quiet schemathesis==4.32.5
cargo build --locked --quiet

free_port() {
  python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

# run NAME KEYS [HEADER]: a fresh server (keys: comma-separated, or empty) and one run.
run() {
  local name=$1 keys=$2 header=${3:-}
  local port; port=$(free_port)
  HEDPF_API_KEYS="$keys" target/debug/hedpf serve --bind "127.0.0.1:$port" \
    --data-dir "$work/data-$name" > "$work/server-$name.log" 2>&1 &
  local server=$!
  for _ in $(seq 1 100); do
    curl -fsS "http://127.0.0.1:$port/healthz" > /dev/null 2>&1 && break
    kill -0 $server 2>/dev/null || { cat "$work/server-$name.log"; exit 1; }
    sleep 0.2
  done
  local args=(run openapi/openapi.json --url "http://127.0.0.1:$port"
    --checks not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance
    --phases examples,coverage,fuzzing --max-examples 20 --seed 17 --workers 1
    --request-timeout 60 --warnings off --report junit
    --report-junit-path "$work/junit-$name.xml")
  [ -n "$header" ] && args+=(--header "$header")
  echo "-- schemathesis: $name"
  local status=0
  SCHEMATHESIS_HOOKS=.ci/schemathesis_hooks.py \
    "$work/venv/bin/schemathesis" "${args[@]}" > "$work/$name.log" 2>&1 || status=$?
  kill $server 2>/dev/null || true
  wait $server 2>/dev/null || true
  sed -n '/SUMMARY/,$p' "$work/$name.log"
  if [ $status -ne 0 ]; then
    cat "$work/$name.log"
    echo "schemathesis ($name) failed: see above; the server's log is $work/server-$name.log"
    exit $status
  fi
}

run open ""
run keyed ci-key "Authorization: Bearer ci-key"
run keyed-without-key ci-key
