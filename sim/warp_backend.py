"""What the env needs of MuJoCo Warp, MJX's second implementation (`[env] impl = "warp"`, issue 30).

MJX steps a Warp model and data with the same `mjx.step` / `mjx.kinematics` calls as its JAX
implementation, inside the same `jax.vmap`. Two things differ, and they live here:

- warp-lang is optional (the `warp` extra): `require` says so clearly instead of MJX's printed
  "Failed to import warp" and a later AttributeError.
- Contacts. The JAX implementation gives each env its own fixed contact list inside its data;
  Warp gives the whole batch one buffer (`naconmax` entries, the first `nacon` in use, each
  tagged with its env's `worldid`) and each env its own constraint rows (`efc__force [B, njmax]`).
  `geom_contact_forces` reads that buffer once for the batch, outside the per-env vmap: per env
  it would cost O(B * naconmax).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from sim.game_config import WARP_MISSING

MISSING = f"[env] {WARP_MISSING}"


def available() -> bool:
    """Whether MJX found warp-lang (it looks once, when mujoco.mjx is first imported)."""
    import mujoco.mjx.warp as mjx_warp

    return bool(mjx_warp.WARP_INSTALLED)


def require() -> None:
    """Raises RuntimeError with what to install when warp-lang is missing; quiets Warp's banner
    and module-load lines (they print to stdout, where `--json` commands write)."""
    if not available():
        raise RuntimeError(MISSING)
    import mujoco.mjx.warp as mjx_warp

    warp = mjx_warp.warp  # MJX's own handle on warp-lang (an optional extra)
    warp.config.log_level = warp.LOG_WARNING  # no banner, no per-module load lines


def put_model(mj_model, graph_mode: str = "auto"):
    """mjx.put_model on Warp with `[env.warp] graph_mode`, quiet about the solver's caps."""
    from sim.mjx_import import mjx

    mode = None
    if graph_mode != "auto":
        import mujoco.mjx.warp as mjx_warp

        mode = getattr(mjx_warp.types.GraphMode, graph_mode.upper())
    return quiet_solver_limits(mjx.put_model(mj_model, impl="warp", graph_mode=mode))


def quiet_solver_limits(model):
    """The Warp model without MuJoCo Warp's printed warning for hitting the solver's and the line
    search's iteration caps: the game sets those low on purpose (a few iterations per 5 ms step,
    warm-started), and the warning would print from every world on every step. Buffer overflows
    (contacts past naconmax, rows past njmax) still warn: `[env.warp]` is then too small."""
    from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

    warn = OverflowType.ALL & ~(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
    return model.replace(opt=model.opt.replace(_impl=model.opt._impl.replace(warn_overflow=int(warn))))


def geom_contact_forces(data, ngeom: int, obstacle_geoms):
    """The batch's per-geom summed contact normal and tangential force [N] and the part of the
    normal force exerted by an obstacle geom (obstacle_geoms: [ngeom] bool) -> three [B, ngeom].

    Decodes each contact's pyramidal-cone rows as MuJoCo's mj_contactForce does (and MuJoCo
    Warp's support.contact_force): normal = the sum of the 2 (condim - 1) facet forces (the one
    row for condim 1), tangential_i = (f_2i - f_2i+1) mu_i for the two sliding directions.
    Contacts past nacon, without constraint rows (efc_address < 0: outside the margin) or whose
    rows overflowed njmax count 0, as in MuJoCo Warp."""
    impl = data._impl
    rows = impl.efc__force  # [B, njmax]
    batch, njmax = rows.shape
    geom = impl.contact__geom  # [naconmax, 2]
    ncontact = geom.shape[0]
    world = jnp.clip(impl.contact__worldid, 0, batch - 1)
    first = impl.contact__efc_address[:, 0]
    condim = impl.contact__dim
    friction = impl.contact__friction
    active = ((jnp.arange(ncontact) < impl.nacon[0]) & (first >= 0)
              & (impl.contact__dist <= impl.contact__includemargin))

    def row(k):
        address = first + k
        value = rows[world, jnp.clip(address, 0, njmax - 1)]
        return jnp.where((address >= 0) & (address < njmax), value, 0.0)

    max_condim = 6  # MuJoCo's largest; unused facets are masked by each contact's condim
    facets = jnp.stack([row(k) for k in range(2 * (max_condim - 1))], -1)  # [naconmax, 10]
    pair = jnp.arange(max_condim - 1)
    in_cone = pair[None] < (condim[:, None] - 1)  # [naconmax, 5]
    normal = jnp.where(condim == 1, facets[:, 0],
                       jnp.sum(jnp.where(in_cone, facets[:, 0::2] + facets[:, 1::2], 0.0), -1))
    sliding = jnp.where(in_cone[:, :2], (facets[:, 0:4:2] - facets[:, 1:4:2]) * friction[:, :2], 0.0)
    tangential = jnp.linalg.norm(sliding, axis=-1)
    normal = jnp.where(active, normal, 0.0)
    tangential = jnp.where(active, tangential, 0.0)

    zeros = jnp.zeros((batch, ngeom))
    out_normal, out_tangential, out_obstacle = zeros, zeros, zeros
    for side in (0, 1):
        g = jnp.clip(geom[:, side], 0, ngeom - 1)
        out_normal = out_normal.at[world, g].add(normal)
        out_tangential = out_tangential.at[world, g].add(tangential)
        from_obstacle = obstacle_geoms[jnp.clip(geom[:, 1 - side], 0, ngeom - 1)]
        out_obstacle = out_obstacle.at[world, g].add(jnp.where(from_obstacle, normal, 0.0))
    return out_normal, out_tangential, out_obstacle


def usage(data) -> dict[str, jax.Array]:
    """How full Warp's buffers are in this batched data: contacts in use (of naconmax) and the
    most constraint rows any env uses (of njmax), for sizing `[env.warp]`."""
    impl = data._impl
    return {"contacts": impl.nacon[0], "naconmax": impl.contact__geom.shape[0],
            "max_rows": jnp.max(impl.nefc) if impl.nefc.ndim else impl.nefc, "njmax": impl.efc__force.shape[-1]}
