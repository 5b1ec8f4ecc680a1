#!/usr/bin/env bash
# Issue 30 on the card: MuJoCo Warp beside MJX's JAX implementation, in two device calls on one
# warm machine (the second within ~30 s of the first; benchmarks/warp_carry.py):
#   call 1, carry .whl_warp_part1 .whl_sim:  bash benchmarks/warp_gpu.sh receive $OUT
#   call 2, carry .whl_warp_part2:           [BATCH_SIZES="4096 16384 65536"] bash benchmarks/warp_gpu.sh run $OUT [BUDGET_S]
# .whl_sim (python3 benchmarks/gpu_wheels.py sim) holds only what the env imports (mujoco, mujoco-core, mujoco-mjx, brax, glfw, trimesh:
# 18 MB), so that part 1 (44 MB) fits beside it. `run` installs warp, then, most telling first and
# each within what is left of BUDGET_S (default 540): the env's throughput on both implementations
# (flat, privileged, B = 4096, 16384, 65536), the equivalence check (2048 envs, 200 steps, flat then
# constrained), and Warp's graph modes at B = 16384. Everything it prints is in $OUT too.
set -uo pipefail
stage=$1 out=$2 budget=${3:-540}
start=$SECONDS
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=/tmp/jaxcache
case $stage in
  receive)
    WHEELS=.whl_sim bash benchmarks/gpu_session.sh "$out" | tee "$out/session.txt" || exit 1
    python3 benchmarks/warp_carry.py receive .whl_warp_part1 ;;
  run)
    python3 benchmarks/warp_carry.py receive .whl_warp_part2 || exit 1
    python3 -c "import warp; warp.config.log_level = warp.LOG_WARNING; warp.init(); print('warp', warp.__version__, warp.get_cuda_devices())"
    left() { echo $(( budget - (SECONDS - start) )); }
    step() {  # step NAME MIN_SECONDS_LEFT COMMAND...: runs it if that much time is left, within what is left
      local name=$1 need=$2; shift 2
      if (( $(left) < need )); then echo "skipped $name: $(left) s left"; return; fi
      echo "== $name ($(left) s left)"
      timeout "$(left)" "$@" 2>&1 | grep -v "Assume version compatibility" | tee "$out/$name.txt"
    }
    # shellcheck disable=SC2086
    step throughput_flat 120 python3 benchmarks/sim_throughput.py --impl jax warp \
      --batch-sizes ${BATCH_SIZES:-4096 16384 65536} --json "$out/throughput_flat.json"
    step equivalence_flat 90 python3 benchmarks/warp_equivalence.py --num-envs 2048 --steps 200 \
      --json "$out/equivalence_flat.json"
    step equivalence_constrained 90 python3 benchmarks/warp_equivalence.py --num-envs 2048 --steps 200 \
      --terrain constrained --difficulty 1.0 --json "$out/equivalence_constrained.json"
    step graph_modes 90 python3 benchmarks/sim_throughput.py --impl warp:warp warp:warp_staged warp:jax \
      --batch-sizes 16384 --json "$out/throughput_graph_modes.json" ;;
  *) echo "stage receive or run" >&2; exit 2 ;;
esac
