"""The point kernel's registers and shared memory on sm_90 for other chunk sizes and warp counts
(Triton 3.6.0 in .venv_card), 8192 agents x 3600 points: leads for the card, not timings.

    PYTHONPATH=$PWD JAX_PLATFORMS=cpu .venv_card/bin/python benchmarks/runs/card_lowering_2026-12-22/point_kernel_variants.py
"""

import pathlib
import tempfile

import jax
import jax.numpy as jnp

from benchmarks import card_lowering
from sim import point_kernel

A, K, C1, C2 = 8192, 3600, 32, 64
args = [jax.ShapeDtypeStruct(s, jnp.float32) for s in [(A, K), (K, C1), (K, C1), (C1, C2), (C2,), (C2,), (C2,)]]
for chunk in (32, 64, 128, 256):
    for warps in (2, 4, 8):
        fn = jax.jit(lambda *a, c=chunk, w=warps: point_kernel.fused(*a, 1e-6, chunk_points=c, num_warps=w))
        module, _ = card_lowering.export_for_cuda(fn, *args)
        [kernel] = card_lowering.triton_kernels(module)
        assert kernel["num_warps"] == warps
        with tempfile.TemporaryDirectory() as d:
            r = card_lowering.compile_triton(kernel, 90, pathlib.Path(d))
        print(f"CHUNK {chunk:4d} warps {warps}: {r['registers']} registers, {r['spilled_bytes']} B spilled, "
              f"{r['shared_bytes']} B shared, {r['blocks_per_sm']} blocks/SM = {r['blocks_per_sm'] * warps} "
              f"warps/SM {r['broken']}", flush=True)
