"""Small rigid-body helpers on MuJoCo's (w, x, y, z) quaternions; pure jnp, vmap-able."""

import jax.numpy as jnp


def quat_to_mat(q):
    """[..., 4] unit quaternion (w, x, y, z) -> [..., 3, 3] rotation matrix (body -> world)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def yaw_of_quat(q):
    """Heading (rotation about world z) of a (w, x, y, z) quaternion, in rad."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def quat_from_yaw(yaw):
    """[...] heading in rad -> [..., 4] quaternion of a pure rotation about z."""
    half = 0.5 * yaw
    zeros = jnp.zeros_like(half)
    return jnp.stack([jnp.cos(half), zeros, zeros, jnp.sin(half)], -1)


def world_to_yaw_frame(vec, yaw):
    """Expresses world vectors [..., 3] (or [..., 2]) in the egocentric yaw-aligned frame."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    x, y = vec[..., 0], vec[..., 1]
    planar = jnp.stack([c * x + s * y, -s * x + c * y], -1)
    if vec.shape[-1] == 2:
        return planar
    return jnp.concatenate([planar, vec[..., 2:]], -1)


def yaw_frame_to_world(vec2, yaw):
    """Planar egocentric yaw-frame vectors [..., 2] -> world [..., 2]."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    x, y = vec2[..., 0], vec2[..., 1]
    return jnp.stack([c * x - s * y, s * x + c * y], -1)
