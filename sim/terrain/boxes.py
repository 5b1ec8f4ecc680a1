"""Analytic queries against oriented boxes, in pure jnp (vmap-able over envs and agents).

Every constrained-terrain obstacle is a box, so the height scan and the planar wall rays (and
later the LiDAR) are closed-form instead of a general ray cast: a top-face plane evaluation per
(point, box) and a slab test per (ray, box). Boxes are given as centres [N, 3], rotation
matrices [N, 3, 3] (box -> world) and half sizes [N, 3].
"""

from __future__ import annotations

import jax.numpy as jnp

_EPS = 1e-9


def top_height(xy, centre, rot, half, floor: float = 0.0):
    """Height [m] of the highest box top face above planar points xy [P, 2] -> [P].

    A box's top face is its local +z face (every terrain box is tilted by less than 45 deg, so
    +z is the face that points most upward). The face plane n . (p - c) = half_z is solved for
    z at (x, y), and the point counts only if it lies inside the face's x/y extent. Points over
    no box get `floor`.
    """
    n = rot[:, :, 2]  # [N, 3] the face normals in world
    dx = xy[:, None, 0] - centre[None, :, 0]  # [P, N]
    dy = xy[:, None, 1] - centre[None, :, 1]
    nz = jnp.maximum(n[None, :, 2], 1e-3)
    dz = (half[None, :, 2] - n[None, :, 0] * dx - n[None, :, 1] * dy) / nz
    offset = jnp.stack([dx, dy, dz], -1)  # p - c, [P, N, 3]
    local = jnp.einsum("nji,pnj->pni", rot, offset)  # R^T (p - c)
    inside = (jnp.abs(local[..., 0]) <= half[None, :, 0]) & (jnp.abs(local[..., 1]) <= half[None, :, 1])
    z = centre[None, :, 2] + dz
    return jnp.maximum(floor, jnp.max(jnp.where(inside, z, -jnp.inf), axis=-1))


def ray_distance(origin, directions, centre, rot, half, max_range: float):
    """Distance [m] along unit rays from one origin [3] in directions [K, 3] to the first box
    surface, clipped at max_range -> [K]. Slab test in each box's frame; an origin inside a
    box reads 0."""
    o = jnp.einsum("nji,nj->ni", rot, origin[None, :] - centre)  # [N, 3] origin in box frames
    d = jnp.einsum("nji,kj->kni", rot, directions)  # [K, N, 3]
    parallel = jnp.abs(d) < _EPS
    safe_d = jnp.where(parallel, 1.0, d)
    t1 = (-half[None] - o[None]) / safe_d
    t2 = (half[None] - o[None]) / safe_d
    # A ray parallel to a slab is inside it for all t, or for none.
    inside_slab = jnp.abs(o[None]) <= half[None]
    t_near = jnp.where(parallel, jnp.where(inside_slab, -jnp.inf, jnp.inf), jnp.minimum(t1, t2))
    t_far = jnp.where(parallel, jnp.where(inside_slab, jnp.inf, -jnp.inf), jnp.maximum(t1, t2))
    enter = jnp.max(t_near, axis=-1)  # [K, N]
    leave = jnp.min(t_far, axis=-1)
    hit = (leave >= jnp.maximum(enter, 0.0)) & (enter < max_range)
    t = jnp.where(hit, jnp.maximum(enter, 0.0), max_range)
    return jnp.clip(jnp.min(t, axis=-1), 0.0, max_range)


def arena_wall_distance(origin_xy, directions_xy, half_size: float, max_range: float):
    """Distance [m] from planar origin [2] along unit planar directions [K, 2] to the square
    arena's walls at x, y = +-half_size, clipped at max_range -> [K]."""
    tiny = jnp.abs(directions_xy) < _EPS
    safe = jnp.where(tiny, 1.0, directions_xy)
    target = jnp.where(directions_xy >= 0, half_size, -half_size)
    t = jnp.where(tiny, jnp.inf, (target - origin_xy[None, :]) / safe)
    return jnp.clip(jnp.min(t, axis=-1), 0.0, max_range)
