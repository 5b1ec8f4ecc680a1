#!/usr/bin/env bash
# A returned state that must outlive this checkout: a league hour or a fused run chained over
# several sessions (issue 26). Git-ignored folders (.gpu_runs/, .league_carry_*) go with a
# checkout, and on 2026-12-23 a new checkout lost the league's first 26 card minutes that way.
# So the state's parts go into the tree, committed, where the next session's checkout has them;
# and out of the tree again before any device call, since every tracked file travels with each
# call within its 64 MiB.
#   bash benchmarks/keep_state.sh keep NAME RETURNED_DIR   the manifest (one *.sha256) and the parts it
#        names -> benchmarks/runs/kept/NAME/, replacing the one kept before; then commit that folder
#   bash benchmarks/keep_state.sh take NAME DEST_DIR       benchmarks/runs/kept/NAME/ -> DEST_DIR (give a
#        git-ignored one, e.g. .gpu_runs/NAME), verified, and removed from the tree
#   bash benchmarks/keep_state.sh list
# A taken state that no new one replaced comes back with `git checkout -- benchmarks/runs/kept/NAME`.
# Afterwards: a league state -> bash benchmarks/league_carry.sh DEST_DIR (its carry folders);
# a fused A/B state (ab_state.sh's parts) -> carry DEST_DIR as game_ab_issue26.sh's RESUME_FROM.
set -euo pipefail
kept_root=benchmarks/runs/kept
manifest_of() {  # DIR -> its one *.sha256, or an error
  local found=("$1"/*.sha256)
  [[ -f ${found[0]} ]] || { echo "$1 holds no *.sha256 manifest" >&2; return 1; }
  (( ${#found[@]} == 1 )) || { echo "$1 holds ${#found[@]} manifests; one state a folder" >&2; return 1; }
  echo "${found[0]}"
}
verified() {  # DIR: every part its manifest names, unchanged
  local m
  m=$(manifest_of "$1") || return 1
  (cd "$1" && sha256sum --quiet -c "$(basename "$m")") || { echo "$1: the parts do not match $(basename "$m")" >&2; return 1; }
}
copy_state() {  # FROM TO: the manifest, the parts it names and the provenance files beside them
  local m name
  m=$(manifest_of "$1")
  mkdir -p "$2"
  cp "$m" "$2"/
  while read -r _ name; do cp "$1/$name" "$2/"; done < "$m"
  for name in chunk.json kept.txt; do [[ -f $1/$name ]] && cp "$1/$name" "$2/"; done
  return 0
}
case ${1:-} in
  keep)
    name=${2:?keep NAME RETURNED_DIR} from=${3:?keep NAME RETURNED_DIR}
    [[ $name =~ ^[A-Za-z0-9._-]+$ ]] || { echo "NAME: letters, digits, '.', '_' and '-' only" >&2; exit 1; }
    verified "$from"
    to=$kept_root/$name
    rm -rf "$to.new" && copy_state "$from" "$to.new"
    {
      echo "kept $(date -u +%FT%TZ) from $from"
      echo "parts: $(wc -l < "$(manifest_of "$to.new")"), $(du -cb "$to.new"/* | tail -1 | cut -f1) bytes"
    } > "$to.new/kept.txt"
    rm -rf "$to" && mv "$to.new" "$to"
    cat "$to/kept.txt"
    echo "now commit it: git add $to && git commit -m 'kept state $name'" \
         "(and take it out of the tree before the next device call: keep_state.sh take $name DEST)"
    ;;
  take)
    name=${2:?take NAME DEST_DIR} dest=${3:?take NAME DEST_DIR}
    from=$kept_root/$name
    [[ -d $from ]] || { echo "no kept state $name in $kept_root (keep_state.sh list)" >&2; exit 1; }
    verified "$from"
    rm -rf "$dest" && copy_state "$from" "$dest"
    verified "$dest"
    rm -rf "$from"
    if git rev-parse --is-inside-work-tree >/dev/null 2>&1 && ! git check-ignore -q "$dest"; then
      echo "WARNING: $dest is not git-ignored, so it travels with every device call: move it" >&2
    fi
    echo "$from -> $dest ($(du -sh "$dest" | cut -f1)), and out of the tree;" \
         "git checkout -- $from puts it back if no new state replaces it"
    ;;
  list)
    shopt -s nullglob
    for d in "$kept_root"/*/; do echo "$(basename "$d"): $(head -2 "$d/kept.txt" 2>/dev/null | paste -sd ' ')"; done
    ;;
  *)
    echo "usage: keep_state.sh keep NAME RETURNED_DIR | take NAME DEST_DIR | list" >&2
    exit 2
    ;;
esac
