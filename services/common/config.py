"""Config loading: TOML -> frozen dataclasses, with typed validation and clear errors.

One loader for every service and the fused trainer. A config class is a (nested) frozen
dataclass whose defaults are the values that "just run"; a TOML table overrides fields by name.
Unknown keys and values of the wrong type are rejected with the dotted path of the offending key.
"""

from __future__ import annotations

import dataclasses
import pathlib
import tomllib
import types
import typing
from typing import Any, TypeVar

from sim.game_config import (
    NOT_THE_GAME,
    ActuatorConfig,
    ArenaConfig,
    RewardConfig,
    WarpConfig,
    check_game,
    warp_problem,
)
from sim.terrain.config import ConstrainedConfig
from sim.vision_config import EstimatorConfig, LidarConfig

T = TypeVar("T")


# The hub: league_db's Zenoh router, which every process of a one-machine run dials.
HUB_ENDPOINT = "tcp/127.0.0.1:7447"

class ConfigError(ValueError):
    """A config file or override that does not fit its schema."""


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    origin = typing.get_origin(annotation)
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {type(value).__name__}")
        return from_mapping(annotation, value, where)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(annotation)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0] if errors else f"{where}: bad value {value!r}")
    if origin is tuple:
        args = typing.get_args(annotation)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} items, got {len(value)}")
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def from_mapping(cls: type[T], mapping: dict[str, Any], where: str = "") -> T:
    """Builds `cls` from a (possibly partial) mapping; missing fields keep their defaults."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        prefix = f"{where}." if where else ""
        raise ConfigError(
            f"unknown key {prefix}{unknown[0]!r} (known: {', '.join(sorted(fields))})"
        )
    kwargs = {}
    for name, value in mapping.items():
        path = f"{where}.{name}" if where else name
        kwargs[name] = _coerce(value, hints[name], path)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{where or cls.__name__}: {err}") from err


def load_toml(cls: type[T], path: str | pathlib.Path | None, overrides: dict[str, Any] | None = None,
              only: tuple[str, ...] | None = None) -> T:
    """Reads a TOML file (or nothing) into `cls`, then applies dotted-key overrides
    (`{"train.num_envs": 8}`) from the command line. `only` keeps just those top-level tables
    (a service reading its own sections of a whole-run profile); inside them every key is
    still validated."""
    mapping: dict[str, Any] = {}
    if path is not None:
        path = pathlib.Path(path)
        if not path.is_file():
            raise ConfigError(f"config file {path} does not exist")
        try:
            mapping = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{path}: {err}") from err
        if only is not None:
            mapping = {k: v for k, v in mapping.items() if k in only}
    return from_mapping(cls, apply_overrides(mapping, overrides))


def apply_overrides(mapping: dict[str, Any], overrides: dict[str, Any] | None) -> dict[str, Any]:
    """Sets each dotted key (`{"train.num_envs": 8}`) in the nested `mapping`, making the tables
    it names; a None value is no override. Returns `mapping`, changed in place."""
    for dotted, value in (overrides or {}).items():
        if value is None:
            continue
        table = mapping
        *parents, leaf = dotted.split(".")
        for p in parents:
            table = table.setdefault(p, {})
        table[leaf] = value
    return mapping


def load_sections(cls: type[T], path: str | pathlib.Path | None, overrides: dict[str, Any] | None = None) -> T:
    """A service's own tables of a whole-run profile: those named by `cls`'s fields (the
    others belong to other services), each validated key by key."""
    return load_toml(cls, path, overrides, only=tuple(f.name for f in dataclasses.fields(cls)))


def parse_set(items: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """`--set section.key=value` items -> dotted overrides for `load_toml`. The value is read as
    a TOML value (`3`, `2.5`, `true`, `[1, 2]`, `"text"`); anything that is not one is a string."""
    out: dict[str, Any] = {}
    for item in items:
        dotted, sep, raw = item.partition("=")
        dotted = dotted.strip()
        if not sep or not dotted or any(not part for part in dotted.split(".")):
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        out[dotted] = value
    return out


def command_overrides(args: Any, named: dict[str, Any] | None = None) -> dict[str, Any]:
    """A command's dotted overrides for `load_toml`: its named flags (`{"run.name": args.run}`,
    None where unset), then every `--set section.key=value`, which wins over both the flags and
    the profile."""
    out = {k: v for k, v in (named or {}).items() if v is not None}
    out.update(parse_set(getattr(args, "set", None) or []))
    return out


def to_mapping(config: Any) -> dict[str, Any]:
    """A dataclass config as plain JSON/TOML-able data (for run records and checkpoints)."""
    return dataclasses.asdict(config)


@dataclasses.dataclass(frozen=True)
class RunSection:
    """[run] in a profile: the run id that namespaces every key expression and record."""

    name: str = "local"


@dataclasses.dataclass(frozen=True)
class ZenohConfig:
    """[zenoh] in a profile: how a process joins the data bus (services/common/zenoh_session.py
    builds the session; this class stays Zenoh-free so the supervisor can read it)."""

    mode: str = "peer"
    """peer | router | client."""
    connect: tuple[str, ...] = (HUB_ENDPOINT,)
    """Endpoints dialled at start (the hub router on one machine)."""
    listen: tuple[str, ...] = ()
    """Endpoints this session listens on (the router: the hub endpoint)."""
    tls_root_ca: str = ""
    """CA certificate (PEM) that signs every member's certificate; enables mutual TLS."""
    tls_certificate: str = ""
    tls_private_key: str = ""
    """This process's certificate and key (PEM), used both to listen and to connect."""
    acl_common_names: tuple[str, ...] = ()
    """Routers only: certificate common names allowed under pounce/** (empty: no access control)."""

    def __post_init__(self):
        if self.mode not in ("peer", "router", "client"):
            raise ValueError(f"zenoh.mode must be peer, router or client, got {self.mode!r}")
        tls = (self.tls_root_ca, self.tls_certificate, self.tls_private_key)
        if any(tls) and not all(tls):
            raise ValueError("zenoh: tls_root_ca, tls_certificate and tls_private_key go together")
        if self.acl_common_names and not self.tls_root_ca:
            raise ValueError("zenoh.acl_common_names needs TLS (names come from the certificates)")

    @property
    def tls(self) -> bool:
        return bool(self.tls_root_ca)

    def as_router(self, listen: tuple[str, ...], connect: tuple[str, ...]) -> ZenohConfig:
        """This config's credentials on a router listening on `listen`, dialling `connect`."""
        return dataclasses.replace(self, mode="router", listen=tuple(listen), connect=tuple(connect))

    def as_client(self, connect: tuple[str, ...]) -> ZenohConfig:
        return dataclasses.replace(self, mode="client", listen=(), connect=tuple(connect))


@dataclasses.dataclass(frozen=True)
class DashboardConfig:
    """[dashboard] in a profile: the Rerun dashboard's ports and folders."""

    grpc_port: int = 9876
    web_port: int = 9090
    refresh_s: float = 5.0
    run_dir: str = "runs/{run}"
    """Where the learners' and the evaluator's metrics.jsonl are (learner_<role>/, evaluator/)."""
    memory_limit: str = "25%"
    """The Rerun server's buffer for late-joining viewers."""

    @property
    def viewer_url(self) -> str:
        """The web viewer, on loopback, already pointed at the dashboard's Rerun server."""
        return f"http://127.0.0.1:{self.web_port}/?url=rerun%2Bhttp://127.0.0.1:{self.grpc_port}/proxy"


@dataclasses.dataclass(frozen=True)
class EnvSection:
    """[env] in a profile: which game the actors, learners and trainer play, with the game's
    open parameters (issue 26; sim/game_config.py documents each one and its default)."""

    terrain: str = "flat"
    obs: str = "privileged"
    difficulty: float = 0.0
    """Starting terrain difficulty in [0, 1] (the constrained family's level cap at reset)."""
    constrained: ConstrainedConfig = ConstrainedConfig()
    """[env.constrained]: the constrained family's layout bank and generator settings."""
    episode_steps: int = 1000
    """T_max in policy steps (the paper's 1000 = 20 s)."""
    random_episode_start: bool = False
    """Each env's first episode after a reset starts at a random step (legged_gym), so the first
    timeouts spread over many rollouts; evaluation always plays whole episodes."""
    arena: ArenaConfig = ArenaConfig()
    """[env.arena]: half_size_m (5.0: a 10 m x 10 m arena), wall_height_m, max_contact_points."""
    spawn_min_separation_m: float = 2.0
    spawn_max_separation_m: float | None = None
    """The prey spawns this far from the predator at most (flat terrain; unset: anywhere)."""
    spawn_wall_margin_m: float = 1.0
    actuators: ActuatorConfig = ActuatorConfig()
    """[env.actuators]: kp, kd, torque limits, the DC motor line, action scale and clip."""
    reward: RewardConfig = RewardConfig()
    """[env.reward], [env.reward.predator], [env.reward.prey]: instinct parameters and every
    term's weight per role."""
    collision_termination: bool = False
    """The paper's invalid collision: a trunk or calf touching a wall or obstacle ends the
    episode as that robot's fall."""
    collision_force_n: float = 1.0
    capture_radius_m: float = 0.55
    """CAUGHT below this planar base-to-base distance (§3.2)."""
    lidar: LidarConfig = LidarConfig()
    """[env.lidar]: the vision variants' LiDAR."""
    estimator: EstimatorConfig = EstimatorConfig()
    """[env.estimator]: the vision variants' estimator architecture."""
    impl: str = "jax"
    """"jax" or "warp": MJX's JAX implementation, or MuJoCo Warp through MJX (the `warp` extra;
    CUDA, or CPU with warp-lang's full wheel). The same game either way."""
    warp: WarpConfig = WarpConfig()
    """[env.warp]: contacts_per_env and constraint_rows_per_env, Warp's fixed buffers."""

    def __post_init__(self):
        check_game(self)  # the same rules as the sim's EnvConfig, without importing JAX

    def impl_problem(self, platform: str) -> str | None:
        """Why this section's impl cannot run here on JAX platform `platform`, or None."""
        return warp_problem(platform) if self.impl == "warp" else None

    def env_config(self):
        """The sim's EnvConfig for this section."""
        from sim.env import EnvConfig

        return EnvConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(self)})

    @classmethod
    def of_checkpoint(cls, metadata: dict[str, Any]) -> "EnvSection":
        """The [env] a checkpoint was trained in: a learner file's or league blob's `env`, or a
        fused trainer file's `config.env`. Raises ConfigError when it names none. Only the game:
        how it was computed (impl, [env.warp]) stays this machine's default, so a policy trained
        on Warp plays back where warp-lang is not installed."""
        mapping = metadata.get("env") or (metadata.get("config") or {}).get("env")
        if mapping is None:
            raise ConfigError("the checkpoint's metadata names no game ([env])")
        game = {k: v for k, v in mapping.items() if k not in NOT_THE_GAME}
        return from_mapping(cls, game, where="the checkpoint's [env]")

    def make(self, num_envs: int):
        """The env this section describes (every service builds its env through here)."""
        from sim.env import PredatorPreyEnv

        return PredatorPreyEnv(self.env_config(), num_envs)
