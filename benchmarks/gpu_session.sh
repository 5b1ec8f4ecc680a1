#!/usr/bin/env bash
# The start of a device call: install the carried wheels and print the card and versions.
# Usage on the GPU machine: [WHEELS=.whl_train] bash benchmarks/gpu_session.sh <out-dir>
# WHEELS names the carried wheel folder (default .whl, all of them, 42 MB). Fused training
# imports neither Zenoh nor MuJoCo Studio, so a training-only folder without those wheels
# (.whl_train, 21 MB) leaves room in the 64 MiB carry for two run dirs to resume. Add
# tensorboardX==2.6.5 to either for the curves' TensorBoard events (without it a run logs its
# JSON lines only, with a warning).
set -uo pipefail
out=$1; shift
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site "${WHEELS:-.whl}"/*.whl || exit 1
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
python3 -c "import jax, mujoco, flax, optax; print('jax', jax.__version__, 'mujoco', mujoco.__version__, 'flax', flax.__version__, 'optax', optax.__version__, jax.devices())"
