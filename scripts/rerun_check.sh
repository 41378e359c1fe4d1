#!/usr/bin/env bash
# Opens flexpath's MCAP files in rerun (issue 23): `rerun mcap convert` of each file, then a
# check that the converted recording holds the arm's frames as 3D transforms (every
# `<robot>_link1..7` and the flange as Transform3D frames); with --screenshot PNG, also a
# screenshot of rerun's own web viewer (headless Chromium, software WebGL) showing the frames
# of /tf, the contact force and the offset of the first file.
#
#   scripts/rerun_check.sh [--screenshot PNG] FILE.mcap...
#
# rerun-sdk (about 830 MB) is installed into target/rerun-venv on first use (RERUN_VENV to
# choose another place); it is kept out of CI for its size.
set -euo pipefail
shot=""
if [ "${1:-}" = "--screenshot" ]; then shot=$(realpath -m "$2"); shift 2; fi
[ $# -ge 1 ] || { echo "usage: $0 [--screenshot PNG] FILE.mcap..." >&2; exit 2; }
files=()
for f in "$@"; do files+=("$(realpath "$f")"); done
cd "$(dirname "$0")/.."
venv=${RERUN_VENV:-${CARGO_TARGET_DIR:-$PWD/target}/rerun-venv}
if [ ! -x "$venv/bin/rerun" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check rerun-sdk==0.47.0
fi
work=$(mktemp -d)
# (rerun's entry point starts the viewer as a child process: stop it by its arguments.)
trap 'pkill -f "$work/" 2>/dev/null || true; rm -rf "$work"' EXIT
# rerun writes its analytics settings under HOME on first run: keep them out of the user's.
export HOME=$work
"$venv/bin/rerun" analytics disable > /dev/null 2>&1 || true
"$venv/bin/rerun" --version
status=0
first=""
n=0
for f in "${files[@]}"; do
  n=$((n + 1))
  rrd=$work/$n.rrd
  [ -n "$first" ] || first=$rrd
  "$venv/bin/rerun" mcap convert "$f" --application-id flexpath --timeline-type duration \
    -o "$rrd" > "$work/convert.log" 2>&1 || { cat "$work/convert.log"; status=1; continue; }
  "$venv/bin/rerun" rrd print -vvv "$rrd" 2> /dev/null > "$work/print.txt"
  missing=""
  for frame in link1 link2 link3 link4 link5 link6 link7 flange; do
    grep -q "_${frame}" "$work/print.txt" || missing="$missing $frame"
  done
  transforms=$(grep -c "Transform3D" "$work/print.txt" || true)
  if [ -z "$missing" ] && [ "$transforms" -gt 0 ]; then
    echo "$f: rerun converts it; the arm's frames are Transform3D frames (link1..7, flange)"
  else
    echo "$f: FAILED: frames missing:${missing:- none}, Transform3D rows: $transforms"
    status=1
  fi
done
if [ -n "$shot" ] && [ "$status" = 0 ]; then
  "$venv/bin/python" - "$work/flexpath.rbl" <<'PY'
import sys
import rerun as rr
import rerun.blueprint as rrb
axes = rr.TransformAxes3D(axis_length=0.08, show_frame=True)
rrb.Blueprint(
    rrb.Horizontal(
        rrb.Spatial3DView(name="the arm's frames (/tf)", origin="/",
                          overrides={"/tf": axes, "/tf_static": axes}),
        rrb.Vertical(
            rrb.TimeSeriesView(name="contact force [N]", origin="/flexpath/force/normal"),
            rrb.TimeSeriesView(name="offset [m]", origin="/flexpath/offset"),
            rrb.TextDocumentView(name="events", origin="/flexpath/events"),
        ),
        column_shares=[3, 2],
    ),
    collapse_panels=True,
).save("flexpath", sys.argv[1])
PY
  "$venv/bin/rerun" "$first" "$work/flexpath.rbl" --web-viewer --renderer webgl --bind 127.0.0.1 \
    > "$work/web.log" 2>&1 &
  sleep 4
  chromium --headless --no-sandbox --use-angle=swiftshader --enable-unsafe-swiftshader \
    --ignore-gpu-blocklist --no-first-run --disable-background-networking \
    --window-size=1600,1000 --user-data-dir="$work/chromium" --virtual-time-budget=60000 \
    --screenshot="$shot" \
    "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Frelay&renderer=webgl" \
    > /dev/null 2>&1
  echo "screenshot of rerun's web viewer: $shot"
fi
exit $status
