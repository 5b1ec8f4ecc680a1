#!/usr/bin/env bash
# Here, between device calls: lay out a league chunk's returned state (league.tar.partNN and
# league.sha256, from benchmarks/league_chunk.sh) into folders that each fit one call's 64 MiB
# beside the working tree (which every call sends), the first beside the wheels too, and print
# the calls that take them to one warm machine:
#   bash benchmarks/league_carry.sh RETURNED_DIR [WHEELS_DIR]     (WHEELS_DIR default .whl_league)
# Writes .league_carry_1/, .league_carry_2/, ... (git-ignored), replacing earlier ones.
# Git-ignored folders go with a checkout: right after each call, keep what it returned with
# `bash benchmarks/keep_state.sh keep league RETURNED_DIR` (committed at once, not put on disk)
# and the rest of its files with `bash benchmarks/bank.sh RETURNED_DIR benchmarks/runs/...`;
# a later session takes the state with `keep_state.sh take league .gpu_runs/league_kept`.
set -euo pipefail
from=${1:?RETURNED_DIR} wheels=${2:-.whl_league}
limit=$((64 * 1024 * 1024))
[[ -f $from/league.sha256 ]] || { echo "$from holds no league.sha256" >&2; exit 1; }
(cd "$from" && sha256sum --quiet -c league.sha256) || { echo "$from: the parts do not match league.sha256" >&2; exit 1; }
[[ -d $wheels ]] || { echo "no $wheels: python3 benchmarks/gpu_wheels.py league" >&2; exit 1; }
rm -rf .league_carry_*
# Every call also sends the working tree (tracked files, and untracked ones git does not ignore)
# as it is on disk: a tracked file deleted from it (keep_state.sh take) is not sent.
tree=0
if git rev-parse --is-inside-work-tree >/dev/null 2>&1; then
  while IFS= read -r -d '' f; do
    [[ -f $f ]] && tree=$((tree + $(stat -c %s "$f")))
  done < <(git ls-files -z -c -o --exclude-standard)
fi
used=$(( $(du -cb "$wheels"/*.whl | tail -1 | cut -f1) + tree ))
n=1
mkdir -p .league_carry_1 && cp "$from/league.sha256" .league_carry_1/
used=$((used + $(stat -c %s "$from/league.sha256")))
for part in "$from"/league.tar.part*; do
  size=$(stat -c %s "$part")
  if (( used + size > limit )); then
    n=$((n + 1)) used=$tree
    mkdir -p ".league_carry_$n"
  fi
  cp "$part" ".league_carry_$n/"
  used=$((used + size))
done
echo "$n call(s), each within ~30 s of the last, on one warm machine:"
if (( n > 1 )) && [[ -d benchmarks/runs ]]; then
  # The evidence under benchmarks/runs is most of the tree and nothing on the card reads it.
  runs=$(du -sb benchmarks/runs | cut -f1)
  echo "  (the tree is $((tree / 1048576)) MiB, benchmarks/runs $((runs / 1048576)) MiB of it: fewer calls may do" \
       "with it off disk. Only once git status shows nothing uncommitted under it: rm -rf benchmarks/runs," \
       "and git checkout -- benchmarks/runs after; bank.sh commits returned files meanwhile)"
fi
echo "  1. carry $wheels .league_carry_1:"
echo "     WHEELS=$wheels bash benchmarks/gpu_session.sh \$OUT && bash benchmarks/league_chunk.sh receive .league_carry_1"
for ((k = 2; k <= n; k++)); do
  echo "  $k. carry .league_carry_$k: bash benchmarks/league_chunk.sh receive .league_carry_$k"
done
echo "  then (the last receive's call may run it too): export PYTHONPATH=/tmp/site:\$PWD PYTHONUNBUFFERED=1 && bash benchmarks/league_chunk.sh \$OUT SECONDS"
