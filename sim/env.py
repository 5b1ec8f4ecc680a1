"""The batched two-Go2 predator-prey env on MJX (paper §3.2-3.5, §4, Appendices A-B).

Functional and brax-like: `reset(key, spawn=None) -> State` and `step(State, actions) -> State`
are pure, jitted and batched over `num_envs`; the per-env logic is written for one env and
vmapped. Physics runs at 200 Hz with 4 substeps per 50 Hz policy step; each robot's 12-d action
in [-1, 1] becomes PD joint targets `default_pose + action_scale * a`, clipped to the joint
ranges, and the joint drives (sim/actuators.py) turn them into torques every substep.

Finished envs are reset inside `step`: the returned state already holds the new episode's
physics and observations, while `done`, `outcome`, `reward` and `info["final_critic_obs"]`
describe the step that ended the old one (what GAE needs to bootstrap a timeout).

Each env carries its terrain layout in `info["layout"]` (sim/terrain/; a reset draws one under
the env's `info["level_cap"]`) and the policy's recurrent memory in `info["memory"]` (zeroed
when an episode ends). Vision variants add per-role `lidar`, `visible` and `estimator_target`
to the observations (sim/lidar.py).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from sim import estimator, geometry, lidar, observations, rewards, warp_backend
from sim.actuators import JointDrive
from sim.game_config import ActuatorConfig, WarpConfig, check_game
from sim.mjx_import import mjx
from sim.mjx_import import support as mjx_support
from sim.outcome import PRIORITY, TERMINATED, TRUNCATED, Outcome
from sim.scene import (
    DEFAULT_JOINT_POS,
    NUM_JOINTS,
    ROLES,
    SPAWN_HEIGHT_M,
    ArenaConfig,
    RobotIds,
    build_model,
    home_qpos,
)
from sim.terrain import TERRAINS, ConstrainedConfig

ROLE_ONE_HOT = {"predator": (1.0, 0.0), "prey": (0.0, 1.0)}
OPPONENT = {"predator": "prey", "prey": "predator"}
GRAVITY_WORLD = jnp.array([0.0, 0.0, -1.0])
FOOT_CONTACT_N = 1.0  # a foot "touches" above this normal force (critic's foot_contact slot)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    terrain: str = "flat"
    """Terrain family (sim/terrain/): "flat" or "constrained"."""
    obs: str = "privileged"
    difficulty: float = 0.0
    """Starting difficulty in [0, 1]: every env's level cap at reset (the curriculum raises it)."""
    arena: ArenaConfig = ArenaConfig()
    constrained: ConstrainedConfig = ConstrainedConfig()
    substeps: int = 4
    """Physics steps per policy step: 200 Hz physics, 50 Hz policy (Appendix A)."""
    episode_steps: int = 1000
    """T_max: TIMEOUT after this many policy steps (20 s)."""
    capture_radius_m: float = 0.55
    """CAUGHT when the planar base-to-base distance drops below this (§3.2)."""
    actuators: ActuatorConfig = ActuatorConfig()
    """The joint drives: gains, torque limits, DC motor line, action scale and clip
    (sim/game_config.py, sim/actuators.py)."""
    spawn_min_separation_m: float = 2.0
    spawn_max_separation_m: float | None = None
    """Flat arena: the prey spawns between the min and max planar distance from the predator
    (None: anywhere in the arena at least the min away)."""
    spawn_wall_margin_m: float = 1.0
    """Spawns keep this far from the walls."""
    collision_termination: bool = False
    """The paper's invalid collision (§3.5, part of its Table 2 failure rate): a robot whose trunk
    or a calf touches a wall or a terrain obstacle with more than collision_force_n ends the
    episode as that robot's fall (PRED_FELL / PREY_FELL, with its fall penalty)."""
    collision_force_n: float = 1.0
    random_episode_start: bool = False
    """At `reset` each env's first episode starts at a uniformly random step in [0, T_max), as
    legged_gym does, so that the first timeouts do not all land in one rollout. Only the first
    episode after a reset; the evaluator and `benchmarks/checkpoint_outcomes.py` reset with
    whole episodes (`reset(..., random_start=False)`)."""
    fall_gravity_xy: float = 0.7
    """eq. 16 threshold on |g_x| and |g_y| of the body-frame gravity (about 44 deg of tilt)."""
    fall_min_height_m: float = 0.12
    """A trunk this low above the ground has collapsed: FELL too (the trunk box is 0.057 m
    half-height, the standing trunk is at 0.26 m)."""
    observation: observations.ObservationConfig = observations.ObservationConfig()
    lidar: lidar.LidarConfig = lidar.LidarConfig()
    """The vision variants' LiDAR (sim/lidar.py)."""
    estimator: estimator.EstimatorConfig = estimator.EstimatorConfig()
    """The vision variants' opponent-state estimator (sim/estimator.py): its GRU memory rides
    in the env state (info["memory"]) and is zeroed at every auto-reset."""
    reward: rewards.RewardConfig = rewards.RewardConfig()
    """[env.reward]: instinct parameters and every term's weight, per role (sim/game_config.py)."""
    impl: str = "jax"
    """How MJX steps the physics: "jax" (its JAX implementation) or "warp" (MuJoCo Warp through
    MJX; needs warp-lang, the `warp` extra). The same game either way (not in sim_version)."""
    warp: WarpConfig = WarpConfig()
    """[env.warp]: MuJoCo Warp's contact and constraint buffer sizes and CUDA-graph mode (impl = "warp" only)."""

    def __post_init__(self):
        check_game(self)

    @property
    def sim_version(self) -> str:
        """The game's name in results: SIM_VERSION plus a hash of this config."""
        from sim import SIM_VERSION
        from sim.game_config import game_version

        return game_version(SIM_VERSION, self)


class RobotState(NamedTuple):
    """One robot's kinematic state read from qpos / qvel (one env)."""

    pos: jax.Array  # [3] world
    quat: jax.Array  # [4] (w, x, y, z)
    yaw: jax.Array  # ()
    lin_vel_world: jax.Array  # [3]
    lin_vel_body: jax.Array  # [3]
    ang_vel_body: jax.Array  # [3]
    gravity_body: jax.Array  # [3]
    joint_pos: jax.Array  # [12] absolute
    joint_vel: jax.Array  # [12]

    def proprio(self):
        """eq. 2 (33): v, omega, g, q - q_default, qdot."""
        return jnp.concatenate(
            [self.lin_vel_body, self.ang_vel_body, self.gravity_body,
             self.joint_pos - DEFAULT_JOINT_POS, self.joint_vel]
        )


@flax.struct.dataclass
class State:
    """Batched env state; every array has a leading [num_envs] axis."""

    data: mjx.Data
    obs: dict[str, dict[str, jax.Array]]  # role -> {"actor": [B, n_actor], "critic": [B, n_critic]}
    reward: dict[str, dict[str, jax.Array]]  # role -> {"shaping"|"sparse"|"regularization": [B]}
    done: jax.Array  # [B] float32, 1 where an episode ended at this step
    outcome: jax.Array  # [B] int32 Outcome code of the episode that ended (NONE otherwise)
    metrics: dict[str, jax.Array]  # name -> [B]
    info: dict[str, Any]


class Contacts(NamedTuple):
    """One step's contact forces as the rewards and terminations read them, per role: the
    normal force on each of the 5 penalized geom groups (trunk, 4 calves) from anything and from
    walls and obstacles only, whether the latter is an invalid collision, and the feet's forces."""

    penalized: dict
    from_obstacles: dict
    collided: dict
    foot_normal: dict
    foot_tangential: dict


def _robot_state(qpos, qvel, r: RobotIds) -> RobotState:
    quat = qpos[r.root_qpos + 3 : r.root_qpos + 7]
    rot = geometry.quat_to_mat(quat)
    lin_vel_world = qvel[r.root_qvel : r.root_qvel + 3]
    return RobotState(
        pos=qpos[r.root_qpos : r.root_qpos + 3],
        quat=quat,
        yaw=geometry.yaw_of_quat(quat),
        lin_vel_world=lin_vel_world,
        lin_vel_body=rot.T @ lin_vel_world,
        # A free joint's angular qvel is already in the body frame.
        ang_vel_body=qvel[r.root_qvel + 3 : r.root_qvel + 6],
        gravity_body=rot.T @ GRAVITY_WORLD,
        joint_pos=qpos[r.joint_qpos],
        joint_vel=qvel[r.joint_qvel],
    )


def planar_distance(a: RobotState, b: RobotState):
    return jnp.linalg.norm(a.pos[:2] - b.pos[:2])


class PredatorPreyEnv:
    """Two Go2s, predator and prey, `num_envs` at a time. Build with `sim.make_env`."""

    def __init__(self, config: EnvConfig, num_envs: int):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if config.terrain not in TERRAINS:
            raise ValueError(f"unknown terrain {config.terrain!r}; known: {sorted(TERRAINS)}")
        self.config = config
        self.num_envs = num_envs
        self.terrain = TERRAINS[config.terrain](config)
        self.initial_level = self.terrain.level_of(config.difficulty)
        self.mj_model, self.ids = build_model(
            config.arena, self.terrain.box_slots, getattr(self.terrain, "max_geom_pairs", -1)
        )
        self.terrain.bind(self.mj_model)
        if config.impl == "warp":
            warp_backend.require()
            self.model = warp_backend.put_model(self.mj_model, config.warp.graph_mode)
        else:
            self.model = mjx.put_model(self.mj_model)
        self.ctrl_dt_s = float(self.mj_model.opt.timestep) * config.substeps
        self.actor_slots = observations.variant_slots(config.observation, config.obs)
        self.critic_slots = observations.critic_slots(config.observation)
        self.obs_size = {
            "actor": observations.width(self.actor_slots),
            "critic": observations.width(self.critic_slots),
        }
        self.action_size = NUM_JOINTS
        self._qpos_home = jnp.asarray(home_qpos(self.mj_model, self.ids), dtype=jnp.float32)
        if config.impl == "warp":
            # Warp's contact buffer is shared by the whole batch; its constraint rows are per env.
            self._data_template = mjx.make_data(
                self.mj_model, impl="warp", naconmax=num_envs * config.warp.contacts_per_env,
                njmax=config.warp.constraint_rows_per_env)
        else:
            self._data_template = mjx.make_data(self.model)
        self.drive = JointDrive(config.actuators, self.ids.joint_range[:, 0], self.ids.joint_range[:, 1])
        both = (self.ids.predator, self.ids.prey)
        self._joint_qpos = np.stack([r.joint_qpos for r in both])  # [2, 12]
        self._joint_qvel = np.stack([r.joint_qvel for r in both])
        self._actuators = np.stack([r.actuators for r in both])
        obstacle = np.zeros(self.mj_model.ngeom, bool)
        obstacle[self.ids.wall_geoms] = True
        obstacle[[g for g in range(self.mj_model.ngeom) if self.mj_model.geom(g).name.startswith("terrain/box_")]] = True
        self._obstacle_geoms = jnp.asarray(obstacle)
        if config.impl == "jax":
            self._contact_dims = sorted(set(np.asarray(self._data_template._impl.contact.dim).tolist()))
        angles = np.arange(config.observation.wall_rays) * 2 * np.pi / config.observation.wall_rays
        self._wall_ray_dirs = jnp.asarray(np.stack([np.cos(angles), np.sin(angles)], -1), jnp.float32)
        gx, gy = np.meshgrid(
            config.observation.height_scan_x_m, config.observation.height_scan_y_m, indexing="ij"
        )
        self._scan_points = jnp.asarray(np.stack([gx.ravel(), gy.ravel()], -1), jnp.float32)
        self.lidar = None
        self.memory_size = config.estimator.gru if config.obs in observations.VISION_VARIANTS else 0
        if config.obs in observations.VISION_VARIANTS:
            opponent = {
                "predator": lidar.visible_geoms(self.mj_model, self.ids.prey.body_ids),
                "prey": lidar.visible_geoms(self.mj_model, self.ids.predator.body_ids),
            }
            planes = [self.ids.floor_geom, *self.ids.wall_geoms]
            self.lidar = lidar.Lidar(config.lidar, self.mj_model, planes, opponent)
        self.reset = jax.jit(self._reset, static_argnames=("random_start",))
        self.step = jax.jit(self._step)

    # --- spawning -------------------------------------------------------------------------

    def _spawn_qpos(self, spawn, layout):
        qpos = self._qpos_home
        for role in ROLES:
            r = self.ids.robot(role)
            x, y, yaw = spawn[role][0], spawn[role][1], spawn[role][2]
            z = SPAWN_HEIGHT_M + self.terrain.height(layout, jnp.stack([x, y]))
            root = jnp.concatenate([jnp.stack([x, y, z]), geometry.quat_from_yaw(yaw)])
            qpos = qpos.at[r.root_qpos : r.root_qpos + 7].set(root)
        return qpos

    def _place_terrain(self, data, layout):
        """On Warp, the layout's world-fixed geoms posed in the data (Warp's kinematics skips
        them: sim/terrain/constrained.py's `place`); the jax implementation poses them itself."""
        return self.terrain.place(data, layout) if self.config.impl == "warp" else data

    # --- observations ---------------------------------------------------------------------

    def _features(self, role, me: RobotState, opp: RobotState, history, step, foot_normal, layout):
        """Every slot of the observation table for one role, one env."""
        cfg = self.config
        ocfg = cfg.observation
        base_xy = me.pos[:2]
        ground = self.terrain.height(layout, base_xy)
        ray_dirs_world = geometry.yaw_frame_to_world(self._wall_ray_dirs, me.yaw)
        wall = self.terrain.wall_distance(layout, me.pos, ray_dirs_world, ocfg.wall_ray_range_m)
        scan_world = base_xy + geometry.yaw_frame_to_world(self._scan_points, me.yaw)
        return {
            "base_lin_vel": me.lin_vel_body,
            "base_ang_vel": me.ang_vel_body,
            "projected_gravity": me.gravity_body,
            "joint_pos": me.joint_pos - DEFAULT_JOINT_POS,
            "joint_vel": me.joint_vel,
            "role": jnp.asarray(ROLE_ONE_HOT[role]),
            "time_to_go": jnp.reshape((cfg.episode_steps - step) / cfg.episode_steps, (1,)),
            "proprio_history": history.reshape(-1),
            "opponent_rel_pos": geometry.world_to_yaw_frame(opp.pos - me.pos, me.yaw),
            "opponent_rel_vel": geometry.world_to_yaw_frame(opp.lin_vel_world - me.lin_vel_world, me.yaw),
            "heading": jnp.stack([jnp.cos(me.yaw), jnp.sin(me.yaw)]),
            "wall_distance": wall / ocfg.wall_ray_range_m,
            "height_scan": self.terrain.height(layout, scan_world) - ground,
            "base_height": jnp.reshape(me.pos[2] - ground, (1,)),
            "foot_contact": (foot_normal > FOOT_CONTACT_N).astype(jnp.float32),
        }

    def _observe(self, robots, histories, step, foot_normal, layout):
        obs = {}
        for role in ROLES:
            f = self._features(
                role, robots[role], robots[OPPONENT[role]], histories[role], step, foot_normal[role], layout
            )
            obs[role] = {
                "actor": jnp.concatenate([f[s.name] for s in self.actor_slots]),
                "critic": jnp.concatenate([f[s.name] for s in self.critic_slots]),
            }
        return obs

    def _with_vision(self, obs, data, layout):
        """Adds each role's LiDAR ranges [K] (uint8 codes), ground-truth visibility () and the estimator's
        targets [6] (opponent position and velocity in the egocentric yaw frame) to obs.
        `data` must have its kinematics (geom poses) up to date."""
        if self.lidar is None:
            return obs
        robots = {role: _robot_state(data.qpos, data.qvel, self.ids.robot(role)) for role in ROLES}
        terrain_boxes = None
        if "centre" in layout:
            terrain_boxes = (layout["centre"], geometry.quat_to_mat(layout["quat"]), layout["half"])
        out = {}
        for role in ROLES:
            me, opp = robots[role], robots[OPPONENT[role]]
            distance, hit = self.lidar.scan(role, me.pos, me.yaw, data.geom_xpos, data.geom_xmat, terrain_boxes)
            target = jnp.concatenate([
                geometry.world_to_yaw_frame(opp.pos - me.pos, me.yaw),
                geometry.world_to_yaw_frame(opp.lin_vel_world - me.lin_vel_world, me.yaw),
            ])
            out[role] = {**obs[role], "lidar": self.lidar.quantize(distance),
                         "visible": jnp.any(hit).astype(jnp.float32), "estimator_target": target}
        return out

    # --- contacts -------------------------------------------------------------------------

    def _penalized_geoms(self, role):
        """The geoms of Appendix B's collision penalty, as 5 index groups: the trunk (with its
        terrain proxy spheres) and the 4 calves."""
        r = self.ids.robot(role)
        return [np.array([r.trunk_geom, *r.trunk_proxy_geoms]), *[np.array([g]) for g in r.calf_geoms]]

    def _geom_contact_forces(self, data):
        """Batched: per-geom summed contact normal and tangential force [N], and the part of the
        normal force that walls and terrain obstacles exert -> ([B, ngeom], [B, ngeom], [B, ngeom]).
        The jax implementation keeps each env's contacts in that env's data; Warp keeps the whole
        batch's in one buffer (sim/warp_backend.py)."""
        if self.config.impl == "warp":
            return warp_backend.geom_contact_forces(data, self.mj_model.ngeom, self._obstacle_geoms)
        return jax.vmap(self._geom_contact_forces_one)(data)

    def _geom_contact_forces_one(self, data):
        """One env's _geom_contact_forces on the jax implementation -> ([ngeom],) * 3."""
        ngeom = self.mj_model.ngeom
        normal = jnp.zeros(ngeom)
        tangential = jnp.zeros(ngeom)
        obstacle = jnp.zeros(ngeom)
        contact = data._impl.contact
        for dim in self._contact_dims:
            # The cone type (all contact_force_dim reads of the model) is the same in every layout.
            force, idx = mjx_support.contact_force_dim(self.model, data, dim)
            geom = contact.geom[idx]
            active = contact.dist[idx] <= contact.includemargin[idx]
            fn = jnp.where(active, force[:, 0], 0.0)
            ft = jnp.where(active, jnp.linalg.norm(force[:, 1:3], axis=-1), 0.0)
            for side in (0, 1):
                normal = normal.at[geom[:, side]].add(fn)
                tangential = tangential.at[geom[:, side]].add(ft)
                from_obstacle = self._obstacle_geoms[geom[:, 1 - side]]
                obstacle = obstacle.at[geom[:, side]].add(jnp.where(from_obstacle, fn, 0.0))
        return normal, tangential, obstacle

    # --- reset ----------------------------------------------------------------------------

    def _episode_start(self, spawn, layout):
        """qpos, robots and histories of a fresh episode in one env."""
        qpos = self._spawn_qpos(spawn, layout)
        qvel = jnp.zeros(self.mj_model.nv)
        robots = {role: _robot_state(qpos, qvel, self.ids.robot(role)) for role in ROLES}
        histories = {
            role: jnp.tile(robots[role].proprio()[None], (self.config.observation.history_len, 1))
            for role in ROLES
        }
        return qpos, qvel, robots, histories

    def _reset_one(self, key, spawn, level_cap, layout=None, start_step=0):
        key, layout_key, spawn_key = jax.random.split(key, 3)
        if layout is None:
            layout = self.terrain.sample_layout(layout_key, level_cap)
        if spawn is None:
            spawn = self.terrain.sample_spawn(spawn_key, layout)
        qpos, qvel, robots, histories = self._episode_start(spawn, layout)
        data = self._data_template.replace(qpos=qpos, qvel=qvel, ctrl=jnp.zeros(self.mj_model.nu))
        data = mjx.kinematics(self.terrain.apply(self.model, layout), self._place_terrain(data, layout))
        step = jnp.asarray(start_step, jnp.int32)
        no_contact = {role: jnp.zeros(4) for role in ROLES}
        obs = self._observe(robots, histories, step, no_contact, layout)
        obs = self._with_vision(obs, data, layout)
        zeros12 = jnp.zeros(NUM_JOINTS)
        info = {
            "rng": key,
            "step": step,
            "prev_action": {role: zeros12 for role in ROLES},
            "prev_torque": {role: zeros12 for role in ROLES},
            "prev_joint_vel": {role: zeros12 for role in ROLES},
            "history": histories,
            "prev_distance": planar_distance(robots["predator"], robots["prey"]),
            "terminated": jnp.zeros(()),
            "truncated": jnp.zeros(()),
            "final_critic_obs": {role: obs[role]["critic"] for role in ROLES},
            "episode_length": jnp.zeros((), jnp.int32),
            "layout": layout,
            "level_cap": jnp.asarray(level_cap, jnp.int32),
            "memory": {role: jnp.zeros(self.memory_size) for role in ROLES},
        }
        reward = {role: {g: jnp.zeros(()) for g in ("shaping", "sparse", "regularization")} for role in ROLES}
        metrics = self._zero_metrics()
        return State(data, obs, reward, jnp.zeros(()), jnp.zeros((), jnp.int32), metrics, info)

    def _zero_metrics(self):
        shapes = jax.eval_shape(self._metrics_shape_probe)
        return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

    def _metrics_shape_probe(self):
        x = rewards.RewardInputs(
            *([jnp.zeros(3)] * 3), *([jnp.zeros(12)] * 7), jnp.zeros(5), jnp.zeros(5), jnp.zeros(4), jnp.zeros(4),
            jnp.zeros(()), *([jnp.zeros((), bool)] * 4), jnp.zeros(()), self.ctrl_dt_s,
        )
        metrics = {}
        for role in ROLES:
            metrics.update(rewards.role_rewards(role, x, self.config.reward)[1])
        metrics.update(self._step_metrics_template())
        return metrics

    def _step_metrics_template(self):
        z = jnp.zeros(())
        return {
            "distance_m": z,
            "terrain_level": jnp.zeros((), jnp.int32),
            "at_level_cap": z,
            "planar_speed/predator": z,
            "planar_speed/prey": z,
            "collided/predator": z,
            "collided/prey": z,
            "episode_length": jnp.zeros((), jnp.int32),
        }

    def _reset(self, key, spawn=None, level_cap=None, layout=None, random_start=None):
        """Batched reset: one PRNG key -> State with num_envs fresh episodes.

        spawn optionally fixes {"predator": (x, y, yaw), "prey": (x, y, yaw)}, each of shape
        [3] (all envs) or [num_envs, 3]. level_cap (scalar or [num_envs]) is the highest
        terrain difficulty level a reset may draw; default: the config's difficulty. layout
        optionally fixes the first episode's terrain layout (one env's layout, or batched over
        envs; e.g. `terrain.custom_layout(...)`); later episodes draw theirs. random_start
        (default: the config's random_episode_start) starts each first episode at a random
        step; pass False for whole episodes.
        """
        keys = jax.random.split(key, self.num_envs)
        if self.config.random_episode_start if random_start is None else random_start:
            start = jax.random.randint(jax.random.fold_in(key, 1), (self.num_envs,), 0, self.config.episode_steps)
        else:
            start = jnp.zeros((self.num_envs,), jnp.int32)
        cap = self.initial_level if level_cap is None else level_cap
        cap = jnp.broadcast_to(jnp.asarray(cap, jnp.int32), (self.num_envs,))
        if spawn is not None:
            spawn = {
                role: jnp.broadcast_to(jnp.asarray(spawn[role], jnp.float32), (self.num_envs, 3))
                for role in ROLES
            }
        if layout is not None:
            single = jax.eval_shape(lambda: self.terrain.sample_layout(jax.random.PRNGKey(0), 0))
            layout = jax.tree_util.tree_map(
                lambda x, s: jnp.broadcast_to(jnp.asarray(x, s.dtype), (self.num_envs, *s.shape)), layout, single
            )
        return jax.vmap(self._reset_one)(keys, spawn, cap, layout, start)

    def set_level_cap(self, state: State, level_cap) -> State:
        """The state with a new terrain level cap (scalar or [num_envs]); each env draws its
        next layout under it at its next reset. A traced value: no recompile."""
        cap = jnp.broadcast_to(jnp.asarray(level_cap, jnp.int32), (self.num_envs,))
        return state.replace(info={**state.info, "level_cap": cap})

    # --- step -----------------------------------------------------------------------------

    def _fell(self, robot: RobotState, layout):
        """eq. 16 (|g_x| or |g_y| past the threshold), plus two cases eq. 16 cannot see: an
        upside-down trunk (g_z > 0, where g_x = g_y = 0) and a collapsed one (too low)."""
        g = robot.gravity_body
        tilted = (jnp.abs(g[0]) > self.config.fall_gravity_xy) | (jnp.abs(g[1]) > self.config.fall_gravity_xy)
        inverted = g[2] > 0.0
        low = robot.pos[2] - self.terrain.height(layout, robot.pos[:2]) < self.config.fall_min_height_m
        return tilted | inverted | low

    # --- one env's step, as the list of its parts (each pure) --------------------------------

    def _advance_one(self, state: State, actions):
        """-> (the data after this step's physics, the clipped actions)."""
        model = self.terrain.apply(self.model, state.info["layout"])
        clipped = {role: self.drive.clip_action(actions[role]) for role in ROLES}
        return self._physics(model, state.data, clipped), clipped

    def _finish_one(self, state: State, data, clipped, forces):
        """The rest of one env's step, after the physics and the batch's contact forces."""
        info = state.info
        layout = info["layout"]
        robots = {role: _robot_state(data.qpos, data.qvel, self.ids.robot(role)) for role in ROLES}
        step = info["step"] + 1
        distance = planar_distance(robots["predator"], robots["prey"])
        contacts = self._contacts(*forces)
        fell = {role: self._fell(robots[role], layout) | (self.config.collision_termination & contacts.collided[role])
                for role in ROLES}
        outcome, terminated, truncated = self._outcome(robots, distance, step, fell, layout)
        reward, metrics = self._rewards(info, data, robots, distance, contacts, fell, outcome, clipped)
        histories = {role: jnp.concatenate([info["history"][role][1:], robots[role].proprio()[None]]) for role in ROLES}
        obs = self._observe(robots, histories, step, contacts.foot_normal, layout)  # kept for bootstrapping
        done = terminated | truncated
        data, new_info, obs_next = self._auto_reset(info, data, done, robots, histories, obs, step, distance, clipped)
        new_info.update(terminated=terminated.astype(jnp.float32), truncated=truncated.astype(jnp.float32))
        metrics.update(distance_m=distance, terrain_level=layout["level"], episode_length=step,
                       at_level_cap=(layout["level"] == info["level_cap"]).astype(jnp.float32))
        return State(data=data, obs=obs_next, reward=reward, done=done.astype(jnp.float32), outcome=outcome,
                     metrics=metrics, info=new_info)

    def _physics(self, model, data, clipped_actions):
        """`substeps` MJX steps; the PD law runs at the physics rate, on each substep's own joint
        state, toward the targets of this step's actions."""
        target = jnp.stack([self.drive.target(clipped_actions[role]) for role in ROLES])  # [2, 12]

        def substep(d, _):
            torque = self.drive.torque(target, d.qpos[self._joint_qpos], d.qvel[self._joint_qvel])
            d = d.replace(ctrl=d.ctrl.at[self._actuators].set(torque))
            return mjx.step(model, d), None

        data, _ = jax.lax.scan(substep, data, None, length=self.config.substeps)
        return data

    def _contacts(self, normal, tangential, obstacle) -> "Contacts":
        """What the rewards and terminations read from one env's per-geom contact forces."""
        penalized, from_obstacles, collided, foot_normal, foot_tangential = {}, {}, {}, {}, {}
        for role in ROLES:
            groups = self._penalized_geoms(role)
            penalized[role] = jnp.stack([normal[g].sum() for g in groups])
            from_obstacles[role] = jnp.stack([obstacle[g].sum() for g in groups])
            collided[role] = jnp.any(from_obstacles[role] > self.config.collision_force_n)
            feet = self.ids.robot(role).foot_geoms
            foot_normal[role], foot_tangential[role] = normal[feet], tangential[feet]
        return Contacts(penalized, from_obstacles, collided, foot_normal, foot_tangential)

    def _outcome(self, robots, distance, step, fell, layout):
        """-> (outcome code, terminated, truncated): the events of this step, the first of
        PRIORITY winning when several happen at once."""
        cfg = self.config
        events = {
            Outcome.CAUGHT: distance < cfg.capture_radius_m,
            Outcome.SAFE_ZONE: self.terrain.in_safe_zone(layout, robots["prey"].pos[:2]),
            Outcome.PRED_FELL: fell["predator"],
            Outcome.PREY_FELL: fell["prey"],
            Outcome.TIMEOUT: step >= cfg.episode_steps,
        }
        outcome = jnp.asarray(Outcome.NONE, jnp.int32)
        for code in reversed(PRIORITY):  # the first in PRIORITY is written last and wins
            outcome = jnp.where(events[code], jnp.int32(code), outcome)
        terminated = jnp.isin(outcome, jnp.array([int(o) for o in TERMINATED]))
        truncated = jnp.isin(outcome, jnp.array([int(o) for o in TRUNCATED]))
        return outcome, terminated, truncated

    def _rewards(self, info, data, robots, distance, contacts, fell, outcome, clipped_actions):
        """-> (reward per role [3 groups], metrics): sim/rewards.py's tables on this step."""
        cfg = self.config
        gap_rate = (distance - info["prev_distance"]) / self.ctrl_dt_s
        time_to_go = (cfg.episode_steps - info["step"]) / cfg.episode_steps
        reward, metrics = {}, {}
        for role in ROLES:
            me = robots[role]
            x = rewards.RewardInputs(
                lin_vel_body=me.lin_vel_body,
                ang_vel_body=me.ang_vel_body,
                gravity_body=me.gravity_body,
                joint_pos=me.joint_pos,
                joint_vel=me.joint_vel,
                prev_joint_vel=info["prev_joint_vel"][role],
                action=clipped_actions[role],
                prev_action=info["prev_action"][role],
                torque=data.actuator_force[self.ids.robot(role).actuators],
                prev_torque=info["prev_torque"][role],
                penalized_contact_force=contacts.penalized[role],
                obstacle_contact_force=contacts.from_obstacles[role],
                foot_force_normal=contacts.foot_normal[role],
                foot_force_tangential=contacts.foot_tangential[role],
                gap_rate=gap_rate,
                caught=outcome == Outcome.CAUGHT,
                safe_zone=outcome == Outcome.SAFE_ZONE,
                timeout=outcome == Outcome.TIMEOUT,
                fell=fell[role],
                time_to_go=time_to_go,
                ctrl_dt_s=self.ctrl_dt_s,
            )
            reward[role], role_metrics = rewards.role_rewards(role, x, cfg.reward)
            metrics.update(role_metrics)
            metrics[f"planar_speed/{role}"] = jnp.linalg.norm(me.lin_vel_world[:2])
            metrics[f"collided/{role}"] = contacts.collided[role].astype(jnp.float32)
        return reward, metrics

    def _auto_reset(self, info, data, done, robots, histories, obs, step, distance, clipped_actions):
        """A finished env starts a new episode (a new layout under its level cap): -> (data, the
        next info without terminated / truncated, the observation the policy sees next)."""
        rng, layout_key, spawn_key = jax.random.split(info["rng"], 3)
        layout = info["layout"]
        layout0 = self.terrain.sample_layout(layout_key, info["level_cap"])
        spawn = self.terrain.sample_spawn(spawn_key, layout0)
        qpos0, qvel0, robots0, histories0 = self._episode_start(spawn, layout0)
        no_contact = {role: jnp.zeros(4) for role in ROLES}
        obs0 = self._observe(robots0, histories0, jnp.zeros((), jnp.int32), no_contact, layout0)

        def pick(fresh, current):
            return jax.tree_util.tree_map(lambda f, c: jnp.where(done, f, c), fresh, current)

        data = data.replace(
            qpos=pick(qpos0, data.qpos),
            qvel=pick(qvel0, data.qvel),
            ctrl=pick(jnp.zeros_like(data.ctrl), data.ctrl),
            qacc_warmstart=pick(jnp.zeros_like(data.qacc_warmstart), data.qacc_warmstart),
            time=pick(jnp.zeros_like(data.time), data.time),
        )
        zeros12 = jnp.zeros(NUM_JOINTS)
        new_info = {
            "rng": rng,
            "step": jnp.where(done, 0, step).astype(jnp.int32),
            "prev_action": {role: pick(zeros12, clipped_actions[role]) for role in ROLES},
            "prev_torque": {
                role: pick(zeros12, data.actuator_force[self.ids.robot(role).actuators]) for role in ROLES
            },
            "prev_joint_vel": {role: pick(zeros12, robots[role].joint_vel) for role in ROLES},
            "history": pick(histories0, histories),
            "prev_distance": pick(planar_distance(robots0["predator"], robots0["prey"]), distance),
            "final_critic_obs": {role: obs[role]["critic"] for role in ROLES},
            "episode_length": step,
            "layout": pick(layout0, layout),
            "level_cap": info["level_cap"],
            # The policy's recurrent memory (written by the rollout before this step): a new
            # episode starts from zeros.
            "memory": {role: pick(jnp.zeros(self.memory_size), info["memory"][role]) for role in ROLES},
        }
        obs_next = pick(obs0, obs)
        data = self._place_terrain(data, new_info["layout"])
        if self.lidar is not None:
            # One LiDAR pass on the state the policy sees next (fresh or continuing episode):
            # the kinematics of the picked qpos under the picked layout give the geom poses.
            seen = mjx.kinematics(self.terrain.apply(self.model, new_info["layout"]), data)
            obs_next = self._with_vision(obs_next, seen, new_info["layout"])
        return data, new_info, obs_next

    def _step(self, state: State, actions):
        """Batched step. actions: {"predator": [B, 12], "prey": [B, 12]} in [-1, 1]."""
        for role in ROLES:
            shape = jnp.shape(actions[role])
            if shape != (self.num_envs, NUM_JOINTS):
                raise ValueError(
                    f"actions[{role!r}] has shape {shape}, expected ({self.num_envs}, {NUM_JOINTS})"
                )
        actions = {role: actions[role] for role in ROLES}
        data, clipped = jax.vmap(self._advance_one)(state, actions)
        forces = self._geom_contact_forces(data)
        return jax.vmap(self._finish_one)(state, data, clipped, forces)


def make_env(terrain: str = "flat", obs: str = "privileged", num_envs: int = 1, **overrides) -> PredatorPreyEnv:
    """`make_env("flat", obs="privileged", num_envs=B)`; other EnvConfig fields as keywords."""
    config = EnvConfig(terrain=terrain, obs=obs, **overrides)
    return PredatorPreyEnv(config, num_envs)
