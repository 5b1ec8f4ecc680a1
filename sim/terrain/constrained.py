"""The constrained terrain family: walls, corridors, platforms with ramps, a depression, rough
ground, clutter and a fenced safe-zone corner (paper §1, §4 "Training Curriculum", §6.1).

One compiled MJX model carries `BOX_SLOTS` static box geoms. Each env's layout is a set of
values for their `geom_pos` / `geom_quat` / `geom_size` / `geom_rbound` (batched model fields,
the way MJX domain randomisation works), so every env in one jit can have its own layout and a
reset draws a new one without recompiling. Unused slots are parked 5 m under the floor.

Layouts are generated on the host with numpy, deterministically from (seed, difficulty), and
checked: both spawn points and the safe zone lie in one connected region of the floor that a
robot fits through (a flood fill on a 0.1 m grid with the obstacles grown by the robot's
half-width). A bank of `layouts_per_level` layouts per difficulty level is built once per
process and lives on the device; a reset picks one by index.

The arena is split into a 3 x 3 grid of cells with 0.4 m free lanes around each feature, so
features never overlap and the lanes between cells always connect the floor:

| cell       | what                                                                  |
|------------|-----------------------------------------------------------------------|
| a corner   | the safe zone, fenced on its two inner sides; one narrow entrance      |
| corridor   | two parallel walls: a narrow passage (1.0 m wide at difficulty 1)      |
| platform x2| a raised platform with a ramp up one side                              |
| pond       | a depression: two decks with ramps down into a gap between them        |
| rough      | four tilted slabs                                                      |
| walls x2   | free-standing wall segments (two in one cell, one in the other)        |
| clutter    | up to five boxes (how many grows with difficulty)                      |

Difficulty d in [0, 1] scales every height and slope (wall heights 0.04 -> 0.6 m, platform and
deck heights -> ramp and pond slopes, slab tilt, clutter height and count) and narrows the
corridor and the safe-zone entrance. At d = 0 everything is a low curb: flat-like.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage

from sim import geometry
from sim.terrain import boxes
from sim.terrain.config import ConstrainedConfig

BOX_SLOTS = 24
PARKED, WALL, FENCE, PLATFORM, RAMP, POND, ROUGH, CLUTTER = range(8)
PARKED_Z_M = -5.0
WALL_HALF_THICKNESS_M = 0.06
CELL_MARGIN_M = 0.4


@dataclasses.dataclass(frozen=True)
class Layout:
    """One layout (numpy). Boxes: centre [N, 3], quat [N, 4] (w, x, y, z), half sizes [N, 3],
    kind [N]; zone: (xmin, ymin, xmax, ymax); spawns [S, 2, 3]: (x, y, yaw) of predator, prey."""

    seed: int
    difficulty: float
    centre: np.ndarray
    quat: np.ndarray
    half: np.ndarray
    kind: np.ndarray
    zone: np.ndarray
    spawns: np.ndarray


# --- host-side generation -----------------------------------------------------------------


def quat_from_euler(yaw=0.0, pitch=0.0, roll=0.0):
    """q = Rz(yaw) Ry(pitch) Rx(roll) as (w, x, y, z)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return np.array([
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    ])


def _box(kind, x, y, z, hx, hy, hz, yaw=0.0, pitch=0.0, roll=0.0):
    return (kind, np.array([x, y, z]), quat_from_euler(yaw, pitch, roll), np.array([hx, hy, max(hz, 0.005)]))


def _upright(kind, x, y, height, hx, hy, yaw=0.0):
    """A box standing on the floor, `height` tall."""
    height = max(height, 0.01)
    return _box(kind, x, y, height / 2, hx, hy, height / 2, yaw)


def _ramp(edge_x, edge_y, direction_yaw, top_height, run_m, half_width):
    """A ramp whose top face climbs from the floor to `top_height` over `run_m` horizontally,
    ending at the planar point `edge` and climbing towards `direction_yaw`."""
    theta = math.atan2(top_height, run_m)
    half_length = math.hypot(run_m, top_height) / 2
    thickness = 0.05
    d = np.array([math.cos(direction_yaw), math.sin(direction_yaw)])
    top_mid = np.array([edge_x, edge_y]) - d * run_m / 2
    # Box frame: x climbs along the slope, z is the slope's normal (pitch -theta about y).
    normal = np.array([-math.sin(theta) * d[0], -math.sin(theta) * d[1], math.cos(theta)])
    centre = np.array([top_mid[0], top_mid[1], top_height / 2]) - thickness * normal
    return (RAMP, centre, quat_from_euler(direction_yaw, -theta), np.array([half_length, half_width, thickness]))


def _lerp(pair, d):
    return pair[0] + (pair[1] - pair[0]) * d


def _features(rng, d: float, cfg: ConstrainedConfig, half: float):
    """The boxes and the safe zone of one layout (before the reachability check): the zone in a
    corner cell of a 3 x 3 grid, one obstacle family in each other cell."""
    cell = 2 * half / 3
    usable = cell / 2 - CELL_MARGIN_M
    centres = [(-half + cell * (i + 0.5), -half + cell * (j + 0.5)) for i in range(3) for j in range(3)]
    corner_cells = [0, 2, 6, 8]
    zone_cell = corner_cells[rng.integers(4)]
    others = [c for c in range(9) if c != zone_cell]
    rng.shuffle(others)
    roles = ["corridor", "platform", "platform", "pond", "rough", "walls2", "walls1", "clutter"]
    wall_h = lambda: cfg.min_height_m + d * (cfg.max_wall_height_m - cfg.min_height_m) * rng.uniform(0.75, 1.0)  # noqa: E731
    out, zone = _safe_zone(centres[zone_cell], half, d, cfg, wall_h)
    for cell_index, role in zip(others, roles):
        out += _CELL_FEATURES[role](rng, d, cfg, centres[cell_index], usable, wall_h)
    return out, zone


def _safe_zone(centre, half: float, d: float, cfg: ConstrainedConfig, wall_h):
    """The safe zone in the arena corner of its cell, fenced on its two inner sides."""
    sx, sy = np.sign(centre[0]), np.sign(centre[1])
    s, t = cfg.safe_zone_side_m, WALL_HALF_THICKNESS_M
    entrance = _lerp(cfg.entrance_width_m, d)
    xs = sorted([sx * half, sx * (half - s)])
    ys = sorted([sy * half, sy * (half - s)])
    zone = np.array([xs[0], ys[0], xs[1], ys[1]])
    # Fence A: along the zone's inner x edge, the zone's full side plus the corner.
    out = [_upright(FENCE, sx * (half - s - t), sy * (half - (s + 2 * t) / 2), wall_h(), t, (s + 2 * t) / 2)]
    # Fence B: along the inner y edge from the arena wall, stopping `entrance` short of fence A.
    length_b = max(s - entrance, 0.1)
    out.append(_upright(FENCE, sx * (half - length_b / 2), sy * (half - s - t), wall_h(), length_b / 2, t))
    return out, zone


# One obstacle family per cell: (rng, difficulty, cfg, cell centre, usable half-width, wall
# height draw) -> boxes. Each draws from rng in a fixed order, so a seed gives one layout.

def _corridor(rng, d, cfg, centre, usable, wall_h):
    cx, cy = centre
    t = WALL_HALF_THICKNESS_M
    yaw = rng.integers(2) * math.pi / 2 + rng.uniform(-0.2, 0.2)
    width = _lerp(cfg.corridor_width_m, d)
    h = wall_h()
    out = []
    for side in (-1, 1):
        off = side * (width / 2 + t)
        out.append(_upright(WALL, cx - off * math.sin(yaw), cy + off * math.cos(yaw), h, 1.1, t, yaw))
    return out


def _platform(rng, d, cfg, centre, usable, wall_h):
    height = 0.02 + d * (cfg.max_platform_height_m - 0.02)
    p, run = rng.uniform(0.45, 0.6), 1.0
    yaw = rng.integers(4) * math.pi / 2
    u = np.array([math.cos(yaw), math.sin(yaw)])  # from the platform towards the ramp
    pc = np.array(centre) - u * run / 2
    edge = pc + u * p
    return [_upright(PLATFORM, pc[0], pc[1], height, p, p, yaw), _ramp(edge[0], edge[1], yaw + math.pi, height, run, 0.35)]


def _pond(rng, d, cfg, centre, usable, wall_h):
    depth = 0.02 + d * (cfg.max_deck_height_m - 0.02)
    yaw = rng.integers(2) * math.pi / 2
    u = np.array([math.cos(yaw), math.sin(yaw)])
    gap, run, deck = 0.1 + 0.2 * d, 0.6, 0.25  # deck: half-length along u
    out = []
    for side in (-1, 1):
        inner = np.array(centre) + side * u * (gap / 2 + run)  # the deck's inner edge
        deck_c = inner + side * u * deck
        out.append(_upright(POND, deck_c[0], deck_c[1], depth, deck, 0.7, yaw))
        climb = yaw if side > 0 else yaw + math.pi  # climbs from the gap to the deck
        out.append(_ramp(inner[0], inner[1], climb, depth, run, 0.7))
    return out


def _rough(rng, d, cfg, centre, usable, wall_h):
    cx, cy = centre
    yaw = rng.uniform(-math.pi, math.pi)
    c, s = math.cos(yaw), math.sin(yaw)
    tilt = cfg.max_slab_tilt_rad * d
    out = []
    for i in (-1, 1):
        for j in (-1, 1):
            lx, ly = i * 0.36, j * 0.36
            x, y = cx + c * lx - s * ly, cy + s * lx + c * ly
            lift = rng.uniform(0.0, 0.06 * d)
            out.append(_box(ROUGH, x, y, lift, 0.35, 0.35, 0.03, yaw, rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt)))
    return out


def _two_walls(rng, d, cfg, centre, usable, wall_h):
    cx, cy = centre
    yaw = rng.integers(2) * math.pi / 2 + rng.uniform(-0.3, 0.3)
    out = []
    for side in (-1, 1):
        length = rng.uniform(0.5, 0.9)
        along = rng.uniform(-(usable - length) * 0.5, (usable - length) * 0.5)
        off = side * 0.6
        x = cx + along * math.cos(yaw) - off * math.sin(yaw)
        y = cy + along * math.sin(yaw) + off * math.cos(yaw)
        out.append(_upright(WALL, x, y, wall_h(), length, WALL_HALF_THICKNESS_M, yaw))
    return out


def _one_wall(rng, d, cfg, centre, usable, wall_h):
    yaw = rng.uniform(-math.pi, math.pi)
    return [_upright(WALL, centre[0], centre[1], wall_h(), rng.uniform(0.6, 1.1), WALL_HALF_THICKNESS_M, yaw)]


def _clutter(rng, d, cfg, centre, usable, wall_h):
    count = int(round(5 * d))
    placed = []
    for _ in range(200):
        if len(placed) == count:
            break
        p = np.array(centre) + rng.uniform(-usable + 0.2, usable - 0.2, size=2)
        if all(np.linalg.norm(p - q) > 0.6 for q in placed):
            placed.append(p)
    out = []
    for p in placed:
        hx, hy = rng.uniform(0.1, 0.2, size=2)
        height = 0.05 + d * 0.25 * rng.uniform(0.6, 1.0)
        out.append(_upright(CLUTTER, p[0], p[1], height, hx, hy, rng.uniform(-math.pi, math.pi)))
    return out


_CELL_FEATURES = {"corridor": _corridor, "platform": _platform, "pond": _pond, "rough": _rough,
                  "walls2": _two_walls, "walls1": _one_wall, "clutter": _clutter}


def _footprint_mask(axis, kinds, centre, quat, half, grow, which):
    """Whether the points of the square grid axis x axis lie within `grow` of the yaw footprint
    of any box whose kind is in `which` -> bool [len(axis), len(axis)]. Each box only visits
    the grid window its bounding circle covers."""
    n, res, start = len(axis), axis[1] - axis[0], axis[0]
    mask = np.zeros((n, n), dtype=bool)
    for k, c, q, h in zip(kinds, centre, quat, half):
        if k not in which:
            continue
        yaw = math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
        # The planar half-extent of a tilted box grows with its tilt; bound it by adding h_z.
        ex, ey = (h[0], h[1]) if k not in (RAMP, ROUGH) else (h[0] + h[2], h[1] + h[2])
        reach = math.hypot(ex, ey) + grow
        i0 = max(0, int((c[0] - reach - start) / res))
        i1 = min(n, int((c[0] + reach - start) / res) + 2)
        j0 = max(0, int((c[1] - reach - start) / res))
        j1 = min(n, int((c[1] + reach - start) / res) + 2)
        if i0 >= i1 or j0 >= j1:
            continue
        rx = axis[i0:i1, None] - c[0]
        ry = axis[None, j0:j1] - c[1]
        lx = math.cos(yaw) * rx + math.sin(yaw) * ry
        ly = -math.sin(yaw) * rx + math.cos(yaw) * ry
        mask[i0:i1, j0:j1] |= (np.abs(lx) <= ex + grow) & (np.abs(ly) <= ey + grow)
    return mask


def _top(box):
    kind, c, q, h = box
    return c[2] + h[2] if kind not in (RAMP, ROUGH) else c[2] + np.linalg.norm(h)


def _spawns(rng, features, zone, cfg: ConstrainedConfig, half: float):
    """S checked spawn pairs, or None when this layout fails the reachability check."""
    res = 0.1
    axis = np.arange(-half + res / 2, half, res)
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    points = np.stack([gx.ravel(), gy.ravel()], -1)
    kinds = [f[0] for f in features]
    centre = [f[1] for f in features]
    quat = [f[2] for f in features]
    halves = [f[3] for f in features]
    tall = {i for i, f in enumerate(features) if _top(f) > cfg.step_height_m and f[0] not in (RAMP, ROUGH)}
    tall_kinds = [k if i in tall else -1 for i, k in enumerate(kinds)]
    blocking = {WALL, FENCE, PLATFORM, POND, CLUTTER}
    blocked = _footprint_mask(axis, tall_kinds, centre, quat, halves, cfg.robot_half_width_m, blocking).ravel()
    blocked |= np.max(np.abs(points), axis=-1) > half - cfg.robot_half_width_m
    labels, _ = ndimage.label(~blocked.reshape(gx.shape))
    zone_centre = np.array([(zone[0] + zone[2]) / 2, (zone[1] + zone[3]) / 2])
    zc = np.clip(((zone_centre + half) / res).astype(int), 0, len(axis) - 1)
    region = labels[zc[0], zc[1]]
    if region == 0:
        return None
    connected = (labels.ravel() == region)
    clear = ~_footprint_mask(axis, kinds, centre, quat, halves, cfg.spawn_clearance_m, set(range(1, 8))).ravel()
    clear &= np.max(np.abs(points), axis=-1) < half - 0.7
    in_zone = (points[:, 0] >= zone[0] - 0.5) & (points[:, 0] <= zone[2] + 0.5) & \
              (points[:, 1] >= zone[1] - 0.5) & (points[:, 1] <= zone[3] + 0.5)
    candidates = np.flatnonzero(connected & clear & ~in_zone)
    prey_ok = candidates[np.linalg.norm(points[candidates] - zone_centre, axis=-1) >= cfg.prey_min_zone_distance_m]
    if len(candidates) < 8 or len(prey_ok) < 8:
        return None
    draws = 8 * cfg.spawn_pairs
    pred = points[rng.choice(candidates, draws)] + rng.uniform(-res / 2, res / 2, size=(draws, 2))
    prey = points[rng.choice(prey_ok, draws)] + rng.uniform(-res / 2, res / 2, size=(draws, 2))
    keep = np.flatnonzero(np.linalg.norm(pred - prey, axis=-1) >= cfg.spawn_min_separation_m)[: cfg.spawn_pairs]
    if len(keep) < cfg.spawn_pairs:
        return None
    yaw = rng.uniform(-math.pi, math.pi, size=(cfg.spawn_pairs, 2))
    spawns = np.stack([np.concatenate([pred[keep], yaw[:, :1]], -1), np.concatenate([prey[keep], yaw[:, 1:]], -1)], 1)
    return spawns


def generate_layout(seed: int, difficulty: float, cfg: ConstrainedConfig = ConstrainedConfig(),
                    half_size_m: float = 5.0) -> Layout:
    """The layout of (seed, difficulty): the same arguments always give the same layout."""
    if not 0.0 <= difficulty <= 1.0:
        raise ValueError(f"difficulty must be in [0, 1], got {difficulty}")
    for attempt in range(100):
        rng = np.random.default_rng([seed, int(round(difficulty * 1_000_000)), attempt])
        features, zone = _features(rng, difficulty, cfg, half_size_m)
        if len(features) > BOX_SLOTS:
            raise AssertionError(f"layout has {len(features)} boxes, more than BOX_SLOTS={BOX_SLOTS}")
        spawns = _spawns(rng, features, zone, cfg, half_size_m)
        if spawns is None:
            continue
        centre = np.zeros((BOX_SLOTS, 3))
        centre[:, 2] = PARKED_Z_M
        quat = np.tile([1.0, 0.0, 0.0, 0.0], (BOX_SLOTS, 1))
        half = np.full((BOX_SLOTS, 3), 0.01)
        kind = np.full(BOX_SLOTS, PARKED, dtype=np.int32)
        for i, (k, c, q, h) in enumerate(features):
            kind[i], centre[i], quat[i], half[i] = k, c, q, h
        return Layout(seed, difficulty, centre, quat, half, kind, zone, spawns)
    raise RuntimeError(f"no reachable layout for seed {seed}, difficulty {difficulty} in 100 attempts")


@functools.lru_cache(maxsize=4)
def layout_bank(cfg: ConstrainedConfig, half_size_m: float) -> dict[str, np.ndarray]:
    """Every layout of every level, stacked: arrays [levels, layouts_per_level, ...]."""
    levels = []
    for level in range(cfg.levels):
        d = level / (cfg.levels - 1) if cfg.levels > 1 else 0.0
        levels.append([
            generate_layout(cfg.seed * 100003 + j, d, cfg, half_size_m) for j in range(cfg.layouts_per_level)
        ])
    stack = lambda name, dtype: np.array([[getattr(l, name) for l in lv] for lv in levels], dtype=dtype)  # noqa: E731
    half = stack("half", np.float32)
    return {
        "centre": stack("centre", np.float32),
        "quat": stack("quat", np.float32),
        "half": half,
        "rbound": np.linalg.norm(half, axis=-1).astype(np.float32),
        "kind": stack("kind", np.int32),
        "zone": stack("zone", np.float32),
        "spawns": stack("spawns", np.float32),
    }


# --- the device side ----------------------------------------------------------------------


class ConstrainedTerrain:
    """The terrain interface of sim/terrain/__init__.py for per-env box layouts."""

    name = "constrained"
    box_slots = BOX_SLOTS

    def __init__(self, env_config):
        self.cfg: ConstrainedConfig = env_config.constrained
        self.half_size_m = env_config.arena.half_size_m
        self.num_levels = self.cfg.levels
        self.bank = layout_bank(self.cfg, float(self.half_size_m))
        self._bank = {k: jnp.asarray(v) for k, v in self.bank.items() if k != "kind"}
        self.max_geom_pairs = self.cfg.max_geom_pairs
        self.box_geoms = None
        self.zone_geom = None

    def bind(self, mj_model):
        """Looks up the terrain geom ids in the compiled model."""
        self.box_geoms = np.array([mj_model.geom(f"terrain/box_{i:02d}").id for i in range(BOX_SLOTS)])
        self.zone_geom = mj_model.geom("terrain/safe_zone").id

    def level_of(self, difficulty: float) -> int:
        if not 0.0 <= difficulty <= 1.0:
            raise ValueError(f"difficulty must be in [0, 1], got {difficulty}")
        return int(round(difficulty * (self.num_levels - 1)))

    def difficulty_of(self, level):
        return jnp.asarray(level, jnp.float32) / max(self.num_levels - 1, 1)

    def sample_layout(self, key, level_cap):
        """A layout from the bank for one env: at the cap level with probability
        current_level_fraction, else uniformly at or below it."""
        k_mix, k_low, k_index = jax.random.split(key, 3)
        cap = jnp.clip(jnp.asarray(level_cap, jnp.int32), 0, self.num_levels - 1)
        lower = jax.random.randint(k_low, (), 0, cap + 1)
        level = jnp.where(jax.random.uniform(k_mix) < self.cfg.current_level_fraction, cap, lower)
        index = jax.random.randint(k_index, (), 0, self.cfg.layouts_per_level)
        return {
            "level": level.astype(jnp.int32),
            "index": index.astype(jnp.int32),
            "centre": self._bank["centre"][level, index],
            "quat": self._bank["quat"][level, index],
            "half": self._bank["half"][level, index],
            "rbound": self._bank["rbound"][level, index],
            "zone": self._bank["zone"][level, index],
        }

    def custom_layout(self, boxes_=(), zone=(4.0, 4.0, 5.0, 5.0), level: int = 0):
        """One env's layout from explicit boxes [(centre [3], quat [4], half [3]), ...] (the
        rest parked) and a safe-zone rectangle: for tests and scripted scenes."""
        if len(boxes_) > BOX_SLOTS:
            raise ValueError(f"at most {BOX_SLOTS} boxes, got {len(boxes_)}")
        centre = np.zeros((BOX_SLOTS, 3), np.float32)
        centre[:, 2] = PARKED_Z_M
        quat = np.tile(np.array([1, 0, 0, 0], np.float32), (BOX_SLOTS, 1))
        half = np.full((BOX_SLOTS, 3), 0.01, np.float32)
        for i, (c, q, h) in enumerate(boxes_):
            centre[i], quat[i], half[i] = c, q, h
        return {
            "level": jnp.asarray(level, jnp.int32),
            "index": jnp.asarray(-1, jnp.int32),
            "centre": jnp.asarray(centre),
            "quat": jnp.asarray(quat),
            "half": jnp.asarray(half),
            "rbound": jnp.asarray(np.linalg.norm(half, axis=-1)),
            "zone": jnp.asarray(zone, jnp.float32),
        }

    def sample_spawn(self, key, layout):
        pair = jax.random.randint(key, (), 0, self.cfg.spawn_pairs)
        spawn = self._bank["spawns"][layout["level"], layout["index"], pair]
        return {"predator": spawn[0], "prey": spawn[1]}

    @staticmethod
    def _zone_box(layout):
        """The safe zone's marker: (centre [3], half sizes [3]) of its thin box."""
        zone = layout["zone"]
        return (jnp.stack([(zone[0] + zone[2]) / 2, (zone[1] + zone[3]) / 2, 0.002]),
                jnp.stack([(zone[2] - zone[0]) / 2, (zone[3] - zone[1]) / 2, 0.002]))

    def place(self, data, layout):
        """The data with this env's boxes and zone marker posed where its layout puts them (one
        env, inside vmap). MuJoCo Warp poses a geom fixed to the world once, in make_data, and
        skips it in every later kinematics pass, so on Warp a layout must be written into the
        data at each reset; MJX's JAX implementation poses every geom from the model each pass."""
        zone_pos, _ = self._zone_box(layout)
        ids = self.box_geoms
        return data.replace(
            geom_xpos=data.geom_xpos.at[ids].set(layout["centre"]).at[self.zone_geom].set(zone_pos),
            geom_xmat=data.geom_xmat.at[ids].set(geometry.quat_to_mat(layout["quat"])),
        )

    def apply(self, model, layout):
        """The model with this env's layout in its terrain geoms (one env, inside vmap)."""
        zone_pos, zone_size = self._zone_box(layout)
        ids = self.box_geoms
        model = model.replace(
            geom_pos=model.geom_pos.at[ids].set(layout["centre"]).at[self.zone_geom].set(zone_pos),
            geom_quat=model.geom_quat.at[ids].set(layout["quat"]),
            geom_size=model.geom_size.at[ids].set(layout["half"]).at[self.zone_geom].set(zone_size),
            geom_rbound=model.geom_rbound.at[ids].set(layout["rbound"]),
        )
        if model.geom_aabb.ndim == 3:
            # MuJoCo Warp's broadphase reads each geom's local box ([ngeom, 2, 3]: centre, half
            # sizes); MJX's JAX implementation does not read it, so its layout stays untouched.
            model = model.replace(geom_aabb=model.geom_aabb.at[ids, 1].set(layout["half"])
                                  .at[self.zone_geom, 1].set(zone_size))
        return model

    def _rot(self, layout):
        return geometry.quat_to_mat(layout["quat"])

    def height(self, layout, xy):
        """Ground height [m] at planar points [..., 2] -> [...]: the highest box top or 0."""
        flat = xy.reshape(-1, 2)
        h = boxes.top_height(flat, layout["centre"], self._rot(layout), layout["half"])
        return h.reshape(xy.shape[:-1])

    def wall_distance(self, layout, origin, directions_xy, max_range_m: float):
        """Horizontal rays at the base's height [3] along planar directions [K, 2] to the first
        box face or arena wall, clipped at max_range_m -> [K]."""
        arena = boxes.arena_wall_distance(origin[:2], directions_xy, self.half_size_m, max_range_m)
        directions = jnp.concatenate([directions_xy, jnp.zeros_like(directions_xy[:, :1])], -1)
        box = boxes.ray_distance(origin, directions, layout["centre"], self._rot(layout), layout["half"], max_range_m)
        return jnp.minimum(arena, box)

    def in_safe_zone(self, layout, xy):
        zone = layout["zone"]
        return (xy[..., 0] >= zone[0]) & (xy[..., 0] <= zone[2]) & (xy[..., 1] >= zone[1]) & (xy[..., 1] <= zone[3])
