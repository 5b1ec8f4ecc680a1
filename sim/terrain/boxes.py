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
    local_x, local_y, _ = to_local(rot, (dx, dy, dz))  # R^T (p - c)
    inside = (jnp.abs(local_x) <= half[None, :, 0]) & (jnp.abs(local_y) <= half[None, :, 1])
    z = centre[None, :, 2] + dz
    return jnp.maximum(floor, jnp.max(jnp.where(inside, z, -jnp.inf), axis=-1))


def to_local(rot, vec):
    """R^T v for rotations rot [N, 3, 3] and world vectors given as three components, each
    [K, N] or broadcastable to it -> the three local components.

    Written as broadcast multiply-adds rather than an einsum on purpose: an einsum becomes a
    dot that XLA materialises as a [K, N, 3] array in memory, while multiply-adds fuse with
    the caller's per-(ray, geom) arithmetic and its min over geoms into one kernel (the LiDAR
    went from memory-bound to compute-bound this way)."""
    return tuple(vec[0] * rot[None, :, 0, i] + vec[1] * rot[None, :, 1, i] + vec[2] * rot[None, :, 2, i]
                 for i in range(3))


def columns(directions):
    """Directions [K, 3] -> three [K, 1] components (broadcast against [1, N] geoms)."""
    return tuple(directions[:, i : i + 1] for i in range(3))


def ray_distance(origin, directions, centre, rot, half, max_range: float):
    """Distance [m] along unit rays from one origin [3] in directions [K, 3] to the first box
    surface, clipped at max_range -> [K]. Slab test in each box's frame; an origin inside a
    box reads 0."""
    offset = origin[None, :] - centre  # [N, 3]
    o = to_local(rot, tuple(offset[None, :, j] for j in range(3)))  # 3 x [1, N] origin in box frames
    d = to_local(rot, columns(directions))  # 3 x [K, N]
    enter, leave = -jnp.inf, jnp.inf
    for axis in range(3):
        h = half[None, :, axis]
        parallel = jnp.abs(d[axis]) < _EPS
        inv = 1.0 / jnp.where(parallel, 1.0, d[axis])
        t1, t2 = (-h - o[axis]) * inv, (h - o[axis]) * inv
        # A ray parallel to a slab is inside it for all t, or for none.
        inside_slab = jnp.abs(o[axis]) <= h
        enter = jnp.maximum(enter, jnp.where(parallel, jnp.where(inside_slab, -jnp.inf, jnp.inf), jnp.minimum(t1, t2)))
        leave = jnp.minimum(leave, jnp.where(parallel, jnp.where(inside_slab, jnp.inf, -jnp.inf), jnp.maximum(t1, t2)))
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
