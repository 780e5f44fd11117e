#!/usr/bin/env bash
# Rebuilds web/vendor/ from the npm registry: the pinned uPlot (the page's charts) and
# swagger-ui-dist (the /docs renderer), each with its licence. Needs only npm and tar; the
# files it writes are committed, so building or running hedpf needs neither.
#   bash web/vendor.sh
set -euo pipefail
cd "$(dirname "$0")"
uplot=1.6.32
swagger=5.36.0
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
(cd "$tmp" && npm pack --silent "uplot@$uplot" "swagger-ui-dist@$swagger" > /dev/null)
rm -rf vendor && mkdir -p vendor/uplot vendor/swagger-ui
tar -xzf "$tmp/uplot-$uplot.tgz" -C "$tmp"
cp "$tmp/package/dist/uPlot.iife.min.js" "$tmp/package/dist/uPlot.min.css" "$tmp/package/LICENSE" vendor/uplot/
rm -rf "$tmp/package"
tar -xzf "$tmp/swagger-ui-dist-$swagger.tgz" -C "$tmp"
cp "$tmp/package/swagger-ui-bundle.js" "$tmp/package/swagger-ui.css" "$tmp/package/LICENSE" \
  "$tmp/package/NOTICE" "$tmp/package/swagger-ui-bundle.js.LICENSE.txt" vendor/swagger-ui/
# Source maps are left out; the bundle's closing comment would ask for one.
sed -i -e "/^\/\/# sourceMappingURL=/d" -e "s#/\*\# sourceMappingURL=[^*]*\*/##" vendor/swagger-ui/swagger-ui-bundle.js vendor/swagger-ui/swagger-ui.css
cat > vendor/VERSIONS <<V
uplot $uplot (MIT, vendor/uplot/LICENSE): uPlot.iife.min.js, uPlot.min.css
swagger-ui-dist $swagger (Apache-2.0, vendor/swagger-ui/LICENSE and NOTICE): swagger-ui-bundle.js, swagger-ui.css
V
(cd vendor && find . -type f ! -name SHA256SUMS | sort | xargs sha256sum > SHA256SUMS)
