"""The body-mounted 360-degree LiDAR (paper §3.3, eq. 9), computed analytically.

Every geom a ray can meet is a primitive: the arena's floor and wall planes (finite rectangles,
as rendered), the terrain's boxes (per env) and the opponent's trunk box, leg capsules and foot
spheres. So each ray is intersected in closed form with each of them (vectorised over rays,
geoms, agents and envs) instead of a general ray cast; `mjx.ray` is the reference the tests
compare against (tests/sim/test_lidar.py). The agent's own body is never hit (the paper's
`bodyexclude`), and whether any ray's first hit is the opponent is the ground-truth visibility.

Rays: `beams` elevations x `azimuths` bearings, fixed in the agent's egocentric yaw-aligned frame
(the paper's u_k), from a sensor at `sensor_offset_m` (yaw frame) above and ahead of the base.
Defaults: 10 beams from -15 to +3 deg (the ground from 1.3 m out, the opponent's body up to
the range), 360 azimuths 1 deg apart starting straight ahead, 10 m range.

Encoding per ray (eq. 9, 7 values): the hit point rho * u_k / rho_max in the yaw frame (3),
rho / rho_max (1), sin and cos of the azimuth (2), the elevation in rad (1). A ray that hits
nothing reads rho = rho_max. The env keeps each range as one byte (`quantize`: rho_max / 255,
3.9 cm at 10 m), so acting, the wire and the learner all see the same scan.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from sim import geometry
from sim.terrain import boxes
from sim.vision_config import LidarConfig

_EPS = 1e-9
POINT_WIDTH = 7


class RangeScan(NamedTuple):
    """An eq. 9 point set in factored form: the points are
    [rho * direction (3), rho, sin az, cos az, elevation] = rho * [direction, 1, 0, 0, 0] + [0, 0, 0, 0, angles],
    so only rho varies with the agent. The estimator's first layer is affine, so it can take
    this form without building the [B, K, 7] points (sim/estimator.py PointNet)."""

    rho: jax.Array  # [..., K] range / rho_max
    rays: jax.Array  # [K, 6] the fixed (direction, sin az, cos az, elevation) of each ray

    def points(self):
        """-> the eq. 9 points [..., K, 7]."""
        rho = self.rho[..., None]
        shape = self.rho.shape + (3,)
        return jnp.concatenate([rho * self.rays[:, :3], rho, jnp.broadcast_to(self.rays[:, 3:], shape)], -1)


def ray_angles(cfg: LidarConfig) -> tuple[np.ndarray, np.ndarray]:
    """(azimuth, elevation) of every ray [K], beam-major (ray k = beam * azimuths + bearing)."""
    elevation = np.linspace(cfg.min_elevation_rad, cfg.max_elevation_rad, cfg.beams)
    azimuth = np.arange(cfg.azimuths) * 2 * np.pi / cfg.azimuths
    el, az = np.meshgrid(elevation, azimuth, indexing="ij")
    return az.ravel().astype(np.float32), el.ravel().astype(np.float32)


def ray_directions(cfg: LidarConfig) -> np.ndarray:
    """Unit directions [K, 3] in the yaw frame (x ahead, y left, z up)."""
    az, el = ray_angles(cfg)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).astype(np.float32)


# --- closed-form ray casts: origin [3], unit directions [K, 3] -> distance [K] (inf: no hit) ---


def ray_planes(origin, directions, pos, rot, half_xy):
    """Front faces of finite planes (local +z normal, |x|, |y| <= half_xy) [P]."""
    offset = origin[None] - pos  # [P, 3]
    o = boxes.to_local(rot, tuple(offset[None, :, j] for j in range(3)))  # 3 x [1, P]
    d = boxes.to_local(rot, boxes.columns(directions))  # 3 x [K, P]
    t = -o[2] / jnp.where(jnp.abs(d[2]) < _EPS, -_EPS, d[2])
    valid = (d[2] < -_EPS) & (t >= 0)
    valid &= (jnp.abs(o[0] + t * d[0]) <= half_xy[None, :, 0]) & (jnp.abs(o[1] + t * d[1]) <= half_xy[None, :, 1])
    return jnp.min(jnp.where(valid, t, jnp.inf), axis=-1)


def ray_boxes(origin, directions, centre, rot, half):
    """Oriented boxes [N] (slab test); an origin inside a box reads 0."""
    return boxes.ray_distance(origin, directions, centre, rot, half, jnp.inf)


def _quadratic_first(a, half_b, c):
    """Smallest t >= 0 of a t^2 + 2 half_b t + c = 0, inf if none."""
    disc = half_b * half_b - a * c
    root = jnp.sqrt(jnp.maximum(disc, 0.0))
    safe_a = jnp.where(jnp.abs(a) < _EPS, 1.0, a)
    t0, t1 = (-half_b - root) / safe_a, (-half_b + root) / safe_a
    t = jnp.where(t0 >= 0, t0, jnp.where(t1 >= 0, t1, jnp.inf))
    return jnp.where((disc < 0) | (jnp.abs(a) < _EPS), jnp.inf, t)


def _dot_rows(directions, vectors):
    """directions [K, 3] . vectors [N, 3] -> [K, N], as multiply-adds (see boxes.to_local)."""
    dx, dy, dz = boxes.columns(directions)
    return dx * vectors[None, :, 0] + dy * vectors[None, :, 1] + dz * vectors[None, :, 2]


def _sphere_first(directions, m, radius):
    """Unit rays from m = origin - centre [N, 3] against spheres of radius [N] -> [K, N]."""
    b = _dot_rows(directions, m)
    c = jnp.sum(m * m, -1)[None] - radius[None] ** 2
    return _quadratic_first(jnp.ones_like(b), b, c)


def ray_spheres(origin, directions, centre, radius):
    """Spheres [N]."""
    return jnp.min(_sphere_first(directions, origin[None] - centre, radius), axis=-1)


def ray_capsules(origin, directions, centre, axis, half_length, radius):
    """Capsules [N]: segment centre +- half_length * axis (unit), grown by radius."""
    m = origin[None] - centre  # [N, 3]
    da = _dot_rows(directions, axis)  # [K, N]
    ma = jnp.sum(m * axis, -1)[None]  # [1, N]
    # The side: |m_perp + t d_perp|^2 = r^2, with the hit's axial coordinate inside the segment.
    a = 1.0 - da * da
    half_b = _dot_rows(directions, m) - da * ma
    c = jnp.sum(m * m, -1)[None] - ma * ma - radius[None] ** 2
    t_side = _quadratic_first(a, half_b, c)
    along = ma + t_side * da
    t = jnp.where(jnp.abs(along) <= half_length[None], t_side, jnp.inf)
    for sign in (-1.0, 1.0):
        t = jnp.minimum(t, _sphere_first(directions, m - sign * half_length[:, None] * axis, radius))
    return jnp.min(t, axis=-1)


# --- the sensor -----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class BodyGeoms:
    """The visible primitive geoms of one robot, by type (geom ids into the model)."""

    boxes: np.ndarray
    capsules: np.ndarray
    spheres: np.ndarray


def visible_geoms(model: mujoco.MjModel, body_ids) -> BodyGeoms:
    """A robot's geoms a ray can hit: boxes, capsules and spheres that are not transparent
    (what `mjx.ray` sees too; it has no cylinder support, so the hip cylinders are skipped)."""
    kinds = [int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_SPHERE)]
    out = {k: [] for k in kinds}
    bodies = set(int(b) for b in body_ids)
    for g in range(model.ngeom):
        kind = int(model.geom_type[g])
        if int(model.geom_bodyid[g]) not in bodies or kind not in out:
            continue
        mat = model.geom_matid[g]
        alpha = model.mat_rgba[mat, 3] if mat >= 0 else model.geom_rgba[g, 3]
        if alpha > 0:
            out[kind].append(g)
    return BodyGeoms(*(np.array(out[k], dtype=np.int32) for k in kinds))


def arena_planes(model: mujoco.MjModel, geom_ids) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pos [P, 3], rot [P, 3, 3], half sizes [P, 2]) of the floor and wall planes."""
    ids = np.asarray(geom_ids)
    rot = np.stack([np.asarray(model.geom(int(g)).quat) for g in ids])
    mats = np.zeros((len(ids), 9))
    for i, q in enumerate(rot):
        mujoco.mju_quat2Mat(mats[i], q)
    return (np.asarray(model.geom_pos[ids], np.float32), mats.reshape(-1, 3, 3).astype(np.float32),
            np.asarray(model.geom_size[ids, :2], np.float32))


class Lidar:
    """Scans for one agent in one env (vmap over agents and envs)."""

    def __init__(self, cfg: LidarConfig, model: mujoco.MjModel, static_planes, opponent: dict[str, BodyGeoms]):
        self.cfg = cfg
        self.directions = jnp.asarray(ray_directions(cfg))
        az, el = ray_angles(cfg)
        # [K, 6] each ray's fixed part of its eq. 9 point: direction, sin and cos azimuth, elevation
        self.rays = jnp.concatenate([self.directions, jnp.asarray(np.stack([np.sin(az), np.cos(az), el], -1))], -1)
        self.planes = tuple(jnp.asarray(x) for x in arena_planes(model, static_planes))
        self.opponent = opponent  # role -> the geoms of that role's opponent
        self.geom_size = jnp.asarray(model.geom_size, jnp.float32)

    def scan(self, role: str, base_pos, yaw, geom_xpos, geom_xmat, terrain_boxes=None):
        """-> (range [K] in m, clipped to range_m; hit_opponent [K] bool).

        terrain_boxes: (centre [N, 3], rot [N, 3, 3], half [N, 3]) of this env's layout, or None.
        """
        cfg = self.cfg
        origin = base_pos + jnp.concatenate(
            [geometry.yaw_frame_to_world(jnp.asarray(cfg.sensor_offset_m[:2]), yaw), jnp.asarray(cfg.sensor_offset_m[2:])]
        )
        directions = _to_world(self.directions, yaw)
        static = ray_planes(origin, directions, *self.planes)
        if terrain_boxes is not None:
            static = jnp.minimum(static, ray_boxes(origin, directions, *terrain_boxes))
        g = self.opponent[role]
        size = self.geom_size
        opp = jnp.full(static.shape, jnp.inf)
        if g.boxes.size:
            opp = jnp.minimum(opp, ray_boxes(origin, directions, geom_xpos[g.boxes], geom_xmat[g.boxes], size[g.boxes]))
        if g.capsules.size:
            opp = jnp.minimum(opp, ray_capsules(origin, directions, geom_xpos[g.capsules],
                                                geom_xmat[g.capsules][:, :, 2], size[g.capsules, 1], size[g.capsules, 0]))
        if g.spheres.size:
            opp = jnp.minimum(opp, ray_spheres(origin, directions, geom_xpos[g.spheres], size[g.spheres, 0]))
        first = jnp.minimum(static, opp)
        hit_opponent = (opp <= static) & (opp <= cfg.range_m)
        return jnp.minimum(first, cfg.range_m), hit_opponent

    def quantize(self, distance):
        """Ranges [K] in m -> uint8 codes (0 .. 255 over 0 .. range_m)."""
        return jnp.round(jnp.clip(distance / self.cfg.range_m, 0.0, 1.0) * 255.0).astype(jnp.uint8)

    def dequantize(self, codes):
        return codes.astype(jnp.float32) * (self.cfg.range_m / 255.0)

    def encode_codes(self, codes):
        """uint8 codes [K] -> [K, 7] eq. 9 points."""
        return self.encode(self.dequantize(codes))

    def scan_codes(self, codes):
        """uint8 codes [..., K] -> the eq. 9 points in factored form (RangeScan)."""
        return RangeScan(codes.astype(jnp.float32) * (1.0 / 255.0), self.rays)

    def encode(self, distance):
        """eq. 9: [K] ranges -> [K, 7] points (hit point / rho_max, rho / rho_max, sin, cos, elev)."""
        return RangeScan(distance / self.cfg.range_m, self.rays).points()


def _to_world(directions, yaw):
    """Yaw-frame ray directions [K, 3] -> world (the beams keep their elevation)."""
    return jnp.concatenate([geometry.yaw_frame_to_world(directions[:, :2], yaw), directions[:, 2:]], -1)


def scan_world_directions(cfg: LidarConfig, yaw):
    """World directions [K, 3] of one agent's rays (for references and renderers)."""
    return _to_world(jnp.asarray(ray_directions(cfg)), yaw)


__all__ = ["POINT_WIDTH", "BodyGeoms", "Lidar", "LidarConfig", "RangeScan", "ray_directions", "visible_geoms"]
