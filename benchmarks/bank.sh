#!/usr/bin/env bash
# Commit what a device call returned, at once, without putting it in the working tree.
#   bash benchmarks/bank.sh RETURNED_DIR REPO_PATH [MESSAGE]
# Every plain file in RETURNED_DIR (two folders down at most, as a call returns them) becomes
# REPO_PATH/<same relative path> in a new commit on the current branch, replacing whatever
# REPO_PATH held. The working tree is left as it is, so the files do not travel with the next
# device call (every tracked file on disk does, within 64 MiB), and the index gets the same
# entries, so `git status` shows them as not on disk rather than as staged deletions.
# `git checkout -- REPO_PATH` puts them on disk when they are wanted there.
# Why: the folder a call's files land in, and git-ignored folders, go with a checkout. On
# 2026-12-24 an environment restart lost two league chunks (18 card minutes) that had come
# back but were kept only after the chain ended, with benchmarks/runs moved out of the tree.
set -euo pipefail
from=${1:?RETURNED_DIR REPO_PATH [MESSAGE]} to=${2:?RETURNED_DIR REPO_PATH [MESSAGE]}
message=${3:-"returned: $to"}
[[ -d $from ]] || { echo "$from is not a folder" >&2; exit 1; }
top=$(git rev-parse --show-toplevel 2>/dev/null) || { echo "not inside a git checkout" >&2; exit 1; }
to=${to%/}
[[ $to =~ ^[A-Za-z0-9._/-]+$ && $to != /* && ! $to =~ (^|/)\.\.?(/|$) ]] \
  || { echo "REPO_PATH: a relative path inside the repo, letters, digits, '.', '_', '-' and '/' only" >&2; exit 1; }
from=$(cd "$from" && pwd)
mapfile -d '' files < <(cd "$from" && find . -mindepth 1 -maxdepth 3 -type f -print0 | sort -z)
(( ${#files[@]} > 0 )) || { echo "$from holds no files" >&2; exit 1; }
cd "$top"
branch=$(git symbolic-ref -q HEAD) || { echo "HEAD is detached: check out a branch first" >&2; exit 1; }
head=$(git rev-parse -q --verify HEAD || true)  # empty on a branch with no commit yet

banked_into_index() {  # the index in use: REPO_PATH's entries replaced by the banked ones, whatever the disk holds
  git ls-files -z -- "$to" | git update-index -z --force-remove --stdin
  local e
  for e in "${entries[@]}"; do git update-index --add --cacheinfo "$e"; done
}
entries=()
for f in "${files[@]}"; do
  rel=${f#./}
  [[ $rel =~ ^[A-Za-z0-9._/-]+$ ]] || { echo "refused: file name $(printf %q "$rel")" >&2; exit 1; }
  entries+=("100644,$(git hash-object -w -- "$from/$rel"),$to/$rel")
done

# The commit: HEAD's tree with REPO_PATH replaced, built in an index of its own so that what
# is staged in the real one stays out of it.
scratch=$(mktemp)
trap 'rm -f "$scratch"' EXIT
export GIT_INDEX_FILE=$scratch
if [[ -n $head ]]; then git read-tree "$head"; else git read-tree --empty; fi
banked_into_index
tree=$(git write-tree)
unset GIT_INDEX_FILE
commit=$(git commit-tree "$tree" ${head:+-p "$head"} -m "$message")
git update-ref -m "bank: $to" "$branch" "$commit" "$head"  # fails if HEAD moved meanwhile

banked_into_index  # the real index too, so that git status shows the files as not on disk
bytes=$(cd "$from" && du -cb "${files[@]}" | tail -1 | cut -f1)
echo "banked ${#files[@]} file(s), $bytes bytes: $to in $(git rev-parse --short "$commit") ($message)"
if [[ -e $to ]]; then
  echo "NOTE: $to is on disk too and now differs from the commit: git checkout -- $to takes the banked files" >&2
else
  echo "not on disk (it would travel with each device call); git checkout -- $to puts it there"
fi
