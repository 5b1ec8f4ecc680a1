#!/usr/bin/env bash
# Issue 26's first A/B of the game's settings (benchmarks/game_ab.py): arms of the fused trainer
# side by side on one card, flat arena, privileged, 2048 envs each, every first episode at a
# random step. Eight runs per device call, after benchmarks/gpu_session.sh:
#   [SEEDS="0 1"] [EVAL_RESERVE_S=130] bash benchmarks/game_ab_issue26.sh quick|pair|c|a|b|all OUT_DIR [BUDGET_S] [MAX_ITERATIONS]
# Set a: baseline, lambda 0.5, std cap 1.2, the combination (lambda 0.5, DC motor, std cap,
# collision termination). Set b: lambda 0.25, IsaacLab's DC motor, collision termination, a 15 m
# arena. a and b run seeds 0 and 1 (4 arms x 2 seeds); all runs the eight arms once per seed in
# SEEDS (default 0); quick runs baseline, lambda 0.25, the DC motor and their combination with the std cap
# (seeds in SEEDS, default 0): four runs, each with twice the share of the card that all gives;
# pair runs only the baseline and that combination (for a call with less device time left). MAX_ITERATIONS: another call's common iteration, so that calls compare at
# equal iterations. OUT_DIR/ab_<set>_s<seeds>.tar.gz holds every run's metrics, outcomes and logs
# (no checkpoints).
set -uo pipefail
set_name=$1 out=$2 budget=${3:-545} iterations=${4:-100000}
seeds=${SEEDS:-}
both() {  # KEY=VALUE for both roles' reward weights
  echo "env.reward.predator.$1 env.reward.prey.$1"
}
motor="env.actuators.kp=25.0 env.actuators.torque_limit_nm=[23.5,23.5,23.5] env.actuators.velocity_limit_rad_s=30.0"
# shellcheck disable=SC2046,SC2086
set_a=(--arm baseline
       --arm lambda_0.5 $(both instinct_lambda_s_per_m=0.5)
       --arm std_cap_1.2 ppo.max_action_std=1.2
       --arm combined $(both instinct_lambda_s_per_m=0.5) $motor ppo.max_action_std=1.2 env.collision_termination=true)
# shellcheck disable=SC2046,SC2086
set_b=(--arm lambda_0.25 $(both instinct_lambda_s_per_m=0.25)
       --arm isaaclab_motor $motor
       --arm collision_termination env.collision_termination=true
       --arm arena_15m env.arena.half_size_m=7.5)
# shellcheck disable=SC2046,SC2086
set_pair=(--arm baseline
          --arm combined_0.25 $(both instinct_lambda_s_per_m=0.25) $motor ppo.max_action_std=1.2)
# shellcheck disable=SC2046,SC2086
set_quick=(--arm baseline
           --arm lambda_0.25 $(both instinct_lambda_s_per_m=0.25)
           --arm isaaclab_motor $motor
           --arm combined_0.25 $(both instinct_lambda_s_per_m=0.25) $motor ppo.max_action_std=1.2)
# Set c (after quick showed the baseline's predator winning ~97% and lambda 0.25 keeping both
# robots from learning to run): help the prey alone, or widen the arena.
# shellcheck disable=SC2046,SC2086
set_c=(--arm prey_lambda_0.5 env.reward.prey.instinct_lambda_s_per_m=0.5
       --arm prey_instinct_14 env.reward.prey.instinct=14.0
       --arm lambda_0.5 $(both instinct_lambda_s_per_m=0.5)
       --arm arena_15m env.arena.half_size_m=7.5)
case $set_name in
  quick) arms=("${set_quick[@]}") seeds=${seeds:-0} ;;
  pair) arms=("${set_pair[@]}") seeds=${seeds:-0} ;;
  c) arms=("${set_c[@]}") seeds=${seeds:-0} ;;
  a) arms=("${set_a[@]}") seeds=${seeds:-0 1} ;;
  b) arms=("${set_b[@]}") seeds=${seeds:-0 1} ;;
  all) arms=("${set_a[@]}" "${set_b[@]}") seeds=${seeds:-0} ;;
  *) echo "set quick, pair, c, a, b or all" >&2; exit 2 ;;
esac
tag="${set_name}_s${seeds// /}"
# shellcheck disable=SC2086
python3 benchmarks/game_ab.py --out "/tmp/ab_$tag" --budget-s "$budget" --eval-reserve-s "${EVAL_RESERVE_S:-130}" \
  --num-envs 2048 --seeds $seeds --mps \
  --max-iterations "$iterations" --common env.random_episode_start=true "${arms[@]}" \
  --pack "$out/ab_$tag.tar.gz"
