#!/usr/bin/env bash
# The start of a device call: install the carried wheels and print the card and versions.
# Usage on the GPU machine: [WHEELS=.whl_train] bash benchmarks/gpu_session.sh <out-dir>
# WHEELS names the carried wheel folder (default .whl). Build it here first, from the pins in
# constraints.txt: `python3 benchmarks/gpu_wheels.py train|sim|league` writes .whl_<set>/
# (train 20.7 MiB: the fused trainer, the A/B and outcomes; league 34.2 MiB: the service stack,
# with Zenoh and mcap; sim: the env alone). tensorboardX is in train and league; without it a
# run logs its JSON lines only, with a warning.
set -uo pipefail
out=$1; shift
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site "${WHEELS:-.whl}"/*.whl || exit 1
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
# A compilation cache that an earlier call brought back (benchmarks/jax_cache.py), carried in
# JAX_CACHE_FROM (default .jax_cache_gpu), goes where the call's JAX looks for it.
python3 benchmarks/jax_cache.py unpack "${JAX_CACHE_FROM:-.jax_cache_gpu}" "${JAX_COMPILATION_CACHE_DIR:-/tmp/jaxcache}"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
python3 -c "import jax, mujoco, flax, optax; print('jax', jax.__version__, 'mujoco', mujoco.__version__, 'flax', flax.__version__, 'optax', optax.__version__, jax.devices())"
