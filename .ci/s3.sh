#!/usr/bin/env bash
# Makes sure an S3-compatible server is here for the object-store tests, which start a
# private one of their own (tests/common/s3.rs: a free loopback port, stopped when the
# test process ends): moto's server mode, from the Python package index, in a venv at
# target/s3-server/venv. moto because it installs with pip alone (no binary download,
# no container), speaks S3 with SigV4 and multipart uploads, and starts in about a
# second.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/s3-server/venv
if [ ! -x "$venv/bin/moto_server" ]; then
  echo "-- installing moto's S3 server (moto[server] from the Python package index)"
  rm -rf "$venv"
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet 'moto[server]==5.2.5'
fi
"$venv/bin/moto_server" --help > /dev/null
echo "$venv/bin/moto_server"
