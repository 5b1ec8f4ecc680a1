"""The game's open parameters as plain dataclasses: arena, actuators and rewards (issue 26).

The paper (§3.5, Appendices A-B) fixes the reward's form and its weights but leaves several values
open (lambda and c of the instinct, the fall weight, the motor model). They live here, importable
without JAX or MuJoCo, so that profiles (`[env.actuators]`, `[env.reward]`,
`[env.reward.predator]`, `[env.reward.prey]`) validate them before anything compiles, and every
checkpoint stores them (the env's config is part of its metadata; `game_version` names the
whole game in each result's `sim_version`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math


@dataclasses.dataclass(frozen=True)
class ArenaConfig:
    """The arena: a square floor inside four walls ([env.arena])."""

    half_size_m: float = 5.0
    """Half the side of the square arena: walls at x, y = +-half_size_m (10 m x 10 m)."""
    wall_height_m: float = 0.6
    """Rendered wall height (the wall planes are infinite for collisions)."""
    max_contact_points: int = 8
    """MJX keeps at most this many contacts per condim group (the deepest ones). The feet group
    (8 foot-floor contacts) is never cut; the frictionless group (trunk / calf vs floor, walls
    and the other trunk: 112 candidates) keeps its 8 deepest, so the solver sees 8*4 + 8 = 40
    constraint rows instead of ~470."""

    def __post_init__(self):
        if not (math.isfinite(self.half_size_m) and self.half_size_m > 0):
            raise ValueError(f"arena.half_size_m must be positive, got {self.half_size_m}")
        if self.max_contact_points < 1:
            raise ValueError(f"arena.max_contact_points must be >= 1, got {self.max_contact_points}")


@dataclasses.dataclass(frozen=True)
class ActuatorConfig:
    """The Go2's joint drives: a PD law per joint, computed each physics substep, then clipped to
    the joint's torque limit and, optionally, to a DC motor's torque-speed line (IsaacLab's
    `DCMotorCfg`, which the paper's Go2 uses with 23.5 Nm and 30 rad/s).

    Values left unset (None) come from `assets/go2/go2.xml` (kp 50, kd 0.5, 23.7 / 23.7 / 45.43 Nm),
    so the MJCF stays the one place that describes the robot."""

    kp: float | None = None
    """Stiffness [Nm/rad] of every joint (None: the MJCF's, 50; IsaacLab's Go2: 25)."""
    kd: float | None = None
    """Damping [Nm s/rad] of every joint (None: the MJCF's, 0.5; IsaacLab's Go2: 0.5)."""
    torque_limit_nm: tuple[float, float, float] | None = None
    """|torque| limit [Nm] of the (abduction, hip, knee) joints of each leg (None: the MJCF's,
    23.7 / 23.7 / 45.43 from the URDF; IsaacLab's Go2: 23.5 for all)."""
    velocity_limit_rad_s: float | None = None
    """Turns on the DC motor's torque-speed saturation: the torque a joint turning at w can
    give in its direction of motion falls linearly to 0 at w = velocity_limit_rad_s, i.e.
    tau in [tau_sat (-1 - w / w_max), tau_sat (1 - w / w_max)], then within the torque limit
    (IsaacLab's DCMotor._clip_effort). None: no speed dependence (an ideal drive)."""
    saturation_torque_nm: float | None = None
    """tau_sat of the torque-speed line (None: each joint's torque limit)."""
    action_scale_rad: float = 0.25
    """Joint target = standing pose + action_scale_rad * action (Appendix A's 0.25)."""
    action_clip: float = 1.0
    """Actions are clipped to [-action_clip, action_clip] before scaling."""

    def __post_init__(self):
        for name in ("kp", "kd", "velocity_limit_rad_s", "saturation_torque_nm"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"actuators.{name} must be a positive number (or unset), got {value}")
        if self.torque_limit_nm is not None and not all(math.isfinite(t) and t > 0 for t in self.torque_limit_nm):
            raise ValueError(f"actuators.torque_limit_nm must be three positive numbers, got {self.torque_limit_nm}")
        if self.saturation_torque_nm is not None and self.velocity_limit_rad_s is None:
            raise ValueError("actuators.saturation_torque_nm needs actuators.velocity_limit_rad_s (the DC motor line)")
        if not (math.isfinite(self.action_scale_rad) and self.action_scale_rad > 0):
            raise ValueError(f"actuators.action_scale_rad must be positive, got {self.action_scale_rad}")
        if not (math.isfinite(self.action_clip) and self.action_clip > 0):
            raise ValueError(f"actuators.action_clip must be positive, got {self.action_clip}")


@dataclasses.dataclass(frozen=True)
class RoleRewardWeights:
    """One role's instinct parameters and the weight of every term it shares with the other
    role (per second of play: `RewardConfig.scale_by_dt`). Appendix B's Table 5 for the
    regularizers."""

    instinct: float = 7.0
    """Weight of the dense instinct term (eq. 15; Appendix B: 7.0)."""
    instinct_baseline: float = 1.0
    """The constant "1 +" of eq. 15. With it the dense term is always positive (an alive bonus of
    `instinct` per second); 0 keeps only the progress part."""
    instinct_lambda_s_per_m: float = 1.0
    """lambda in eq. 15 (the paper leaves it open). With the gap rate clipped at c, whoever is
    gaining is paid up to e^(lambda c) times the baseline and whoever is losing at least
    e^(-lambda c): the loser's gradient is e^(-2 lambda c) times the winner's."""
    gap_rate_clip_mps: float = 2.0
    """c in eq. 13: |d_dot| is clipped at c (a Go2 runs ~2-3 m/s)."""
    lin_vel_z: float = -1.0
    ang_vel_xy: float = -0.01
    orientation: float = -1.0
    joint_acc: float = -2.5e-7
    collision: float = -10.0
    """Per trunk or calf geom in contact with anything (> 0.1 N), Appendix B."""
    action_rate: float = -0.01
    torque_rate: float = -1.0e-7
    torque: float = -1.0e-5
    hip_deviation: float = -1.5
    joint_deviation: float = -0.1
    foot_stumble: float = -1.0
    obstacle_contact: float = 0.0
    """Per trunk or leg geom touching a wall or terrain obstacle (> 0.1 N). Not in the paper
    (0 keeps it off); the paper's invalid collision ends the episode instead
    (`[env] collision_termination`)."""
    fall: float = -10.0
    """eq. 16's fall indicator (also an invalid collision, when those terminate); the paper
    gives no weight for it, 10 is ours."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise ValueError(f"reward weight {f.name} must be finite, got {value}")
        if self.instinct_lambda_s_per_m < 0 or self.gap_rate_clip_mps <= 0:
            raise ValueError("reward: instinct_lambda_s_per_m must be >= 0 and gap_rate_clip_mps > 0")


@dataclasses.dataclass(frozen=True)
class PredatorRewardWeights(RoleRewardWeights):
    catch: float = 50.0
    """Time-discounted catch (x (T - t) / T; Appendix B: 50)."""


@dataclasses.dataclass(frozen=True)
class PreyRewardWeights(RoleRewardWeights):
    caught: float = -10.0
    safe_zone: float = 1000.0
    survival: float = 50.0
    """At the timeout (Appendix B: 50)."""


@dataclasses.dataclass(frozen=True)
class WarpConfig:
    """[env.warp]: MuJoCo Warp's fixed buffer sizes (issue 30; used when `[env] impl = "warp"`).
    Warp allocates contacts for the whole batch at once and constraint rows per env; what does
    not fit is dropped by the solver without an error, so both have headroom over what the game
    uses (`benchmarks/warp_equivalence.py` reports the most it saw)."""

    contacts_per_env: int = 64
    """naconmax / num_envs. Two standing Go2s touch the floor with 8 feet; a fall adds the trunk
    and calves (the jax path keeps at most `arena.max_contact_points` per condim group)."""
    constraint_rows_per_env: int = 256
    """njmax: 4 rows per pyramidal friction contact, 1 per frictionless one, 1 per joint at a
    limit."""
    graph_mode: str = "auto"
    """Who captures the CUDA graph of each Warp call (warp's JaxCallableGraphMode): "auto" (MJX's
    choice: "warp" on a card, "jax" on CPU), "warp" (Warp captures, one graph per set of buffer
    addresses), "warp_staged" / "warp_staged_ex" (Warp captures once, copying through staging
    buffers), "jax" (XLA captures it into its own graph) or "none"."""

    def __post_init__(self):
        if self.contacts_per_env < 1 or self.constraint_rows_per_env < 1:
            raise ValueError(f"warp.contacts_per_env and warp.constraint_rows_per_env must be >= 1, got "
                             f"{self.contacts_per_env} and {self.constraint_rows_per_env}")
        if self.graph_mode not in WARP_GRAPH_MODES:
            raise ValueError(f"warp.graph_mode must be one of {', '.join(WARP_GRAPH_MODES)}, got {self.graph_mode!r}")


WARP_GRAPH_MODES = ("auto", "warp", "warp_staged", "warp_staged_ex", "jax", "none")


IMPLS = ("jax", "warp")
"""MJX's implementations the env can step with: its JAX one, or MuJoCo Warp through MJX."""

WARP_MISSING = ('impl = "warp" needs warp-lang, which is not installed here: pip install -e ".[warp]" '
                '(on the GPU machine: benchmarks/warp_carry.py), or set impl = "jax"')


def warp_problem(platform: str) -> str | None:
    """Why `impl = "warp"` cannot run on this machine's JAX platform ("cpu" | "gpu"), or None.
    Looks at the installed files only (no JAX, no Warp start-up), for profile checks."""
    import importlib.util
    import pathlib

    spec = importlib.util.find_spec("warp")
    if spec is None or spec.origin is None:
        return WARP_MISSING
    if platform == "cpu" and not (pathlib.Path(spec.origin).parent / "bin" / "warp-clang.so").exists():
        return ('impl = "warp" on platform cpu needs warp-lang\'s CPU compiler (warp/bin/warp-clang.so), '
                'which this install lacks (benchmarks/warp_carry.py drops it for CUDA-only machines)')
    return None


NOT_THE_GAME = ("impl", "warp")
"""Env settings that choose how the same game is computed, not what it is: left out of
`game_version`, so that policies trained on either implementation meet in one league."""
IMPLEMENTATION_AT_DEFAULT = (("estimator", "point_kernel"),)
"""Nested settings of the same kind (the estimator's per-point kernel: the same function to
float rounding), hashed at their default value, so that every sim_version named before they
existed stays the same and a policy trained with either meets the other in one league."""
ADDED_AT_DEFAULT = (("reward", "head_first_gates"), ("reward", "instinct_progress"))
"""Game settings added after leagues had run: at their default value they are left out of the
hash, so a game that does not use them keeps the sim_version it had before they existed (and a
league in it can resume under the new code)."""


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    predator: PredatorRewardWeights = PredatorRewardWeights()
    """[env.reward.predator]."""
    prey: PreyRewardWeights = PreyRewardWeights()
    """[env.reward.prey]."""
    head_first_eps_mps: float = 0.05
    """epsilon in eq. 14: keeps a standing robot's jitter from reading as head-first motion."""
    scale_by_dt: bool = True
    """Multiply every term by the policy step (0.02 s), as IsaacLab's reward manager and
    legged_gym (the paper's stack) both do: the table's weights are per second, so the dense
    instinct term is worth 7 per second of chase, not 7 per step. Without it returns reach
    ~700 at gamma 0.99 and the value heads spend their capacity on scale."""
    only_positive_rewards: bool = True
    """Appendix B's non-negative clip, applied to the dense part (sim/rewards.py). With it no step
    costs anything, so ending the episode by a fall never pays (legged_gym: "avoids early
    termination problems"); see `instinct_progress` before turning it off."""
    head_first_gates: str = "gain_and_loss"
    """What eq. 14's head-first factor a scales in the instinct term, both roles.
    "gain_and_loss": eq. 15 as the paper writes it, a (e^(+-lambda d') - 1). A robot running
    backwards or sideways (a = 0) is then paid the baseline whatever the gap does; the league of
    issue 26 learned that (its prey ran backwards 96% of its moving time). "gain": a scales only
    a gain, and a robot losing the gap pays (e^(+-lambda d') - 1) whichever way it faces."""
    instinct_progress: str = "exp"
    """How the instinct term turns the gap rate into pay, both roles. "exp": eq. 15's
    e^(+-lambda d') - 1, which pays a gain of the gap up to e^(lambda c) - 1 = 6.4 (lambda 1,
    c 2 m/s) and charges the same loss at most 1 - e^(-lambda c) = 0.86, so a gap that swings
    back and forth pays whoever swings it (issue 26: the catch-500 league's predator valued the
    chase at 7 catches). "linear": +-lambda d', the same for a gain and a loss: with the gate on
    the gain only (`head_first_gates = "gain"`) a swing then pays nothing, and the pay for closing
    over an episode is bounded by the distance closed (a potential-based shaping, up to the
    discount). A loss is charged in full only where the dense part may go below zero
    (`instinct_baseline = 0`, `only_positive_rewards = false`). A role played that way pays for
    every step (the regularizers), so it also needs a fall that costs more than going on: with
    eq. 16's -10 the predator of benchmarks/game_ab_issue26.sh set n learned to fall within
    0.3 s of a reset on average, on both seeds (issue 26; set o prices the fall at the catch)."""

    def __post_init__(self):
        if self.head_first_gates not in HEAD_FIRST_GATES:
            raise ValueError(f"reward.head_first_gates must be one of {', '.join(HEAD_FIRST_GATES)}, "
                             f"got {self.head_first_gates!r}")
        if self.instinct_progress not in INSTINCT_PROGRESS:
            raise ValueError(f"reward.instinct_progress must be one of {', '.join(INSTINCT_PROGRESS)}, "
                             f"got {self.instinct_progress!r}")

    def weights(self, role: str) -> RoleRewardWeights:
        return getattr(self, role)


HEAD_FIRST_GATES = ("gain_and_loss", "gain")
INSTINCT_PROGRESS = ("exp", "linear")


def check_game(cfg) -> None:
    """The cross-field rules of an env config (sim.env.EnvConfig or the profile's [env] section,
    which share these field names): raises ValueError naming the setting."""
    if cfg.episode_steps < 1:
        raise ValueError(f"episode_steps must be >= 1, got {cfg.episode_steps}")
    if cfg.impl not in IMPLS:
        raise ValueError(f"impl must be one of {', '.join(IMPLS)}, got {cfg.impl!r}")
    if not cfg.capture_radius_m > 0 or not cfg.collision_force_n > 0:
        raise ValueError("capture_radius_m and collision_force_n must be positive")
    if cfg.spawn_min_separation_m < 0 or cfg.spawn_wall_margin_m < 0:
        raise ValueError("spawn_min_separation_m and spawn_wall_margin_m must be >= 0")
    if cfg.spawn_max_separation_m is not None:
        if cfg.spawn_max_separation_m < max(cfg.spawn_min_separation_m, cfg.capture_radius_m):
            raise ValueError(
                f"spawn_max_separation_m {cfg.spawn_max_separation_m} must be at least "
                f"spawn_min_separation_m {cfg.spawn_min_separation_m} and the capture radius")
        if cfg.terrain != "flat":
            raise ValueError("spawn_max_separation_m applies to the flat terrain only (the constrained "
                             "family draws spawns from its layout bank)")
    inner = cfg.arena.half_size_m - cfg.spawn_wall_margin_m
    if inner <= 0:
        raise ValueError(f"arena.half_size_m {cfg.arena.half_size_m} leaves no room inside "
                         f"spawn_wall_margin_m {cfg.spawn_wall_margin_m}")
    if cfg.spawn_min_separation_m > 2 * math.sqrt(2) * inner:
        raise ValueError(f"spawn_min_separation_m {cfg.spawn_min_separation_m} does not fit the arena")


def game_version(base: str, env_config) -> str:
    """`base` plus a short hash of the env config (a dataclass): results of two games with any
    setting apart never share a sim_version, so a league never mixes their outcomes. The
    implementation (NOT_THE_GAME, IMPLEMENTATION_AT_DEFAULT) is not part of it."""
    game = {k: v for k, v in dataclasses.asdict(env_config).items() if k not in NOT_THE_GAME}
    for section, key in IMPLEMENTATION_AT_DEFAULT:
        default = next(f.default for f in dataclasses.fields(getattr(env_config, section)) if f.name == key)
        game[section] = {**game[section], key: default}
    for section, key in ADDED_AT_DEFAULT:
        default = next(f.default for f in dataclasses.fields(getattr(env_config, section)) if f.name == key)
        if game[section][key] == default:
            game[section] = {k: v for k, v in game[section].items() if k != key}
    blob = json.dumps(game, sort_keys=True, default=str)
    return f"{base}+{hashlib.sha256(blob.encode()).hexdigest()[:12]}"
