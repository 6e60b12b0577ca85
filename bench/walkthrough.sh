#!/bin/bash
# A newcomer's walkthrough from a fresh clone: README command 1 verbatim, then the demo's "What next".
# Usage: bench/walkthrough.sh DIR [BUSY] > walk.log 2>&1
#   DIR: where to clone this repository (emptied first); BUSY: CPU-bound processes to run
#   beside it (default 0), to time it on a busy machine. Prints the timings and the load.
set -u
DIR=$1
rm -rf "$DIR" && git clone -q "$(cd "$(dirname "$0")/.." && pwd)" "$DIR" && cd "$DIR"
BUSY=${2:-0}
for _ in $(seq 1 "$BUSY"); do python3 -c "while True: pass" & done
trap 'kill $(jobs -p) 2>/dev/null' EXIT
export PERSONALIZE_CACHE=$DIR/.fresh-cache   # no cached source model: a new user has none
echo "start $(date +%T), $BUSY busy processes beside it, load $(cut -d' ' -f1-3 /proc/loadavg)"
s=$(date +%s)
python3 -m venv .venv && . .venv/bin/activate && pip install -q torch==2.13.0 && pip install -q -e ".[render]"
i=$(date +%s); echo "install $((i-s)) s, load $(cut -d' ' -f1-3 /proc/loadavg)"
personalize demo --out demo-out
d=$(date +%s); echo "demo $((d-i)) s, load $(cut -d' ' -f1-3 /proc/loadavg)"
last=$(ls demo-out/speech_*.wav | head -1); spk=$(basename "$last" .wav); spk=${spk#speech_}
time personalize speakers demo-out/agent
time personalize generate demo-out/agent --speaker "$spk" --audio "$last" --out demo-out/$spk.npz
time personalize render demo-out/$spk.npz demo-out/$spk.gif
e=$(date +%s); echo "what-next $((e-d)) s; total $((e-s)) s, end load $(cut -d' ' -f1-3 /proc/loadavg)"
