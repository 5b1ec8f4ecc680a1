#!/usr/bin/env bash
# One chunk of a league run on the card (issue 26, item 4), after
# `WHEELS=.whl_league bash benchmarks/gpu_session.sh` (python3 benchmarks/gpu_wheels.py league):
#   [PROFILE=gpu] [CHECKPOINT_EVERY=250] [LEAGUE_SET="SECTION.KEY=VALUE ..."] [END_BY=EPOCH_S] bash benchmarks/league_chunk.sh OUT_DIR SECONDS [SEED_DIR]
#   bash benchmarks/league_chunk.sh receive CARRIED_DIR
#   bash benchmarks/league_chunk.sh pack STATE_DIR OUT_DIR      (an unpacked state, packed to travel)
# The whole stack of the profile runs for SECONDS after its warm-up (benchmarks/deploy_gpu.py
# --state), then goes down. Its state (league database and blobs, the learners' latest
# checkpoints, metrics and TensorBoard events, the evaluator's state, the newest recording, log
# tails) comes back as OUT_DIR/league.tar.partNN (15 MiB each) with OUT_DIR/league.sha256: one
# gzipped tar stream, split (parts from before 2026-12-23 are a plain tar; both unpack).
#   bash benchmarks/league_chunk.sh unpack PARTS_DIR DEST_DIR   (checked against league.sha256)
# Where the state starts, first found wins:
#   1. /tmp/league_state, which a warm machine keeps from the chunk before (same session);
#   2. SEED_DIR, an unpacked state folder carried in;
#   3. the parts and league.sha256 that `receive` calls put in /tmp/league_in: a state too big
#      for one call's carry travels in parts over calls on one warm machine (each within ~30 s
#      of the last; benchmarks/league_carry.sh lays the parts out into carry folders);
#   4. nothing: a new league.
# The learners register a league checkpoint every CHECKPOINT_EVERY updates (default 250, ~3.5
# min on an H100): every registered blob (1.5 MB) stays in the league and travels, and the hour's
# state must come back in one call (8 files of <= 16 MiB: 6 parts, 90 MiB; gzipped, 21 min of
# league came to 26.9 MB and the hour is projected at ~46 MB).
# END_BY: the wall-clock time (date +%s) by which the stack goes down whatever SECONDS says, so
# that a long first compile shortens the chunk instead of losing it to the call's hard limit
# (set it at the call's start: END_BY=$(( $(date +%s) + 520 )) leaves 80 s of a 600 s call).
# LEAGUE_SET: profile overrides for the whole run (e.g. the game settings issue 26's A/B picked),
# kept in the state: a later chunk with other overrides is refused, so one hour is one setting.
# Exit status: deploy_gpu.py's (or the pack's) after the state is packed, so a failed chunk still
# returns what it left and says it failed.
set -uo pipefail
state=${LEAGUE_STATE:-/tmp/league_state} inbox=${LEAGUE_INBOX:-/tmp/league_in}  # (tests point these elsewhere)
pack_state() {  # STATE_DIR OUT_DIR: what travels, as OUT_DIR/league.tar.partNN and league.sha256
  local from=$1 to=$2 d f parts
  # Each learner's newest checkpoint (the league keeps every blob), the newest recording, the
  # last 200 lines of each log.
  for d in "$from"/run/learner_*; do
    ls "$d"/step-*.ckpt 2>/dev/null | sort | head -n -1 | while read -r f; do rm -f "$f" "$f.sha256"; done
  done
  ls "$from"/run/recordings/*.mcap 2>/dev/null | sort | head -n -1 | xargs -r rm -f
  for f in "$from"/run/logs/*.log; do [[ -f $f ]] && tail -n 200 "$f" > "$f.tail" && mv "$f.tail" "$f"; done
  rm -rf "$from"/run/mps
  # gzip: the metrics and TensorBoard events, which grow with every update, shrink 4-6x (float
  # checkpoints barely); the H200 state of 2026-12-23 went from 41.7 MB to 26.9 MB.
  tar -cf - -C "$from" . | gzip -6 | split -b 15M -d - "$to/league.tar.part"
  (cd "$to" && sha256sum league.tar.part* > league.sha256)
  parts=$(ls "$to"/league.tar.part* | wc -l)
  if (( parts > 6 )); then
    echo "WARNING: the state is $parts parts of 15 MiB, more than one call brings back beside chunk.json" \
         "and league.sha256 (6): raise CHECKPOINT_EVERY" >&2
  fi
}
unpack_parts() {  # PARTS_DIR DEST_DIR: every part league.sha256 names, unchanged, in order
  local from=$1 to=$2 name parts=()
  # A missing or changed part (e.g. the machine was not kept warm between the receive calls)
  # leaves DEST_DIR untouched.
  (cd "$from" && sha256sum --quiet -c league.sha256) || { echo "the received parts are incomplete" >&2; return 1; }
  while read -r _ name; do parts+=("$from/$name"); done < <(sort -k 2 "$from/league.sha256")
  mkdir -p "$to"
  if [[ $(head -c 2 "${parts[0]}" | od -An -tx1 | tr -d ' \n') == 1f8b ]]; then
    cat "${parts[@]}" | gzip -dc | tar -xf - -C "$to"
  else  # a plain tar, packed before 2026-12-23
    cat "${parts[@]}" | tar -xf - -C "$to"
  fi
}
if [[ ${1:-} == unpack ]]; then
  from=${2:?unpack PARTS_DIR DEST_DIR} to=${3:?unpack PARTS_DIR DEST_DIR}
  [[ -f $from/league.sha256 ]] || { echo "$from holds no league.sha256" >&2; exit 1; }
  unpack_parts "$from" "$to"
  exit
fi
if [[ ${1:-} == pack ]]; then  # an unpacked state, packed again (benchmarks/league_forget.py)
  from=${2:?pack STATE_DIR OUT_DIR} to=${3:?pack STATE_DIR OUT_DIR}
  mkdir -p "$to" && pack_state "$from" "$to"
  exit
fi
if [[ ${1:-} == receive ]]; then
  carried=${2:?receive CARRIED_DIR}
  shopt -s nullglob
  files=("$carried"/league.tar.part* "$carried"/league.sha256*)
  (( ${#files[@]} )) || { echo "no league.tar.part* or league.sha256 in $carried" >&2; exit 1; }
  mkdir -p "$inbox" && cp "${files[@]}" "$inbox"/
  echo "received from $carried; in $inbox now: $(ls "$inbox" | grep -c '^league.tar.part') part(s)" \
       "$([[ -f $inbox/league.sha256 ]] && echo "of $(wc -l < "$inbox/league.sha256")")"
  exit 0
fi
out=$1 seconds=$2 seed=${3:-}
if [[ ! -d $state/run ]]; then
  if [[ -n $seed ]]; then
    mkdir -p "$state" && cp -r "$seed"/. "$state"/ && chmod -R u+w "$state"
  elif [[ -f $inbox/league.sha256 ]]; then
    # A missing part means the machine was not kept warm between the receive calls (start again
    # from the first).
    unpack_parts "$inbox" "$state" || exit 1
    echo "resumed from $(wc -l < "$inbox/league.sha256") received part(s)"
  fi
fi
mkdir -p "$state"
settings="${LEAGUE_SET:-}"
if [[ -f $state/league_set.txt ]]; then
  [[ $(cat "$state/league_set.txt") == "$settings" ]] || {
    echo "this league was started with LEAGUE_SET=\"$(cat "$state/league_set.txt")\", not \"$settings\"" >&2; exit 1; }
else
  printf '%s' "$settings" > "$state/league_set.txt"
fi
sets=()
[[ -n ${END_BY:-} ]] && sets+=(--end-by "$END_BY")
for kv in $settings; do sets+=(--set "$kv"); done
python3 benchmarks/deploy_gpu.py --profile "${PROFILE:-gpu}" --seconds "$seconds" --warmup-timeout 300 \
  --set "learner.checkpoint_every=${CHECKPOINT_EVERY:-250}" "${sets[@]}" --state "$state" > "$out/chunk.json"
rc=$?
echo "deploy_gpu exit $rc"
pack_state "$state" "$out" || { echo "packing $state failed" >&2; (( rc )) || rc=1; }
du -sh "$state"; ls -la "$out"; tail -c 1500 "$out/chunk.json"
exit "$rc"
