#!/usr/bin/env bash
# The learners' update compiled ahead (learner.compile_ahead_for, which deploy sets from
# [actor_pool]) against the first batch compiling it, as each learner did before: a new league
# each way, each with an empty JAX compilation cache; the warm-up (deploy_gpu.py's: up to both
# learners' second publish) and the services' warm-up milestones from the supervisor log.
#   [PYTHON=python3] [PROFILE=benchmarks/league_rehearsal_cpu.toml] [ROUNDS=2] bash benchmarks/compile_ahead_ab.sh OUT_DIR
# On the card: after benchmarks/gpu_session.sh, PROFILE=gpu. Writes OUT_DIR/<arm>_<round>.json
# and .milestones.txt, and OUT_DIR/summary.txt.
set -uo pipefail
out=${1:?OUT_DIR}
py=${PYTHON:-python3}
mkdir -p "$out"
for round in $(seq 1 "${ROUNDS:-2}"); do
  for arm in ahead first_batch; do
    state=$(mktemp -d) cache=$(mktemp -d)
    sets=(--set "deploy.compilation_cache=$cache")
    [[ $arm == first_batch ]] && sets+=(--set "learner.compile_ahead_for=[]")
    "$py" benchmarks/deploy_gpu.py --profile "${PROFILE:-benchmarks/league_rehearsal_cpu.toml}" --seconds 5 \
      --state "$state" "${sets[@]}" > "$out/${arm}_$round.json" 2> "$out/${arm}_$round.log"
    grep -E "learner_(predator|prey): |actor_pool: actor w[0-9-]+: first rollout|evaluator compiled|started \(pid" \
      "$state/run/logs/supervisor.log" > "$out/${arm}_$round.milestones.txt"
    warmup=$("$py" -c "import json,sys; print(json.load(open(sys.argv[1])).get('warmup_s'))" "$out/${arm}_$round.json")
    echo "$arm round $round: warm-up ${warmup} s" | tee -a "$out/summary.txt"
    rm -rf "$state" "$cache"
  done
done
