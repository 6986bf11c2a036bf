#!/usr/bin/env bash
# Screenshot of a rerun recording as the rerun web viewer shows it (for the README).
# Needs Debian's chromium, xvfb and imagemagick (apt-get install chromium xvfb imagemagick):
# rerun's web viewer runs in Chromium on a virtual screen with SwiftShader WebGL, so no GPU or
# display is needed.
#   docs/screenshot.sh RECORDING.rrd OUT.png [SECONDS_TO_WAIT]
# The viewer opens at the recording's last moment: cut it where the picture should be. The README's:
#   agilesight demo && agilesight view runs/demo/flight.mcap --tracks runs/demo/tracks.mcap \
#     --out runs/demo/view_1p9.rrd --until 1.9 && docs/screenshot.sh runs/demo/view_1p9.rrd docs/img/rerun_view.png
set -euo pipefail
rrd=$1; out=$2; wait_s=${3:-45}
bin=$(dirname "$0")/../.venv/bin
tmp=$(mktemp -d)
Xvfb :77 -screen 0 1600x1000x24 > /dev/null 2>&1 &
xpid=$!
setsid "$bin/rerun" --serve-web --web-viewer-port 9095 --port 9885 "$rrd" > "$tmp/rerun.log" 2>&1 &
rpid=$!
trap 'kill -- -$rpid 2>/dev/null; kill $xpid ${cpid:-} 2>/dev/null; rm -rf "$tmp" 2>/dev/null || true' EXIT
sleep 3
DISPLAY=:77 chromium --no-sandbox --use-gl=angle --use-angle=swiftshader --enable-unsafe-swiftshader \
  --test-type --disable-quic --no-first-run --disable-background-networking --disable-component-update --disable-sync \
  --user-data-dir="$tmp/chrome" --window-position=0,0 --window-size=1600,1000 --app="http://127.0.0.1:9095/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A9885%2Fproxy&renderer=webgl" \
  > /dev/null 2>&1 &
cpid=$!
sleep "$wait_s"
DISPLAY=:77 import -window root "$out"
echo "wrote $out"
