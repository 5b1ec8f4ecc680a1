#!/usr/bin/env bash
# Issue 9 on the GPU machine, one device call each (after benchmarks/gpu_session.sh):
#   [BENCH_SIZES="4096"] bash benchmarks/constrained_gpu.sh bench OUT   # flat vs constrained, vision vs privileged
#   bash benchmarks/constrained_gpu.sh vision OUT   # privileged / partial / full vision, LiDAR, estimator
#   [PROFILE=...] bash benchmarks/constrained_gpu.sh iteration OUT   # s per fused vision iteration (estimator share)
#   [PROFILE=deploy/profiles/...toml] bash benchmarks/constrained_gpu.sh train OUT SECONDS [RUN_DIR]
#     (a fused chunk, resumes RUN_DIR; the profile defaults to fused_gpu_constrained.toml;
#      NUM_ENVS=4096 overrides the profile's envs)
#   bash benchmarks/constrained_gpu.sh vision-pair OUT SECONDS [FULL_SEED_DIR] [PARTIAL_SEED_DIR]
#     (full and partial vision side by side on the one card, each a train chunk in its own
#      process and half the GPU memory, so that their ~200 s compiles overlap; each run lives in
#      runs/gpu_<obs>/ on the device machine, which a warm machine keeps for the next call, and is
#      seeded from SEED_DIR when absent there; each comes back as OUT/<obs>.tar.partN:
#      `cat OUT/full_vision.tar.part* | tar -xf - -C DEST` gives its metrics, latest checkpoint
#      pair, log and, when ≤ 8 MiB, its JAX cache)
#   [WAIT_S=20] bash benchmarks/constrained_gpu.sh train-bg NAME SECONDS [SEED_DIR]
#     (NAME: partial_vision, full_vision, partial_vision_flat, ...: a train chunk of
#      deploy/recipes/fused_gpu_<NAME>.toml in runs/gpu_<NAME>, started in its own process session
#      so that it outlives the device call and keeps training while the machine stays warm, which
#      saves each chained call the trainer's restart and its first, short-episode-only iterations;
#      seeded from SEED_DIR when runs/gpu_<NAME> is absent; returns after its first metrics line or
#      WAIT_S seconds, whichever comes first)
#   bash benchmarks/constrained_gpu.sh collect NAME OUT WAIT_S [stop]
#     (waits WAIT_S seconds or until the chunk ends, then returns the run like vision-pair does,
#      OUT/<NAME>.tar.partN; with `stop` it first ends the chunk with SIGINT, so that the trainer
#      writes its last checkpoint pair)
# A training chunk stops itself with SIGINT after SECONDS (the trainer then checkpoints), and
# copies the metrics and only the latest checkpoint pair to OUT/run (what $OUT can bring back).
set -uo pipefail
phase=$1 out=$2

latest_pair() {  # RUN_DIR -> the newest iteration's prey checkpoint (its predator twin beside it)
  ls "$1"/checkpoints/iter-*.prey.ckpt | sort | tail -1
}
copy_pair() {  # PREY_CKPT DEST_DIR: both roles' files and their .sha256
  cp "${1/.prey./.predator.}" "${1/.prey./.predator.}.sha256" "$1" "$1.sha256" "$2"/
}
seed_run() {  # RUN_DIR SEED_DIR: a copy of SEED_DIR unless RUN_DIR already holds a run
  if [[ ! -f $1/metrics.jsonl && -n $2 ]]; then
    mkdir -p "$1" && cp -r "$2"/. "$1"/ && chmod -R u+w "$1"
  fi
}
pack() {  # DIR OUT_PREFIX: DIR as tar parts of 15 MiB (the returns' limit is 16 MiB a file)
  tar -cf - -C "$1" . | split -b 15M -d - "$2.tar.part"
}
trainer_of() {  # NAME -> the pid of runs/gpu_NAME's trainer, if it runs ("timeout ..." is not it)
  pgrep -f "^python3 -m services.cli train-fused .*--run-dir runs/gpu_$1( |\$)"
}
case $phase in
  bench)
    python3 benchmarks/sim_throughput.py --batch-sizes ${BENCH_SIZES:-4096 16384} --terrains flat constrained \
      --repeats 2 --json "$out/sim_constrained.json"
    python3 benchmarks/sim_throughput.py --batch-sizes 4096 --obs privileged partial_vision full_vision \
      --repeats 2 --json "$out/sim_vision.json" ;;
  vision)
    python3 benchmarks/sim_throughput.py --batch-sizes ${BENCH_SIZES:-4096} --obs privileged partial_vision full_vision \
      --repeats 2 --json "$out/sim_vision.json" ;;
  iteration)  # seconds per fused vision iteration, estimator on all envs vs the profile's quarter
    python3 benchmarks/fused_iteration.py --config "${PROFILE:-deploy/recipes/fused_gpu_full_vision.toml}" \
      ${NUM_ENVS:+--num-envs "$NUM_ENVS"} --iterations 5 --settings estimator.train_fraction=1.0 "" \
      --json "$out/fused_iteration.json" ;;
  train)
    seconds=$3 run=${4:-$out/run}
    resume=()
    if [[ -f $run/metrics.jsonl ]]; then resume=(--resume); fi
    # JAX's compilation cache travels with the run (a vision iteration compiles for ~200 s on
    # the H200): unpacked from RUN_DIR/jax_cache.part*.tar, packed again into OUT/run, as much
    # as one file of CACHE_MAX_MIB holds (benchmarks/jax_cache.py). A cache from another card or
    # jax is simply not hit.
    cache=${CACHE_DIR:-/tmp/pounce_jax_cache}
    mkdir -p "$cache"
    python3 benchmarks/jax_cache.py unpack "$run" "$cache"
    export JAX_COMPILATION_CACHE_DIR=$cache
    timeout -s INT "$seconds" python3 -m services.cli train-fused \
      --config "${PROFILE:-deploy/recipes/fused_gpu_constrained.toml}" --run-dir "$run" --no-progress \
      ${NUM_ENVS:+--num-envs "$NUM_ENVS"} "${resume[@]}"
    echo "trainer exit $?"
    if [[ $run != "$out/run" ]]; then
      rm -rf "$out/run/checkpoints"  # an earlier chunk's copies (a warm machine keeps them)
      mkdir -p "$out/run/checkpoints"
      cp "$run/metrics.jsonl" "$out/run/"
      copy_pair "$(latest_pair "$run")" "$out/run/checkpoints"
    else
      last=$(latest_pair "$run")
      for f in "$run"/checkpoints/*; do
        case $f in "${last/.prey./.predator.}"*|"$last"*) ;; *) rm -f "$f" ;; esac
      done
    fi
    mkdir -p "$out/run"
    python3 benchmarks/jax_cache.py pack "$cache" "$out/run" --parts 1 --max-mib "${CACHE_MAX_MIB:-15}"
    tail -1 "$out/run/metrics.jsonl" ;;
  vision-pair)
    seconds=$3
    declare -A seed=([full_vision]=${4:-} [partial_vision]=${5:-})
    # Grown on demand up to the fraction, so the two processes only hold what they use.
    export XLA_PYTHON_CLIENT_PREALLOCATE=false XLA_PYTHON_CLIENT_MEM_FRACTION=0.47
    for obs in full_vision partial_vision; do
      run=runs/gpu_$obs
      seed_run "$run" "${seed[$obs]}"
      # Both chunks' returns would be too many files: each packs into tar parts (16 MiB a file).
      ( PROFILE=deploy/recipes/fused_gpu_$obs.toml CACHE_DIR=/tmp/jax_cache_$obs CACHE_MAX_MIB=8 \
          bash "$0" train "/tmp/pair_$obs" "$seconds" "$run" > "$out/$obs.log" 2>&1
        cp "$out/$obs.log" "/tmp/pair_$obs/run/train.log"
        pack "/tmp/pair_$obs/run" "$out/$obs" ) &
    done
    wait
    tail -n 3 "$out"/*.log ;;
  train-bg)
    obs=$2 seconds=$3 run=runs/gpu_$2
    seed_run "$run" "${4:-}"
    rm -rf "/tmp/bg_$obs" && mkdir -p runs
    # setsid: a process in its own session is not ended when the device call returns.
    PROFILE=deploy/recipes/fused_gpu_$obs.toml CACHE_DIR=/tmp/jax_cache_$obs CACHE_MAX_MIB=8 \
      setsid bash "$0" train "/tmp/bg_$obs" "$seconds" "$run" > "runs/bg_$obs.log" 2>&1 < /dev/null &
    lines0=$(wc -l 2>/dev/null < "$run/metrics.jsonl" || echo 0)
    for _ in $(seq "${WAIT_S:-20}"); do  # until its first metrics line: then it runs, compiled
      sleep 1
      if (( $(wc -l 2>/dev/null < "$run/metrics.jsonl" || echo 0) > lines0 )); then break; fi
      if ! trainer_of "$obs" > /dev/null; then
        sleep 2; echo "chunk ended early"; break
      fi
    done
    tail -n 5 "runs/bg_$obs.log" ;;
  collect)
    obs=$2 out=$3 wait_s=$4
    if [[ ${5:-} == stop ]]; then
      pid=$(trainer_of "$obs") && kill -INT $pid  # it checkpoints, then exits
    fi
    for _ in $(seq "$wait_s"); do trainer_of "$obs" > /dev/null || break; sleep 1; done
    rm -rf "/tmp/collect_$obs" && mkdir -p "/tmp/collect_$obs/checkpoints"
    cp "runs/gpu_$obs/metrics.jsonl" "runs/bg_$obs.log" "/tmp/collect_$obs/"
    copy_pair "$(latest_pair "runs/gpu_$obs")" "/tmp/collect_$obs/checkpoints"
    pack "/tmp/collect_$obs" "$out/$obs"
    if trainer_of "$obs" > /dev/null; then echo "chunk still running"; else echo "chunk ended"; fi
    tail -n 3 "runs/bg_$obs.log"; tail -c 400 "runs/gpu_$obs/metrics.jsonl" ;;
esac
