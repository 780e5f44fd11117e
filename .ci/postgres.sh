#!/usr/bin/env bash
# Makes sure PostgreSQL's server programs are here for the tests, which start a private
# server of their own (tests/common/postgres.rs: initdb in a temporary folder, a Unix
# socket only, stopped when the test process ends). Installs Debian's `postgresql`
# package when no /usr/lib/postgresql/<version>/bin/initdb is found.
set -euo pipefail
if ! compgen -G "/usr/lib/postgresql/*/bin/initdb" > /dev/null; then
  echo "-- installing PostgreSQL (Debian's postgresql package)"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends postgresql > /dev/null
fi
ls -d /usr/lib/postgresql/*/bin | tail -n 1
