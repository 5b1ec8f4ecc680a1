#!/usr/bin/env bash
# Issue 26's A/B of the game's settings (benchmarks/game_ab.py): arms of the fused trainer side
# by side on one card, flat arena, privileged, 2048 envs each, every first episode at a random
# step. After benchmarks/gpu_session.sh:
#   [SEEDS="0 1"] [EVAL_RESERVE_S=130] bash benchmarks/game_ab_issue26.sh SET OUT_DIR [BUDGET_S] [MAX_ITERATIONS]
# SET (the arms are below; each set runs its arms once per seed in SEEDS):
#   quick, c, d  four arms, SEEDS default 0: four runs a call (what a 530 s call fits at ~190
#                iterations; quick and c ran on 2026-12-21, RESULTS.md);
#   pair, e      two arms, for a call with less device time left;
#   f, g         four arms against the capped default, SEEDS default 0 (g: the predator's finish);
#   h            three arms against the capped default: rl_games' bounds loss on the action means;
#   i            four arms against the capped default: a catch worth more than the chase it ends;
#   j            two arms, catches between set i's 5000 and the default 50;
#   k            two arms: catch 500, and catch 5000 with the sparse head's advantage capped;
#   l            two arms: catch 500 with the fixed and with the KL-adaptive learning rate;
#   m            two arms, SEEDS default "0 1": the league's game (catch 500, adaptive rate) with
#                eq. 15's head-first factor on gain and loss (the paper) and on the gain only;
#   n            three arms, SEEDS default "0 1": set m's two and `finish_only`, a predator paid
#                nothing for a swinging gap or for the episode going on (linear instinct, gain
#                gate, no baseline, no clip);
#   o            two arms, SEEDS default "0 1": finish_only with a fall that costs what a catch pays,
#                and finish_only with the predator's baseline back (set n's finish_only fell);
#   p            two arms, SEEDS default "0 1": set o's finish_alive beside the league's game
#                (catch_500_adaptive), in one call;
#   a, b         four arms, SEEDS default "0 1": eight runs a call, each with half the card;
#   all          a's and b's eight arms, SEEDS default 0.
#   league_baseline  item 5: the same-era fused trainer in the league's game (the gpu profile's
#                defaults) and batch: run it with NUM_ENVS=8192 (2 x 4096 an update), alone on the
#                card, and continue it with KEEP_STATE / RESUME_FROM up to the league's env-steps
#                (MAX_ITERATIONS = env-steps / (8192 x 32)). LEAGUE_SET="SECTION.KEY=VALUE ...": the
#                league's own overrides (league_chunk.sh's, its state's league_set.txt), given to the
#                run as well, so that the baseline plays the league's game; the run then refuses to
#                resume with other ones (game_ab.py compares the overrides).
# NUM_ENVS: envs per run (default 2048).
# MAX_ITERATIONS: another call's common iteration, so that calls compare at equal iterations.
# OUT_DIR/ab_<set>_s<seeds>.tar.gz holds every run's metrics, outcomes and logs (no checkpoints).
# To continue runs in a later call (game_ab.py --resume; the same set, seeds and arms):
# RESUME=1 on the machine that ran them (its /tmp keeps them), or RESUME_FROM=DIR with the parts
# that KEEP_STATE=1 left in OUT_DIR (benchmarks/ab_state.sh; two runs fit one call's carry:
# copy ab_state.* into the git-ignored .ab_state/ here, then carry .whl_train and .ab_state with
# RESUME_FROM=.ab_state).
# ONLY="ARM ..." keeps the named arms of the set.
# CATCH_INCENTIVE_ENVS: after the episodes, benchmarks/catch_incentive.py on each run's pair with this
# many lanes (the predator's value near the prey against what a catch pays; default 0, off). It
# compiles its own rollout after the episodes: give it 128 with EVAL_RESERVE_S=200 in the call that
# ends a set's runs (set i's), not in the calls before, whose training it would shorten.
# JAX's compilation cache (JAX_COMPILATION_CACHE_DIR, default /tmp/jaxcache) comes back as
# OUT_DIR/jax_cache.partNN.tar (benchmarks/jax_cache.py), CACHE_PARTS files of 15 MiB at most
# (default 2; 0 with KEEP_STATE, whose parts take the rest of the 8 files a call returns). Copy
# them into the git-ignored .jax_cache_gpu/ here and carry it: gpu_session.sh unpacks it, and a
# cold machine skips most of its compile (~140 s to the first iteration cold, ~45 s warm).
set -uo pipefail
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jaxcache}
set_name=$1 out=$2 budget=${3:-545} iterations=${4:-100000}
seeds=${SEEDS:-}
arm_names() {  # the NAME after each --arm of an arms list
  local prev= word
  for word in "$@"; do [[ $prev == --arm ]] && echo "$word"; prev=$word; done
}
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
# Set d (after quick and c: in every uncapped run the losing role's action std climbs to 2.4-3.0
# while the winner's stays ~1.7). Our actions are clipped at +-1, so noise past the clip costs
# nothing and the entropy bonus wins; IsaacLab (the paper's stack) does not clip the policy's
# actions (RslRlOnPolicyRunnerCfg.clip_actions = None), so there the reward's penalties see them.
# Stop the climb with the cap, alone and with prey instinct 14 (the one arm where both ran); or
# unclip the actions (action_clip 100: the joint targets still stop at the joint ranges); or
# take the bonus's pull away: with a reward that says nothing about the noise, Adam lets
# entropy_coef 0.01 grow log std by 0.0016-0.0024 an update (256-1024 envs), faster with more
# envs, while 0.001 lets it shrink (benchmarks/std_drift.py, RESULTS.md).
# shellcheck disable=SC2046,SC2086
set_d=(--arm std_cap_1.2 ppo.max_action_std=1.2
       --arm no_action_clip env.actuators.action_clip=100.0
       --arm entropy_0.001 ppo.entropy_coef=0.001
       --arm prey14_std_cap env.reward.prey.instinct=14.0 ppo.max_action_std=1.2)
# Set e, two arms: IsaacLab's DC motor with unclipped actions (the paper's Go2 both ways), and
# prey instinct 14 with the small bonus instead of the cap.
# shellcheck disable=SC2046,SC2086
set_e=(--arm isaaclab_like $motor env.actuators.action_clip=100.0
       --arm prey14_entropy_0.001 env.reward.prey.instinct=14.0 ppo.entropy_coef=0.001)
# Sets quick to e were written when the std was uncapped by default; they keep that default
# (`uncapped` below). Set f is against the capped default that set d picked (2026-12-22): there the
# std sits at the cap all run long, both roles run and the prey wins 47% and 60% at iteration
# 400, but 13-21% of episodes end in a fall, at 1.6-2.0 m/s (the paper: 10%, 0.66-0.72 m/s).
# Fewer falls: a lower cap, a smaller bonus (so the std can fall below the cap), or IsaacLab's
# motor (less speed headroom); and the uncapped default again, to 400 iterations this time.
# shellcheck disable=SC2046,SC2086
set_f=(--arm uncapped ppo.max_action_std=inf
       --arm std_cap_1.0 ppo.max_action_std=1.0
       --arm capped_entropy_0.003 ppo.entropy_coef=0.003
       --arm capped_isaaclab_motor $motor)
# Set g, against the capped default (2026-12-23, after the league's first 21 minutes): between
# updates 500 and 729 the league's predator ran faster and caught less, against both preys, and
# its final prey survives by sidestepping a predator that cannot brake. Charging past pays the
# predator e^(lambda c) - 1 = 6.4 a unit of weight while closing and costs 0.86 while opening, and
# the catch (50 x (T - t) / T) falls below that dense return by mid-episode. Aimed at the finish:
# no `1 +` baseline for the predator (it is no longer paid for the episode going on), a catch
# three times the paper's, and lambda 0.5 with the cap (0.25 and 0.5 ran only uncapped).
# shellcheck disable=SC2046,SC2086
set_g=(--arm capped
       --arm predator_no_baseline env.reward.predator.instinct_baseline=0.0
       --arm catch_150 env.reward.predator.catch=150.0
       --arm capped_lambda_0.5 $(both instinct_lambda_s_per_m=0.5))
# Set h, against the capped default (2026-12-24): 58-81% of every policy's action-mean components
# sit past the env's clip at 1 and drift outward with training (benchmarks/action_bounds.py; the
# league's prey 741: median |mean| 2.4, max 14.5), where a mean moves PPO's ratio and nothing the
# robot does; the league's prey ran away at update 820. rl_games' bounds loss pulls means past
# 1.1 back (ppo.bounds_loss_coef); 0.01 and 0.001 of the sum over 12 joints of (|mean| - 1.1)^2,
# about 20 at the current medians. Three arms: SEEDS="0 1" makes six runs, fewer than sets a and b run a call.
set_h=(--arm capped
       --arm bounds_0.01 ppo.bounds_loss_coef=0.01
       --arm bounds_0.001 ppo.bounds_loss_coef=0.001)
# Set i, against the capped default (2026-12-24, benchmarks/catch_incentive.py on the league's
# 1298 / 1290): a catch ends the predator's reward stream, which is never negative (the `1 +`
# baseline, and only_positive_rewards clips the dense part at 0), and pays it catch x dt x (T-t)/T:
# 50 x 0.02 x ~0.5 = 0.5. Its critic values going on at 28-30 where it is 0.55-1.0 m from the prey,
# 57-60 times the catch; it spent 16% of its steps there and caught 3 times in 128 episodes. Make
# the catch worth more than the chase: 5000 pays 100 x (T-t)/T; without the baseline the chase is
# worth less, so 2500 (50 x (T-t)/T) may do; or every sparse event at the paper's Appendix B
# weight paid once rather than per second (x 50 = 1 / dt: catch 50, survival 50, caught -10,
# safe zone 1000, falls -10 per event). Read each arm's actor KL and clip fraction beside its
# outcomes: one optimiser clips actor and critic by one global norm (as rsl_rl does), so a larger
# sparse return (a larger value loss) also shortens the actor's steps.
# shellcheck disable=SC2046,SC2086
set_i=(--arm capped
       --arm catch_5000 env.reward.predator.catch=5000.0
       --arm catch_2500_no_baseline env.reward.predator.catch=2500.0 env.reward.predator.instinct_baseline=0.0
       --arm sparse_per_event env.reward.predator.catch=2500.0 env.reward.predator.fall=-500.0
             env.reward.prey.caught=-500.0 env.reward.prey.survival=2500.0 env.reward.prey.safe_zone=50000.0
             env.reward.prey.fall=-500.0)
# Set j, after set i's first two arms (2026-12-24, H100, two seeds to iteration 380): catch 5000
# (100 an event) left the predator standing (0.22-0.36 m/s, prey win 97-99%): its advantages are
# summed over the heads and then normalised together (as rsl_rl does), so rare catches worth 100
# swamp the chase's dense signal. Between 50 (the default) and 5000: where does the catch outweigh
# the chase (the capped predator's V near the prey was 12-16 at 380) and the predator still learn?
set_j=(--arm catch_500 env.reward.predator.catch=500.0
       --arm catch_1500 env.reward.predator.catch=1500.0)
# Set k, after sets i and j: is it the scale of the summed advantage that stops the predator
# learning? `ppo.advantage_std_caps` turns the sparse head's advantage down to the shaping head's
# std before the heads are summed (a quieter head is left alone), so catch 5000 keeps its rare
# large credit without drowning the chase. Beside it catch 500, which learned at set j's pace,
# continued to iteration ~380 to read its V / catch. Compare with set i's `capped` (same seeds).
set_k=(--arm catch_500 env.reward.predator.catch=500.0
       --arm catch_5000_sparse_cap env.reward.predator.catch=5000.0 'ppo.advantage_std_caps=[1.0,inf]')
# Set l, after set k (2026-12-24, H200, two seeds to 360) and the catch-500 league's first chunk:
# catch 500 learned the chase at the control's pace or faster and caught 874 and 932 of the
# episodes that ended (V / catch 1.35-1.45, from 26 and 18 in the control); the cap let catch
# 5000 learn to run (0.22 -> 1.5-1.9 m/s). In the league the prey then ran away under a fixed
# rate (per-update KL 0.05 -> 7.8 over updates 273-299, target_kl notwithstanding: one step
# already moved it that far). rsl_rl's KL-adaptive rate (ppo.learning_rate_schedule) slows the
# steps where that happens; does it learn the chase as fast where it does not?
set_l=(--arm catch_500 env.reward.predator.catch=500.0
       --arm catch_500_adaptive env.reward.predator.catch=500.0 ppo.learning_rate_schedule=adaptive)
# Set m, after the catch-500 adaptive league's chunks 3-5 (2026-12-25): its prey ran backwards
# 96% of its moving time and its predator 35-41% (benchmarks/heading.py). eq. 15's head-first
# factor a also scales a loss, so a = 0 (backwards) pays the baseline whatever the gap does. Does
# gating the gain only (env.reward.head_first_gates = "gain") make both face their way, in the
# league's own game?
catch_500_adaptive=(--arm catch_500_adaptive env.reward.predator.catch=500.0 ppo.learning_rate_schedule=adaptive)
set_m=("${catch_500_adaptive[@]}"
       --arm gain_gate env.reward.predator.catch=500.0 ppo.learning_rate_schedule=adaptive
       env.reward.head_first_gates=gain)
# Set n, set m with a third arm (2026-12-25, the catch-500 adaptive league's chunks 6-8): over the
# hour's last 1125 s the live pair settled at prey win 0.90 while both fell to the bottom of the
# league's ratings; the predator's critic valued going on at 6.7 catches near the prey and more
# the farther it was (benchmarks/catch_incentive.py). Eq. 15 pays a swinging gap: closing at 2 m/s
# pays e^2 - 1 = 6.4, opening costs at most 0.86, nothing with the back turned, and the `1 +`
# baseline and the non-negative clip pay the predator for the episode going on. `finish_only`
# takes every one of those away from the predator: the linear instinct, the gate on the gain only,
# no baseline, no clip (both roles: the clip is one switch). Three arms, SEEDS="0 1": six runs.
# finish_game: finish_only's game but for the predator's baseline (set o varies it and the fall).
finish_game="env.reward.predator.catch=500.0 ppo.learning_rate_schedule=adaptive env.reward.head_first_gates=gain
             env.reward.instinct_progress=linear env.reward.only_positive_rewards=false"
# shellcheck disable=SC2206
set_n=("${set_m[@]}" --arm finish_only $finish_game env.reward.predator.instinct_baseline=0.0)
# Set o (2026-12-25, set n on an H100): `finish_only` made the predator fall in 1024 and 1023 of
# 1024 whole episodes on both seeds by iteration 190. With no baseline and no clip its every step
# pays about -0.063 (regularization -0.042, instinct -0.022), ~6.3 over gamma 0.99's horizon, and
# eq. 16's fall (-10, 0.2 an event) ends that for much less. Two ways to make going on worth more
# than falling: a fall that costs what a catch pays (`finish_fall`, 500: 10 an event), or the
# `1 +` baseline back without the clip (`finish_alive`, ~0.14 a step; the swing still nets a loss
# under the linear instinct). SEEDS default "0 1": four runs.
# shellcheck disable=SC2206
finish_alive=(--arm finish_alive $finish_game env.reward.predator.instinct_baseline=1.0)
# shellcheck disable=SC2206
set_o=(--arm finish_fall $finish_game env.reward.predator.instinct_baseline=0.0 env.reward.predator.fall=-500.0
       "${finish_alive[@]}")
# Set p (2026-12-25, set o on an H200, both seeds to iteration 132): both arms kept the predator on
# its feet. `finish_fall`'s predator then caught 96% of decided episodes; `finish_alive`'s prey won
# 0.78 (0.76-0.80), both roles at 0.56-0.62 m/s, and its prey ran (0.5-0.9 m/s in both arms; 0.3 in
# set n's league game). Set o held no control, and in set n the league's game turned to the predator
# between iterations 100 and 160. Set p runs `finish_alive` beside the league's game on the same
# seeds in one call, to ~190, then on with RESUME=1 to ~360. SEEDS default "0 1": four runs.
set_p=("${catch_500_adaptive[@]}" "${finish_alive[@]}")
read -ra league_set <<< "${LEAGUE_SET:-}"  # its words, as league_chunk.sh splits them (no globbing)
league_set_checked() {  # the deploy profile's other sections mean nothing to the fused trainer
  local word
  for word in "${league_set[@]}"; do
    [[ $word == env.*=* || $word == ppo.*=* ]] || {
      echo "LEAGUE_SET: $word: the baseline takes the league's env.* and ppo.* overrides only" >&2; return 1; }
  done
}
set_league_baseline=(--arm same_era "${league_set[@]}")
uncapped=(ppo.max_action_std=inf)
case $set_name in
  quick) arms=("${set_quick[@]}") seeds=${seeds:-0} ;;
  pair) arms=("${set_pair[@]}") seeds=${seeds:-0} ;;
  c) arms=("${set_c[@]}") seeds=${seeds:-0} ;;
  d) arms=("${set_d[@]}") seeds=${seeds:-0} ;;
  e) arms=("${set_e[@]}") seeds=${seeds:-0} ;;
  f) arms=("${set_f[@]}") seeds=${seeds:-0} uncapped=() ;;
  g) arms=("${set_g[@]}") seeds=${seeds:-0} uncapped=() ;;
  h) arms=("${set_h[@]}") seeds=${seeds:-0} uncapped=() ;;
  i) arms=("${set_i[@]}") seeds=${seeds:-0} uncapped=() ;;
  j) arms=("${set_j[@]}") seeds=${seeds:-0} uncapped=() ;;
  k) arms=("${set_k[@]}") seeds=${seeds:-0} uncapped=() ;;
  l) arms=("${set_l[@]}") seeds=${seeds:-0} uncapped=() ;;
  m) arms=("${set_m[@]}") seeds=${seeds:-0 1} uncapped=() ;;
  n) arms=("${set_n[@]}") seeds=${seeds:-0 1} uncapped=() ;;
  o) arms=("${set_o[@]}") seeds=${seeds:-0 1} uncapped=() ;;
  p) arms=("${set_p[@]}") seeds=${seeds:-0 1} uncapped=() ;;
  league_baseline) league_set_checked || exit 2; arms=("${set_league_baseline[@]}") seeds=${seeds:-0} uncapped=() ;;
  a) arms=("${set_a[@]}") seeds=${seeds:-0 1} ;;
  b) arms=("${set_b[@]}") seeds=${seeds:-0 1} ;;
  all) arms=("${set_a[@]}" "${set_b[@]}") seeds=${seeds:-0} ;;
  *) echo "set quick, pair, c, d, e, f, g, h, i, j, k, l, m, n, o, p, league_baseline, a, b or all" >&2; exit 2 ;;
esac
if [[ -n ${ONLY:-} ]]; then  # keep the named arms only: each --arm with its NAME and overrides
  kept=() keep=0 prev=
  for word in "${arms[@]}"; do
    if [[ $prev == --arm ]]; then
      keep=0
      for name in $ONLY; do [[ $word == "$name" ]] && keep=1; done
      ((keep)) && kept+=(--arm "$word")
    elif [[ $word != --arm ]] && ((keep)); then
      kept+=("$word")
    fi
    prev=$word
  done
  ((${#kept[@]})) || { echo "ONLY=$ONLY names no arm of set $set_name" >&2; exit 2; }
  arms=("${kept[@]}")
fi
tag="${set_name}_s${seeds// /}"
resume=()
if [[ -n ${RESUME_FROM:-} ]]; then
  bash benchmarks/ab_state.sh unpack "$RESUME_FROM" "/tmp/ab_$tag" || exit 1
  resume=(--resume)
elif [[ -n ${RESUME:-} ]]; then
  resume=(--resume)
fi
# shellcheck disable=SC2086
python3 benchmarks/game_ab.py --out "/tmp/ab_$tag" --budget-s "$budget" --eval-reserve-s "${EVAL_RESERVE_S:-130}" \
  --num-envs "${NUM_ENVS:-2048}" --seeds $seeds --mps "${resume[@]}" \
  --catch-incentive-envs "${CATCH_INCENTIVE_ENVS:-0}" \
  --max-iterations "$iterations" --common env.random_episode_start=true "${uncapped[@]}" "${arms[@]}" \
  --pack "$out/ab_$tag.tar.gz"
rc=$?
if [[ -n ${KEEP_STATE:-} ]]; then  # this call's runs only (the folder may hold more)
  runs=()
  for name in $(arm_names "${arms[@]}"); do
    for seed in $seeds; do runs+=("${name}_s$seed"); done  # game_ab.py's run folders
  done
  bash benchmarks/ab_state.sh pack "/tmp/ab_$tag" "$out" "${runs[@]}" || rc=1
fi
cache_parts=${CACHE_PARTS:-$([[ -n ${KEEP_STATE:-} ]] && echo 0 || echo 2)}
if ((cache_parts > 0)) && [[ -d $JAX_COMPILATION_CACHE_DIR ]]; then  # a cache left behind costs only time
  python3 benchmarks/jax_cache.py pack "$JAX_COMPILATION_CACHE_DIR" "$out" --parts "$cache_parts"
fi
exit $rc
