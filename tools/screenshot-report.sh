#!/usr/bin/env bash
# Renders a study report in headless Chromium (Debian's `chromium`) and writes a PNG screenshot.
# Usage: tools/screenshot-report.sh STUDY_DIR [OUT.png]
set -euo pipefail
dir=${1:?study directory}; out=${2:-$dir/report/screenshot.png}
command -v chromium >/dev/null || { echo "chromium not found (apt-get install chromium)" >&2; exit 1; }
profile=$(mktemp -d)
trap 'rm -rf "$profile"' EXIT
chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run --disable-background-networking \
  --disable-component-update --disable-sync --user-data-dir="$profile" --window-size=1200,4000 \
  --screenshot="$out" "file://$(cd "$dir/report" && pwd)/index.html" 2>/dev/null
echo "$out"
