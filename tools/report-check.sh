#!/usr/bin/env bash
# Opens a report in headless Chromium, as a person would: fails when any image of report.html
# (the sample mosaics, the loss and AbsRel charts) does not load, and leaves a full-page screenshot
# beside the report (report-screenshot.png) to look at.
#
#   bash tools/report-check.sh [REPORT_DIR]
#
# Without REPORT_DIR it runs a small demo (4 steps, 56x42 images) into a temporary directory first.
# Installs Debian's chromium with apt-get where it is missing (as root or through sudo). Run by .ci/run.
set -euo pipefail
cd "$(dirname "$0")/.."

dir=${1:-}
if [ -z "$dir" ]; then
  dir=$(mktemp -d)
  cargo run --release -q -- demo --out "$dir" --steps 4 --samples 3 --size 56x42 --eval-samples 1 \
    >"$dir/demo.log" 2>&1 || { cat "$dir/demo.log" >&2; exit 1; }
fi
dir=$(cd "$dir" && pwd)
[ -f "$dir/report.html" ] || { echo "report-check: no report.html in $dir" >&2; exit 1; }

if ! command -v chromium >/dev/null 2>&1; then
  echo "report-check: installing chromium (Debian's package) to open the report"
  SUDO=""
  [ "$(id -u)" = "0" ] || SUDO="sudo"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq chromium >/dev/null
fi

browse() {
  # --no-sandbox: CI runs as root. Chromium's D-Bus and GPU warnings go to the log, not the verdict.
  timeout 120 chromium --headless --no-sandbox --disable-gpu --disable-dev-shm-usage --hide-scrollbars \
    --allow-file-access-from-files --virtual-time-budget=20000 "$@" 2>>"$dir/chromium.log"
}

# A page that loads the report in a frame and lists, once everything has loaded, each image that
# did not (not complete, or no decoded width).
check="$dir/report-check.html"
cat >"$check" <<HTML
<!doctype html><html><body>
<iframe id="r" src="report.html" width="1250" height="2000"></iframe>
<script>
document.getElementById('r').addEventListener('load', () => {
  const imgs = [...document.getElementById('r').contentDocument.images];
  const failed = imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.getAttribute('src'));
  const out = document.createElement('pre');
  out.id = 'verdict';
  out.textContent = 'images=' + imgs.length + ' failed=' + failed.join(',');
  document.body.appendChild(out);
});
</script></body></html>
HTML
verdict=""
for attempt in 1 2; do
  # A second try only if the first one produced no verdict at all (a browser that did not start).
  verdict=$(browse --dump-dom "file://$check" | grep -o 'images=[0-9]* failed=[^<]*' || true)
  [ -n "$verdict" ] && break
done
rm -f "$check"
if [ -z "$verdict" ]; then
  echo "report-check: Chromium did not finish loading $dir/report.html (log: $dir/chromium.log)" >&2
  exit 1
fi
count=${verdict#images=}; count=${count%% *}
failed=${verdict#*failed=}
if [ "$count" -lt 1 ] || [ -n "$failed" ]; then
  echo "report-check: $dir/report.html: $count images, these did not load: ${failed:-none (and no image at all)}" >&2
  exit 1
fi

height=$(( 600 * count + 1200 ))
browse --window-size=1250,"$height" --screenshot="$dir/report-screenshot.png" "file://$dir/report.html" >/dev/null
if [ ! -s "$dir/report-screenshot.png" ]; then
  echo "report-check: Chromium wrote no screenshot of $dir/report.html (log: $dir/chromium.log)" >&2
  exit 1
fi
echo "report-check: all $count images of $dir/report.html load in Chromium; screenshot: $dir/report-screenshot.png"
