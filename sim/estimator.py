"""The opponent-state estimator of the vision policies (paper §3.6, eqs. 19-23, Appendix C).

    f(P_t, H_t, h_{t-1}) = (z_t, r_pos, r_vel, visibility logit, h_t)

- PointNet over the LiDAR point set (eq. 9 points): a per-point MLP, LayerNorm, max-pool over
  the points, a projection -> the LiDAR token (eq. 20).
- A TCN over the proprio history (the actor's own H x 33 frames) -> the proprio token (eq. 21).
- A one-block Transformer encoder over the two tokens, then a GRU (eq. 22).
- Linear heads: the actor latent z, the opponent's relative position and velocity in the
  egocentric yaw frame, and a visibility logit.

The actor takes `sg(z)` (stop-gradient) plus the visibility probability (or, for the first
`ground_truth_visibility_updates` updates, the ground-truth visibility, as the paper does early
in training). The GRU state lives in the env state (`info["memory"]`), is zeroed by the env at
an auto-reset, and is stored at rollout start so the learner replays the window with truncated
BPTT from exactly the state the actors had. The loss (eq. 23) is BCE on visibility plus the
position and velocity regressions on visible steps only.
"""

from __future__ import annotations

from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from sim import point_kernel
from sim.lidar import POINT_WIDTH, RangeScan
from sim.observations import PROPRIO_WIDTH
from sim.vision_config import EstimatorConfig


class EstimatorOutput(NamedTuple):
    memory: jax.Array  # [B, gru]
    latent: jax.Array  # [B, latent]
    position: jax.Array  # [B, 3] opponent position, yaw frame [m]
    velocity: jax.Array  # [B, 3] opponent velocity, yaw frame [m/s]
    visibility_logit: jax.Array  # [B]


class PointNet(nn.Module):
    hidden: tuple[int, ...]
    token: int
    dtype: str = "float32"  # of the per-point layers; the pooled projection is float32
    kernel: str = "xla"  # "pallas": the factored scan's per-point chain as one kernel (sim/point_kernel.py)

    @nn.compact
    def __call__(self, points):  # [B, K, 7] eq. 9 points, or their factored RangeScan
        first = nn.Dense(self.hidden[0], dtype=self.dtype)
        if isinstance(points, RangeScan):
            # The first layer is affine and the points are rho * u_k + v_k per ray k, so
            # W p + b = rho * (W u_k) + (W v_k + b): two [K, 7] products shared by the batch, then
            # one multiply-add per point, instead of building [B, K, 7] and a K=7 matmul on it.
            # Same params, same function (to float rounding); tests/sim/test_estimator.py.
            rays = points.rays
            zeros = jnp.zeros(rays.shape[:-1] + (1,), rays.dtype)
            along = jnp.concatenate([rays[:, :3], jnp.ones_like(zeros), zeros, zeros, zeros], -1)  # u_k
            fixed = jnp.concatenate([jnp.zeros_like(rays[:, :3]), zeros, rays[:, 3:]], -1)  # v_k
            slope = first(along) - first(jnp.zeros_like(along))
            if self.kernel == "pallas":
                # The same modules in the same order as below, so the params are the same tree;
                # a one-row probe creates (at init) and binds them, the kernel does the work.
                second, norm = nn.Dense(self.hidden[1]), nn.LayerNorm()
                norm(second(jnp.zeros((1, self.hidden[0]), jnp.float32)))
                w, ln = second.variables["params"], norm.variables["params"]
                pooled = point_kernel.pooled_points(points.rho, slope, first(fixed), w["kernel"], w["bias"],
                                                    ln["scale"], ln["bias"], norm.epsilon)
                return nn.Dense(self.token)(pooled)
            x = nn.elu(points.rho[..., None].astype(self.dtype) * slope + first(fixed))
        else:
            x = nn.elu(first(points.astype(self.dtype)))
        for width in self.hidden[1:]:
            x = nn.elu(nn.Dense(width, dtype=self.dtype)(x))
        x = nn.LayerNorm(dtype=self.dtype)(x)
        return nn.Dense(self.token)(jnp.max(x, axis=-2).astype(jnp.float32))


class ProprioTCN(nn.Module):
    channels: int
    token: int

    @nn.compact
    def __call__(self, history):  # [B, H, 33], oldest first
        x = nn.elu(nn.Conv(self.channels, kernel_size=(3,), padding="CAUSAL")(history))
        x = nn.elu(nn.Conv(self.channels, kernel_size=(3,), kernel_dilation=(2,), padding="CAUSAL")(x))
        return nn.Dense(self.token)(x[:, -1])  # the causal output at the newest frame


class Estimator(nn.Module):
    cfg: EstimatorConfig

    @nn.compact
    def __call__(self, points, history, memory) -> EstimatorOutput:
        c = self.cfg
        lidar_token = PointNet(c.point_hidden, c.token, c.point_dtype, c.point_kernel)(points)
        tokens = jnp.stack([lidar_token, ProprioTCN(c.tcn_channels, c.token)(history)], 1)
        tokens = tokens + self.param("token_embedding", nn.initializers.normal(0.02), (2, c.token))
        attended = nn.MultiHeadDotProductAttention(num_heads=c.attention_heads)(nn.LayerNorm()(tokens))
        tokens = tokens + attended
        tokens = tokens + nn.Dense(c.token)(nn.elu(nn.Dense(2 * c.token)(nn.LayerNorm()(tokens))))
        memory, y = nn.GRUCell(features=c.gru)(memory, jnp.mean(tokens, axis=1))
        return EstimatorOutput(
            memory=memory,
            latent=nn.Dense(c.latent)(y),
            position=nn.Dense(3)(y),
            velocity=nn.Dense(3)(y),
            visibility_logit=nn.Dense(1)(y)[..., 0],
        )


def init(cfg: EstimatorConfig, key, rays: int, history_len: int):
    return Estimator(cfg).init(
        key, jnp.zeros((1, rays, POINT_WIDTH)), jnp.zeros((1, history_len, PROPRIO_WIDTH)), jnp.zeros((1, cfg.gru))
    )


def actor_extra(out: EstimatorOutput, visible_truth, truth_weight):
    """What the actor receives: [sg(latent), visibility], the visibility being the truth where
    truth_weight is 1 and the estimate where it is 0."""
    estimate = jax.nn.sigmoid(out.visibility_logit)
    visibility = truth_weight * visible_truth + (1.0 - truth_weight) * estimate
    return jax.lax.stop_gradient(jnp.concatenate([out.latent, visibility[..., None]], -1))


class EstimatorBatch(NamedTuple):
    """One role's rollout window for the estimator: T steps, B envs."""

    lidar: jax.Array  # [T, B, K] range codes (uint8, sim.lidar.Lidar.quantize)
    history: jax.Array  # [T, B, H, 33]
    visible: jax.Array  # [T, B] ground-truth visibility
    target: jax.Array  # [T, B, 6] opponent position and velocity, yaw frame
    starts: jax.Array  # [T, B] 1 where step t begins a new episode (memory zeroed before it)
    memory0: jax.Array  # [B, gru] the memory at the window's start


def unroll(params, cfg: EstimatorConfig, encode, batch: EstimatorBatch) -> EstimatorOutput:
    """The estimator over the window from the stored memory, zeroing it where an episode
    starts -> outputs [T, B, ...]. `encode` maps range codes [B, K] to the estimator's point
    input (sim.lidar.Lidar.scan_codes: the eq. 9 points in factored form)."""
    model = Estimator(cfg)

    @jax.checkpoint  # keep one step's activations (3600 points each), not the window's
    def step(memory, x):
        lidar, history, start = x
        memory = jnp.where(start[:, None] > 0, 0.0, memory)
        out = model.apply(params, encode(lidar), history, memory)
        return out.memory, out

    _, out = jax.lax.scan(step, batch.memory0, (batch.lidar, batch.history, batch.starts))
    return out


def loss(params, cfg: EstimatorConfig, encode, batch: EstimatorBatch, position_weight=1.0, velocity_weight=1.0):
    """eq. 23 over the window with truncated BPTT from the stored memory -> (loss, metrics)."""
    out = unroll(params, cfg, encode, batch)
    visible = batch.visible
    bce = optax.sigmoid_binary_cross_entropy(out.visibility_logit, visible)
    pos_err = jnp.sum(jnp.square(out.position - batch.target[..., :3]), -1)
    vel_err = jnp.sum(jnp.square(out.velocity - batch.target[..., 3:]), -1)
    seen = jnp.maximum(jnp.sum(visible), 1.0)
    regression = jnp.sum(visible * (position_weight * pos_err + velocity_weight * vel_err)) / seen
    total = jnp.mean(bce) + regression
    accuracy = jnp.mean((out.visibility_logit > 0) == (visible > 0.5))
    metrics = {
        "estimator/loss": total,
        "estimator/visibility_bce": jnp.mean(bce),
        "estimator/position_mse": jnp.sum(visible * pos_err) / seen,
        "estimator/velocity_mse": jnp.sum(visible * vel_err) / seen,
        "estimator/visibility_accuracy": accuracy,
        "estimator/visible_fraction": jnp.mean(visible),
    }
    return total, metrics


__all__ = ["Estimator", "EstimatorBatch", "EstimatorConfig", "EstimatorOutput", "actor_extra", "init", "loss", "unroll"]
