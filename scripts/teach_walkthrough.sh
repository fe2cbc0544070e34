#!/usr/bin/env bash
# The new user's first three minutes, timed: install, start the server, teach three gestures from
# three short videos (`hagil client teach --video`), then ask about a photo of a person the model
# never saw. Run it from a fresh clone (`git clone ... && cd hagil-service && bash scripts/teach_walkthrough.sh`).
# The videos are made from real Massey photos (clients/examples/photos_to_video.py), 5 s each,
# standing in for a person showing each gesture to a camera: `--camera 0` does the same live.
#   SKIP_INSTALL=1   use the existing .venv (time the rest only)
set -euo pipefail
cd "$(dirname "$0")/.."
PHOTOS="${PHOTOS:-../shared/datasets/massey_asl_photos}"
WORK="$(mktemp -d)"
SERVER_PID=""
trap '[ -n "$SERVER_PID" ] && kill "$SERVER_PID" 2>/dev/null; rm -rf "$WORK"' EXIT
T0=$(date +%s.%N)
lap() { printf '%-44s %6.1f s\n' "$1" "$(echo "$(date +%s.%N) - $T0" | bc)"; }

if [ -z "${SKIP_INSTALL:-}" ]; then
  bash scripts/install.sh
fi
lap "install done"

.venv/bin/hagil serve --port 0 --port-file "$WORK/port.json" --data-dir "$WORK/data" --metrics-port off \
  >"$WORK/server.log" 2>&1 &
SERVER_PID=$!
until [ -s "$WORK/port.json" ]; do
  kill -0 "$SERVER_PID" || { cat "$WORK/server.log"; exit 1; }
  sleep 0.2
done
export HAGIL_TARGET="127.0.0.1:$(.venv/bin/python -c "import json,sys; print(json.load(open(sys.argv[1]))['port'])" "$WORK/port.json")"
lap "server serving on $HAGIL_TARGET"

CREATE=--create  # the first gesture creates the model
for g in a b y; do
  .venv/bin/python clients/examples/photos_to_video.py --out "$WORK/$g.mp4" --hold 3 "$PHOTOS/$g"/hand1_*
  .venv/bin/hagil client teach --name "$g" --video "$WORK/$g.mp4" $CREATE --quiet
  CREATE=
  lap "taught '$g' from a 5 s video"
done

PHOTO="$PHOTOS/y/hand5_y_dif_seg_1_cropped.jpeg"  # person 5: never seen in teaching
OUT=$(.venv/bin/hagil client predict --image "$PHOTO")
echo "$OUT"
lap "predicted"
echo "$OUT" | grep -q ": y (" || { echo "wrong prediction"; exit 1; }
echo "walkthrough ok"
