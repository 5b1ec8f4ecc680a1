#!/usr/bin/env bash
# A returned state that must outlive this checkout: a league hour or a fused run chained over
# several sessions (issue 26). Git-ignored folders (.gpu_runs/, .league_carry_*) and the folder
# a call's files land in go with a checkout: on 2026-12-23 a new checkout lost the league's
# first 26 card minutes that way, and on 2026-12-24 an environment restart lost two chunks
# that were to be kept after the chain. So `keep` commits the state at once (benchmarks/bank.sh),
# straight into the branch and not onto disk, since every tracked file on disk travels with
# each device call within its 64 MiB. It is safe between two calls on one warm machine.
#   bash benchmarks/keep_state.sh keep NAME RETURNED_DIR   the manifest (one *.sha256), the parts it
#        names and chunk.json -> a commit holding benchmarks/runs/kept/NAME/, replacing the one
#        kept before (and taking an older copy of it off disk)
#   bash benchmarks/keep_state.sh take NAME DEST_DIR       the kept state -> DEST_DIR (give a
#        git-ignored one, e.g. .gpu_runs/NAME), verified, and not left on disk in the tree
#   bash benchmarks/keep_state.sh list                     what the branch keeps
# `git checkout -- benchmarks/runs/kept/NAME` puts a kept state on disk, should it be wanted there.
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
  keep | take | list) ;;
  *)
    echo "usage: keep_state.sh keep NAME RETURNED_DIR | take NAME DEST_DIR | list" >&2
    exit 2
    ;;
esac
here=$(cd "$(dirname "$0")" && pwd)
top=$(git rev-parse --show-toplevel 2>/dev/null) || { echo "keep_state.sh keeps states in git: run it in a checkout" >&2; exit 1; }
[[ -n ${3:-} ]] && set -- "$1" "$2" "$(realpath -m -- "$3")"  # the folder as given, before the cd
cd "$top"
case $1 in
  keep)
    name=${2:?keep NAME RETURNED_DIR} from=${3:?keep NAME RETURNED_DIR}
    [[ $name =~ ^[A-Za-z0-9._-]+$ ]] || { echo "NAME: letters, digits, '.', '_' and '-' only" >&2; exit 1; }
    verified "$from"
    to=$kept_root/$name
    staging=$(mktemp -d)
    trap 'rm -rf "$staging"' EXIT
    copy_state "$from" "$staging/$name"
    {
      echo "kept $(date -u +%FT%TZ) from $from"
      echo "parts: $(wc -l < "$(manifest_of "$staging/$name")"), $(du -cb "$staging/$name"/* | tail -1 | cut -f1) bytes"
    } > "$staging/$name/kept.txt"
    bash "$here/bank.sh" "$staging/$name" "$to" "kept state $name ($(sed -n 2p "$staging/$name/kept.txt"))"
    [[ -e $to ]] && rm -rf "$to" && echo "an older copy of $to was on disk: taken off (the commit has the new one)"
    cat "$staging/$name/kept.txt"
    ;;
  take)
    name=${2:?take NAME DEST_DIR} dest=${3:?take NAME DEST_DIR}
    from=$kept_root/$name
    if [[ ! -d $from ]]; then
      git cat-file -e "HEAD:$from" 2>/dev/null || { echo "no kept state $name in $kept_root (keep_state.sh list)" >&2; exit 1; }
      git checkout HEAD -- "$from"
    fi
    verified "$from"
    rm -rf "$dest" && copy_state "$from" "$dest"
    verified "$dest"
    rm -rf "$from"
    if [[ $dest == "$top"/* ]] && ! git check-ignore -q "$dest"; then
      echo "WARNING: $dest is not git-ignored, so it travels with every device call: move it" >&2
    fi
    echo "$name -> $dest ($(du -sh "$dest" | cut -f1)); not on disk in the tree, still in the branch"
    ;;
  list)
    while read -r d; do
      echo "$(basename "$d"): $(git show "HEAD:$d/kept.txt" 2>/dev/null | head -2 | paste -sd ' ')"
    done < <(git ls-tree -d --name-only "HEAD:$kept_root/" 2>/dev/null | sed "s|^|$kept_root/|")
    ;;
esac
