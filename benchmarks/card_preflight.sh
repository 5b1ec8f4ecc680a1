#!/usr/bin/env bash
# Before a device call: lower its programs for CUDA on this CPU under the GPU machine's versions
# (benchmarks/card_lowering.py), so that an API the card's jax lacks, or a Pallas kernel Triton
# does not take, costs seconds here instead of a call there.
#
#   bash benchmarks/card_preflight.sh --config deploy/recipes/fused_gpu_full_vision.toml \
#       --settings "" env.estimator.point_kernel=pallas
#
# Builds .venv_card once (again when benchmarks/card_image.txt or .whl_train changes): Python
# 3.12 (PYTHON312, else python3.12 on PATH, else pyenv's newest 3.12), the image's jax, flax,
# optax, numpy and Triton from card_image.txt, and .whl_train installed --no-deps as the card
# installs it. Arguments go to card_lowering.py; with Triton there, it also compiles each Pallas
# kernel for sm_90 and checks registers and shared memory against an H100's SM.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=${CARD_VENV:-.venv_card}

find_python312() {
    local candidate
    for candidate in "${PYTHON312:-}" "$(command -v python3.12 || true)" \
        $(ls -d "${PYENV_ROOT:-$HOME/.pyenv}"/versions/3.12*/bin/python 2>/dev/null | sort -V -r); do
        if [ -n "$candidate" ] && "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' 2>/dev/null; then
            echo "$candidate"; return 0
        fi
    done
    return 1
}

python3 benchmarks/gpu_wheels.py train >/dev/null  # .whl_train, from constraints.txt's pins
want=$( (cat benchmarks/card_image.txt; ls .whl_train) | sha256sum | cut -d' ' -f1)
if [ "$(cat "$venv/.card_stamp" 2>/dev/null)" != "$want" ]; then
    py=$(find_python312) || { echo "card_preflight: no Python 3.12 found (the GPU machine's); set PYTHON312" >&2; exit 2; }
    echo "card_preflight: building $venv with $("$py" --version) and benchmarks/card_image.txt" >&2
    rm -rf "$venv"
    "$py" -m venv "$venv"
    "$venv/bin/python" -m pip install -q --disable-pip-version-check -r benchmarks/card_image.txt
    "$venv/bin/python" -m pip install -q --disable-pip-version-check --no-deps .whl_train/*.whl
    echo "$want" > "$venv/.card_stamp"
fi
PYTHONPATH=$PWD exec "$venv/bin/python" benchmarks/card_lowering.py "$@"
