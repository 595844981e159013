#!/usr/bin/env bash
# Checks the export's viewer.html in a real browser: writes the hand-made room scene of
# crates/ssc-export/src/tests.rs, opens its viewer.html in headless Chromium (WebGL through SwiftShader),
# and fails unless
#   1. the page reports that it drew faces (<body data-rendered="N"> with N > 0, read from --dump-dom), and
#   2. the screenshot's 3D canvas is not blank (the ignored Rust test viewer_screenshot_is_not_blank: pixel
#      variance, distinct colours and the floor's palette colour in the canvas area), the closed room's face
#      count (#room=closed: ceiling and every wall shown) equals the Rust mesh builder's for the same grid, for
#      the final prediction and (#grid=2) the ground truth, and the room seen from its wall's side (#yaw=180)
#      has that wall cut away.
# Installs Debian's chromium with apt-get when it is missing (root, as on the project's machines).
# Outputs stay in target/check-viewer/ (viewer.html, dom.html, viewer.png) for a person to look at.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v chromium >/dev/null 2>&1; then
  echo "check-viewer: installing chromium (apt-get)" >&2
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
fi

out="$PWD/target/check-viewer"
rm -rf "$out"
mkdir -p "$out"
MONOMRN_EXPORT_DIR="$out" cargo test --release -q -p ssc-export --lib \
  tests::room_scene_writes_all_four_files -- --exact >/dev/null

# The flags that work on these machines (no network: background networking off), plus SwiftShader for WebGL.
flags=(--headless --no-sandbox --disable-gpu --disable-quic --no-first-run --disable-background-networking
  --disable-component-update --disable-sync --user-data-dir="$out/profile"
  --use-angle=swiftshader --enable-unsafe-swiftshader --window-size=1280,800 --virtual-time-budget=10000)
url="file://$out/viewer.html"

timeout 120 chromium "${flags[@]}" --dump-dom "$url#room=closed" >"$out/dom.html" 2>"$out/chromium-dom.log"
rendered=$(grep -o 'data-rendered="[^"]*"' "$out/dom.html" | head -n1 | sed 's/.*="\(.*\)"/\1/' || true)
if ! [[ "$rendered" =~ ^[0-9]+$ ]] || [ "$rendered" -eq 0 ]; then
  echo "check-viewer: FAIL: the page did not render (data-rendered='$rendered'); see $out/dom.html" >&2
  exit 1
fi
echo "check-viewer: the page drew $rendered faces"
# The third grid (ground truth), opened through the page's #grid=N switch.
timeout 120 chromium "${flags[@]}" --dump-dom "$url#grid=2&room=closed" >"$out/dom-gt.html" 2>>"$out/chromium-dom.log"
# The room opened, seen from the side of its wall at low x (the eye at azimuth 180 degrees).
timeout 120 chromium "${flags[@]}" --dump-dom "$url#yaw=180" >"$out/dom-cut.html" 2>>"$out/chromium-dom.log"

timeout 120 chromium "${flags[@]}" --screenshot="$out/viewer.png" "$url" 2>"$out/chromium-shot.log"
MONOMRN_VIEWER_SCREENSHOT="$out/viewer.png" MONOMRN_VIEWER_DOM="$out/dom.html" \
  MONOMRN_VIEWER_DOM_GT="$out/dom-gt.html" MONOMRN_VIEWER_DOM_CUT="$out/dom-cut.html" cargo test --release -q -p ssc-export --lib \
  tests::viewer_screenshot_is_not_blank -- --exact --ignored
echo "check-viewer: OK ($out/viewer.png)"
