"""The PointNet's per-point chain as one Pallas kernel (issue 30, item 4; `[env.estimator]
point_kernel = "pallas"`).

    pooled = max over points k of LayerNorm(elu(elu(rho_k * slope_k + fixed_k) @ W + b))

The XLA path materialises every point's activations, [agents, 3600, 64] floats, between the
layers. At 8192 agents one pass over them is 7.5 GB, and the chain makes several passes, so the
estimator is bound by memory traffic (RESULTS.md, issue 30). This kernel keeps a chunk of one
agent's points on chip at a time and reads only the ranges. `slope` and `fixed` are the first
layer's factored form (sim/estimator.py PointNet), shared by all agents.

Forward only: the gradient is the jnp reference's (`jax.custom_vjp`), so training through it
costs what the XLA path costs. On CPU the kernel runs in Pallas's interpreter (tests); on a GPU
it lowers through Triton (the choice is made per lowering platform).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as pl_triton

CHUNK = 128
"""Points per inner step: a [CHUNK, 32] x [32, 64] product, a power of two as Triton wants."""


def _elu(x):
    return jnp.where(x > 0, x, jnp.exp(jnp.minimum(x, 0.0)) - 1.0)


def _layer_norm(x, scale, bias, eps):
    # flax.linen.LayerNorm's defaults: fast variance E[x^2] - E[x]^2, clipped at zero.
    mean = jnp.mean(x, axis=-1, keepdims=True)
    var = jnp.maximum(jnp.mean(x * x, axis=-1, keepdims=True) - mean * mean, 0.0)
    return (x - mean) * jax.lax.rsqrt(var + eps) * scale + bias


def reference(rho, slope, fixed, w, b, scale, bias, eps):
    """rho [A, K], slope and fixed [K, C1], w [C1, C2] -> [A, C2]; the XLA path's maths."""
    h = _elu(rho[..., None] * slope + fixed)
    return jnp.max(_layer_norm(_elu(h @ w + b), scale, bias, eps), axis=-2)


def fused(rho, slope, fixed, w, b, scale, bias, eps, chunk_points=None, num_warps=None):
    """rho [A, K] float32 -> [A, C2]: the kernel alone, with its tiling open for
    `benchmarks/point_kernel_sweep.py` (chunk_points: default CHUNK; num_warps: Triton's, 4)."""
    chunk_points = CHUNK if chunk_points is None else chunk_points
    agents, points = rho.shape
    # Triton wants every block dimension a power of two; the loop stops at the last real chunk.
    padded, chunks = max(pl.next_power_of_2(points), chunk_points), pl.cdiv(points, chunk_points)
    rho = jnp.pad(rho, ((0, 0), (0, padded - points)))
    slope = jnp.pad(slope, ((0, padded - points), (0, 0)))
    fixed = jnp.pad(fixed, ((0, padded - points), (0, 0)))
    c1, c2 = w.shape

    def kernel(rho_ref, slope_ref, fixed_ref, w_ref, b_ref, scale_ref, bias_ref, out_ref):
        w_, b_, scale_, bias_ = w_ref[...], b_ref[...], scale_ref[...], bias_ref[...]

        def chunk(i, running_max):
            start = pl.multiple_of(i * chunk_points, chunk_points)
            r = rho_ref[0, pl.ds(start, chunk_points)]
            h = _elu(r[:, None] * slope_ref[pl.ds(start, chunk_points), :]
                     + fixed_ref[pl.ds(start, chunk_points), :])
            y = _layer_norm(_elu(jnp.dot(h, w_) + b_[None, :]), scale_[None, :], bias_[None, :], eps)
            index = start + jax.lax.broadcasted_iota(jnp.int32, (chunk_points, c2), 0)
            y = jnp.where(index < points, y, -jnp.inf)  # the padding never wins the max
            return jnp.maximum(running_max, jnp.max(y, axis=0))

        out_ref[0, :] = jax.lax.fori_loop(0, chunks, chunk, jnp.full((c2,), -jnp.inf, jnp.float32))

    whole = lambda shape: pl.BlockSpec(shape, lambda a: (0,) * len(shape))  # noqa: E731
    call = functools.partial(
        pl.pallas_call,
        kernel,
        out_shape=jax.ShapeDtypeStruct((agents, c2), jnp.float32),
        grid=(agents,),
        in_specs=[pl.BlockSpec((1, padded), lambda a: (a, 0)), whole((padded, c1)), whole((padded, c1)),
                  whole((c1, c2)), whole((c2,)), whole((c2,)), whole((c2,))],
        out_specs=pl.BlockSpec((1, c2), lambda a: (a, 0)),
        # Written for Triton, whose loads read global memory a tile at a time. Named, since
        # jax 0.9.2 otherwise lowers to Mosaic GPU, which stages whole blocks in shared memory:
        # 1.08 MB against the H100's 227 KiB (benchmarks/card_lowering.py found it).
        compiler_params=pl_triton.CompilerParams(num_warps=num_warps))
    args = (rho, slope, fixed, w, b, scale, bias)
    # Chosen where the program is lowered, not where it is traced: Pallas's interpreter on CPU,
    # Triton on a GPU, so a program traced here can also be lowered for CUDA
    # (benchmarks/card_lowering.py).
    return jax.lax.platform_dependent(*args, cpu=call(interpret=True), default=call(interpret=False))


@functools.partial(jax.custom_vjp, nondiff_argnums=(7,))
def pooled_points(rho, slope, fixed, w, b, scale, bias, eps):
    """rho [..., K] -> the max-pooled per-point features [..., C2] (float32)."""
    lead = rho.shape[:-1]
    args = [x.astype(jnp.float32) for x in (rho.reshape(-1, rho.shape[-1]), slope, fixed, w, b, scale, bias)]
    return fused(*args, eps).reshape(*lead, w.shape[1])


def _forward(rho, slope, fixed, w, b, scale, bias, eps):
    return pooled_points(rho, slope, fixed, w, b, scale, bias, eps), (rho, slope, fixed, w, b, scale, bias)


def _backward(eps, saved, cotangent):
    _, vjp = jax.vjp(lambda *a: reference(*a, eps), *saved)
    return vjp(cotangent)


pooled_points.defvjp(_forward, _backward)
