"""Scene composition: one arena spec plus two Go2 specs attached as `pred/` and `prey/`.

Composed with `mujoco.MjSpec` (DESIGN.md, sim/ contracts). The arena is a floor plane and four
boundary wall planes facing inward; planes are the cheapest MJX collision partner and a 10 m
square arena has nothing outside its walls, so infinite planes are exact here.

Collision filtering is done with contype / conaffinity bits (a pair collides when
`contype1 & conaffinity2 or contype2 & conaffinity1`):

| geom      | contype | conaffinity | collides with                     |
|-----------|---------|-------------|-----------------------------------|
| floor     | FLOOR   | 0           | feet, trunks                      |
| walls     | WALL    | 0           | calves, trunks                    |
| feet      | 0       | FLOOR       | floor                             |
| calves    | 0       | WALL        | walls                             |
| trunks    | TRUNK   | FLOOR|WALL|TRUNK | floor, walls, the other trunk  |
| terrain boxes | TERRAIN | 0       | feet, trunk proxies (constrained family) |
| trunk proxies | 0     | TERRAIN     | terrain boxes                     |

Terrain families with per-env geometry (sim/terrain/) add `terrain_boxes` static box geoms and
a visual safe-zone marker; the env moves and resizes them per env. Against terrain boxes each
trunk is two spheres (sphere-box runs ~1.3x faster than box-box in MJX) and the calves do not
collide (feet and trunk already stop a robot at a wall; calf-box pairs would add 8 per box).

No robot geom collides with a geom of its own robot (calves and feet carry no contype, and a
robot has one trunk geom), so self-collision is off without exclude lists. Thighs and hips are
visual only (thigh contacts cost 1.4-1.7x throughput). Every non-foot contact is frictionless
(condim 1): it only has to stop bodies going through walls, and a pyramidal condim-1 contact is
one constraint row instead of four.
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib

import mujoco
import numpy as np

from sim.game_config import ArenaConfig  # noqa: F401  (re-exported: the scene's settings)

ROLES = ("predator", "prey")
ROBOT_PREFIX = {"predator": "pred/", "prey": "prey/"}
LEGS = ("FL", "FR", "RL", "RR")
JOINTS_PER_LEG = ("hip", "thigh", "calf")
NUM_JOINTS = 12

GO2_XML = pathlib.Path(__file__).resolve().parent.parent / "assets" / "go2" / "go2.xml"

# Collision bits.
FLOOR_BIT = 1
WALL_BIT = 2
TRUNK_BIT = 8
TERRAIN_BIT = 16
TRUNK_PROXY_SPHERES = ((-0.13, 0.0, 0.0), (0.13, 0.0, 0.0))
TRUNK_PROXY_RADIUS_M = 0.06

# Standing pose per leg (abduction, hip, knee) in rad, the Go2 "home" pose.
DEFAULT_LEG_POSE = (0.0, 0.9, -1.8)
DEFAULT_JOINT_POS = np.array(DEFAULT_LEG_POSE * 4, dtype=np.float32)
# Trunk height at spawn: feet touch the floor at 0.287 m in the home pose (0.426 m * cos 0.9 +
# 0.022 m foot radius); spawning 1 cm higher lets the robot settle instead of starting in
# penetration.
SPAWN_HEIGHT_M = 0.297


@dataclasses.dataclass(frozen=True)
class RobotIds:
    """Indices of one robot inside the composed model (looked up by name once)."""

    trunk_body: int
    root_qpos: int  # start of the 7 free-joint qpos (x, y, z, qw, qx, qy, qz)
    root_qvel: int  # start of the 6 free-joint qvel (world linear, body angular)
    joint_qpos: np.ndarray  # [12] qpos addresses of the leg joints, order LEGS x JOINTS_PER_LEG
    joint_qvel: np.ndarray  # [12]
    actuators: np.ndarray  # [12] actuator ids in the same order
    trunk_geom: int
    trunk_proxy_geoms: np.ndarray  # the trunk's collision spheres against terrain boxes ([0] on flat)
    foot_geoms: np.ndarray  # [4]
    calf_geoms: np.ndarray  # [4]
    body_ids: np.ndarray  # all bodies of this robot (for mjx.ray bodyexclude)


@dataclasses.dataclass(frozen=True)
class SceneIds:
    predator: RobotIds
    prey: RobotIds
    floor_geom: int
    wall_geoms: np.ndarray  # [4]
    joint_range: np.ndarray  # [12, 2] per-joint limits, identical for both robots

    def robot(self, role: str) -> RobotIds:
        return getattr(self, role)


@dataclasses.dataclass(frozen=True)
class JointDrives:
    """The MJCF's PD servo of each leg joint, in LEGS x JOINTS_PER_LEG order ([12] each)."""

    kp: np.ndarray
    kd: np.ndarray
    torque_limit: np.ndarray


@functools.lru_cache(maxsize=1)
def mjcf_joint_drives() -> JointDrives:
    """kp, kd and |torque| limit of each leg joint as assets/go2/go2.xml's position actuators
    declare them (the defaults of `ActuatorConfig`)."""
    spec = mujoco.MjSpec.from_file(str(GO2_XML))
    by_name = {a.name: a for a in spec.actuators}
    names = [f"{leg}_{j}" for leg in LEGS for j in JOINTS_PER_LEG]
    acts = [by_name[n] for n in names]
    return JointDrives(
        kp=np.array([a.gainprm[0] for a in acts], np.float32),
        kd=np.array([-a.biasprm[2] for a in acts], np.float32),
        torque_limit=np.array([a.forcerange[1] for a in acts], np.float32),
    )


def _go2_spec(terrain: bool = False) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(GO2_XML))
    # The home key would be duplicated by attaching two robots; the env writes poses itself.
    for key in list(spec.keys):
        spec.delete(key)
    # The env computes each joint's torque itself every substep (PD, torque limit and the
    # optional DC motor line: sim/actuators.py), so in the scene the servos become plain
    # unlimited torque motors: ctrl is the joint torque [Nm].
    for act in spec.actuators:
        act.set_to_motor()
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
    for geom in spec.geoms:
        name = geom.name
        if name == "trunk":
            geom.contype, geom.conaffinity = TRUNK_BIT, FLOOR_BIT | WALL_BIT | TRUNK_BIT
        elif name.endswith("_foot"):
            geom.contype, geom.conaffinity = 0, FLOOR_BIT | (TERRAIN_BIT if terrain else 0)
        elif name.endswith("_calf"):
            geom.contype, geom.conaffinity = 0, WALL_BIT
    if terrain:
        trunk = spec.body("trunk")
        for i, pos in enumerate(TRUNK_PROXY_SPHERES):
            # Collision-only (alpha 0: renderers and mjx.ray skip it); the trunk's explicit
            # inertial keeps the mass unchanged.
            trunk.add_geom(
                name=f"trunk_proxy_{i}", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=[TRUNK_PROXY_RADIUS_M, 0, 0], pos=list(pos), contype=0, conaffinity=TERRAIN_BIT,
                condim=1, rgba=[0, 0, 0, 0], group=3, material="",
            )
    return spec


def _arena_spec(arena: ArenaConfig, terrain_boxes: int = 0, max_geom_pairs: int = -1) -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    spec.modelname = "pounce_flat_arena"
    # Solver settings belong to the scene; they mirror assets/go2/go2.xml.
    go2 = mujoco.MjSpec.from_file(str(GO2_XML))
    spec.option.timestep = go2.option.timestep
    spec.option.iterations = go2.option.iterations
    spec.option.ls_iterations = go2.option.ls_iterations
    spec.option.cone = go2.option.cone
    spec.option.impratio = go2.option.impratio
    spec.option.disableflags = go2.option.disableflags
    spec.add_numeric(name="max_contact_points", data=[arena.max_contact_points])
    if max_geom_pairs > 0:
        spec.add_numeric(name="max_geom_pairs", data=[max_geom_pairs])

    spec.add_material(name="floor", rgba=[0.55, 0.6, 0.55, 1.0])
    spec.add_material(name="wall", rgba=[0.75, 0.72, 0.65, 1.0])
    spec.add_material(name="predator", rgba=[0.8, 0.2, 0.15, 1.0])
    spec.add_material(name="prey", rgba=[0.15, 0.35, 0.85, 1.0])
    spec.add_material(name="terrain", rgba=[0.62, 0.55, 0.45, 1.0])
    spec.add_material(name="safe_zone", rgba=[0.2, 0.8, 0.3, 0.35])

    world = spec.worldbody
    world.add_light(pos=[0, 0, 6], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])
    half = arena.half_size_m
    world.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[half, half, 0.1],
        material="floor", contype=FLOOR_BIT, conaffinity=0, condim=3, friction=[0.8, 0.02, 0.01],
    )
    h = arena.wall_height_m / 2
    s = np.sqrt(0.5)
    # Plane normals (local +z) point into the arena.
    walls = {
        "wall_east": ([half, 0, h], [s, 0, -s, 0], [h, half, 0.1]),  # normal -x
        "wall_west": ([-half, 0, h], [s, 0, s, 0], [h, half, 0.1]),  # normal +x
        "wall_north": ([0, half, h], [s, s, 0, 0], [half, h, 0.1]),  # normal -y
        "wall_south": ([0, -half, h], [s, -s, 0, 0], [half, h, 0.1]),  # normal +y
    }
    for name, (pos, quat, size) in walls.items():
        world.add_geom(
            name=name, type=mujoco.mjtGeom.mjGEOM_PLANE, pos=pos, quat=quat, size=size,
            material="wall", contype=WALL_BIT, conaffinity=0, condim=1,
        )
    # Terrain slots start parked under the floor; the env writes each env's layout into them.
    for i in range(terrain_boxes):
        world.add_geom(
            name=f"terrain/box_{i:02d}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.01, 0.01, 0.01],
            pos=[0, 0, -5.0], material="terrain", contype=TERRAIN_BIT, conaffinity=0, condim=1,
            friction=[0.8, 0.02, 0.01],
        )
    if terrain_boxes:
        world.add_geom(
            name="terrain/safe_zone", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.5, 0.5, 0.002],
            pos=[0, 0, -5.0], material="safe_zone", contype=0, conaffinity=0, group=2,
        )
    return spec


def build_spec(arena: ArenaConfig = ArenaConfig(), terrain_boxes: int = 0, max_geom_pairs: int = -1) -> mujoco.MjSpec:
    """The composed scene spec: arena (+ terrain slots) + two Go2s as `pred/` and `prey/`."""
    spec = _arena_spec(arena, terrain_boxes, max_geom_pairs)
    for role, x in (("predator", -1.0), ("prey", 1.0)):
        frame = spec.worldbody.add_frame(pos=[x, 0.0, 0.0])
        spec.attach(_go2_spec(terrain=terrain_boxes > 0), prefix=ROBOT_PREFIX[role], frame=frame)
        spec.geom(ROBOT_PREFIX[role] + "trunk").material = role
    return spec


def _robot_ids(model: mujoco.MjModel, prefix: str) -> RobotIds:
    def joint(name):
        return model.joint(prefix + name)

    names = [f"{leg}_{j}" for leg in LEGS for j in JOINTS_PER_LEG]
    root = joint("root")
    trunk_body = model.body(prefix + "trunk").id
    body_ids = np.array(
        [b for b in range(model.nbody) if model.body(b).name.startswith(prefix)], dtype=np.int32
    )
    return RobotIds(
        trunk_body=trunk_body,
        root_qpos=int(root.qposadr[0]),
        root_qvel=int(root.dofadr[0]),
        joint_qpos=np.array([joint(n + "_joint").qposadr[0] for n in names], dtype=np.int32),
        joint_qvel=np.array([joint(n + "_joint").dofadr[0] for n in names], dtype=np.int32),
        actuators=np.array([model.actuator(prefix + n).id for n in names], dtype=np.int32),
        trunk_geom=model.geom(prefix + "trunk").id,
        trunk_proxy_geoms=np.array(
            [g for g in range(model.ngeom) if model.geom(g).name.startswith(prefix + "trunk_proxy_")], dtype=np.int32),
        foot_geoms=np.array([model.geom(f"{prefix}{leg}_foot").id for leg in LEGS], dtype=np.int32),
        calf_geoms=np.array([model.geom(f"{prefix}{leg}_calf").id for leg in LEGS], dtype=np.int32),
        body_ids=body_ids,
    )


def scene_ids(model: mujoco.MjModel) -> SceneIds:
    predator = _robot_ids(model, ROBOT_PREFIX["predator"])
    prey = _robot_ids(model, ROBOT_PREFIX["prey"])
    joint_range = np.array(
        [model.jnt_range[model.jnt_qposadr.tolist().index(a)] for a in predator.joint_qpos],
        dtype=np.float32,
    )
    return SceneIds(
        predator=predator,
        prey=prey,
        floor_geom=model.geom("floor").id,
        wall_geoms=np.array(
            [model.geom(n).id for n in ("wall_east", "wall_west", "wall_north", "wall_south")],
            dtype=np.int32,
        ),
        joint_range=joint_range,
    )


@functools.lru_cache(maxsize=4)
def build_model(arena: ArenaConfig = ArenaConfig(), terrain_boxes: int = 0,
                max_geom_pairs: int = -1) -> tuple[mujoco.MjModel, SceneIds]:
    """Compiles the scene once per (arena, terrain slots) (cached: the MjModel is read-only)."""
    model = build_spec(arena, terrain_boxes, max_geom_pairs).compile()
    return model, scene_ids(model)


def home_qpos(model: mujoco.MjModel, ids: SceneIds) -> np.ndarray:
    """qpos with both robots upright in the home pose (predator at x=-1, prey at x=+1)."""
    qpos = np.array(model.qpos0, dtype=np.float64)
    for role, x in (("predator", -1.0), ("prey", 1.0)):
        r = ids.robot(role)
        qpos[r.root_qpos : r.root_qpos + 7] = [x, 0.0, SPAWN_HEIGHT_M, 1, 0, 0, 0]
        qpos[r.joint_qpos] = DEFAULT_JOINT_POS
    return qpos
