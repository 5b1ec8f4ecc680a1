#!/usr/bin/env bash
# What a benchmarks/game_ab.py folder needs to be continued on another machine (`--resume`):
# each run's command.json, metrics.jsonl, train.log and newest checkpoint pair, as 15 MiB tar
# parts with a sha256 manifest. A fused privileged pair is ~18 MB: two runs and .whl_train fit
# one call's 64 MiB carry; four runs (~73 MB) do not, so continue those on the warm machine,
# whose /tmp keeps the folder, or carry two of them (game_ab_issue26.sh's ONLY).
#   bash benchmarks/ab_state.sh pack AB_DIR OUT_DIR [RUN ...]  -> OUT_DIR/ab_state.tar.partNN, ab_state.sha256
#                                                    (RUN: a run folder's name; default every run)
#   bash benchmarks/ab_state.sh unpack FROM_DIR AB_DIR   every part the manifest names, unchanged, or nothing
# AB_DIR's own name is kept inside the parts: unpack refuses parts of a folder of another name.
set -euo pipefail
mode=${1:?pack or unpack} from=${2:?} to=${3:?}
shift 3
case $mode in
  pack)
    [[ -d $from ]] || { echo "no folder $from" >&2; exit 1; }
    parent=$(cd "$(dirname "$from")" && pwd) name=$(basename "$from")
    list=$(mktemp)
    trap 'rm -f "$list"' EXIT
    runs=()
    if (($#)); then
      for r in "$@"; do
        [[ -d $parent/$name/$r ]] || { echo "$from has no run $r" >&2; exit 1; }
        runs+=("$parent/$name/$r/")
      done
    else
      runs=("$parent/$name"/*/)
    fi
    for run in "${runs[@]}"; do
      newest=$(ls "$run"checkpoints/iter-*.prey.ckpt 2>/dev/null | sort | tail -1) || true
      [[ -n $newest ]] || continue
      it=${newest##*/iter-} it=${it%%.*}
      run=${run%/} run=${run##*/}
      for f in command.json metrics.jsonl train.log checkpoints/iter-$it.predator.ckpt checkpoints/iter-$it.prey.ckpt; do
        [[ -f $parent/$name/$run/$f ]] && echo "$name/$run/$f"
        [[ -f $parent/$name/$run/$f.sha256 ]] && echo "$name/$run/$f.sha256"
      done >> "$list"
    done
    [[ -s $list ]] || { echo "$from holds no run with a checkpoint pair" >&2; exit 1; }
    mkdir -p "$to"
    rm -f "$to"/ab_state.tar.part* "$to"/ab_state.sha256
    tar -cf - -C "$parent" -T "$list" | split -b 15M -d - "$to/ab_state.tar.part"
    (cd "$to" && sha256sum ab_state.tar.part* > ab_state.sha256)
    echo "packed $(grep -c 'prey.ckpt$' "$list") run(s) of $from: $(wc -l < "$to/ab_state.sha256") part(s)," \
         "$(du -cb "$to"/ab_state.tar.part* | tail -1 | cut -f1) bytes"
    ;;
  unpack)
    [[ -f $from/ab_state.sha256 ]] || { echo "$from holds no ab_state.sha256" >&2; exit 1; }
    (cd "$from" && sha256sum --quiet -c ab_state.sha256) || { echo "$from: the parts do not match ab_state.sha256" >&2; exit 1; }
    name=$(basename "$to")
    inside=$(cat "$from"/ab_state.tar.part* | tar -tf - | cut -d/ -f1 | sort -u)
    [[ $inside == "$name" ]] || { echo "the parts hold $inside, not $name" >&2; exit 1; }
    mkdir -p "$(dirname "$to")"
    cat "$from"/ab_state.tar.part* | tar -xf - -C "$(dirname "$to")"
    echo "unpacked $(wc -l < "$from/ab_state.sha256") part(s) into $to"
    ;;
  *) echo "pack or unpack" >&2; exit 2 ;;
esac
