#!/usr/bin/env bash
# Issue 26's first A/B of the game's settings: eight arms of the fused trainer side by side on one
# card (benchmarks/game_ab.py), flat arena, privileged, 2048 envs each, every first episode at a
# random step. One device call per seed, after benchmarks/gpu_session.sh:
#   bash benchmarks/game_ab_issue26.sh SEED OUT_DIR [BUDGET_S] [MAX_ITERATIONS]
# OUT_DIR/ab_s<SEED>.tar.gz holds every run's metrics, outcomes and logs (no checkpoints).
set -uo pipefail
seed=$1 out=$2 budget=${3:-545} iterations=${4:-100000}
both() {  # KEY=VALUE for both roles' reward weights: env.reward.{predator,prey}.KEY=VALUE
  echo "env.reward.predator.$1 env.reward.prey.$1"
}
motor="env.actuators.kp=25.0 env.actuators.torque_limit_nm=[23.5,23.5,23.5] env.actuators.velocity_limit_rad_s=30.0"
# shellcheck disable=SC2046
python3 benchmarks/game_ab.py --out "/tmp/ab_s$seed" --budget-s "$budget" --num-envs 2048 --seeds "$seed" --mps \
  --max-iterations "$iterations" --common env.random_episode_start=true \
  --arm baseline \
  --arm lambda_0.5 $(both instinct_lambda_s_per_m=0.5) \
  --arm lambda_0.25 $(both instinct_lambda_s_per_m=0.25) \
  --arm isaaclab_motor $motor \
  --arm std_cap_1.2 ppo.max_action_std=1.2 \
  --arm collision_termination env.collision_termination=true \
  --arm arena_15m env.arena.half_size_m=7.5 \
  --arm combined $(both instinct_lambda_s_per_m=0.5) $motor ppo.max_action_std=1.2 env.collision_termination=true \
  --pack "$out/ab_s$seed.tar.gz"
