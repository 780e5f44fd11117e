#!/usr/bin/env bash
# The lab page in a real browser: Debian's Chromium (installed here when missing) driven by
# Playwright for Python (its own browser download is never used), against the real
# `hedpf serve` on loopback, with and without API keys. Screenshots of every view are left
# in target/ci-browser/screenshots (CI's artefacts).
set -euo pipefail
cd "$(dirname "$0")/.."
work=target/ci-browser
rm -rf "$work"
mkdir -p "$work/screenshots"

chromium=$(command -v chromium || true)
if [ -z "$chromium" ]; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium > "$work/apt.log"
  chromium=$(command -v chromium)
fi
"$chromium" --version
python3 -m venv "$work/venv"
"$work/venv/bin/pip" install --quiet playwright==1.65.2

cargo build --locked --quiet
target/debug/hedpf synth --kind cantilever --frames 400 --seed 2 --out "$work/cantilever" > /dev/null
target/debug/hedpf synth --kind cantilever --frames 1500 --seed 3 --out "$work/cantilever-1500" > /dev/null

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
wait_up() {
  for _ in $(seq 1 100); do
    curl -fsS "http://127.0.0.1:$1/healthz" > /dev/null 2>&1 && return 0
    sleep 0.2
  done
  return 1
}
port=$(free_port)
keyed=$(free_port)
target/debug/hedpf serve --bind "127.0.0.1:$port" --data-dir "$work/data" > "$work/server.log" 2>&1 &
server=$!
HEDPF_API_KEYS=browser-key target/debug/hedpf serve --bind "127.0.0.1:$keyed" --data-dir "$work/data-keyed" \
  > "$work/server-keyed.log" 2>&1 &
keyed_server=$!
trap 'kill $server $keyed_server 2>/dev/null || true' EXIT
wait_up "$port" || { cat "$work/server.log"; exit 1; }
wait_up "$keyed" || { cat "$work/server-keyed.log"; exit 1; }

# Page weight: what a browser downloads for the page and for /docs, gzipped as served.
python3 - "http://127.0.0.1:$port" <<'PY'
import sys, urllib.request
base = sys.argv[1]
def size(path):
    req = urllib.request.Request(base + path, headers={"Accept-Encoding": "gzip"})
    with urllib.request.urlopen(req) as r:
        return len(r.read())
page = ["/", "/assets/app.js", "/assets/app.css", "/assets/vendor/uplot/uPlot.iife.min.js", "/assets/vendor/uplot/uPlot.min.css"]
docs = ["/docs", "/assets/docs.js", "/assets/vendor/swagger-ui/swagger-ui-bundle.js", "/assets/vendor/swagger-ui/swagger-ui.css", "/openapi.json"]
for name, paths in (("page", page), ("/docs", docs)):
    sizes = [(p, size(p)) for p in paths]
    print(f"weight of {name}: {sum(s for _, s in sizes) / 1024:.1f} KB gzipped (" + ", ".join(f"{p} {s / 1024:.1f}" for p, s in sizes) + ")")
PY

"$work/venv/bin/python" .ci/browser_check.py "http://127.0.0.1:$port" "http://127.0.0.1:$keyed" "$chromium" \
  "$work/cantilever" "$work/screenshots" "$work/cantilever-1500"
