#!/usr/bin/env bash
# One chunk of a league run on the card (issue 26, item 4), after benchmarks/gpu_session.sh with
# the whole .whl (Zenoh is needed):
#   [PROFILE=gpu] bash benchmarks/league_chunk.sh OUT_DIR SECONDS [SEED_DIR]
# The whole stack of the profile runs for SECONDS after its warm-up (benchmarks/deploy_gpu.py
# --state), then goes down. Its state (league database and blobs, the learners' latest
# checkpoints, metrics and TensorBoard events, the evaluator's state, the newest recording, log
# tails) comes back as OUT_DIR/league.tar.partNN (15 MiB each): on this machine
# `cat OUT/league.tar.part* | tar -xf - -C .gpu_runs/league_N` gives the folder that the next
# chunk names as SEED_DIR (carried), and a warm machine keeps /tmp/league_state for it anyway.
set -uo pipefail
out=$1 seconds=$2 seed=${3:-}
state=/tmp/league_state
if [[ ! -d $state/run && -n $seed ]]; then
  mkdir -p "$state" && cp -r "$seed"/. "$state"/ && chmod -R u+w "$state"
fi
python3 benchmarks/deploy_gpu.py --profile "${PROFILE:-gpu}" --seconds "$seconds" --warmup-timeout 300 \
  --state "$state" > "$out/chunk.json"
echo "deploy_gpu exit $?"
# What travels: each learner's newest checkpoint (the league keeps every blob), the newest
# recording, the last 200 lines of each log.
for d in "$state"/run/learner_*; do
  ls "$d"/step-*.ckpt 2>/dev/null | sort | head -n -1 | while read -r f; do rm -f "$f" "$f.sha256"; done
done
ls "$state"/run/recordings/*.mcap 2>/dev/null | sort | head -n -1 | xargs -r rm -f
for f in "$state"/run/logs/*.log; do [[ -f $f ]] && tail -n 200 "$f" > "$f.tail" && mv "$f.tail" "$f"; done
rm -rf "$state"/run/mps
tar -cf - -C "$state" . | split -b 15M -d - "$out/league.tar.part"
du -sh "$state"; ls -la "$out"; tail -c 1500 "$out/chunk.json"
