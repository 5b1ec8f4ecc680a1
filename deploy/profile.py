"""Run profiles: one TOML file holds every service's sections plus [deploy].

    python -m deploy.profile deploy/profiles/local.toml      # validates; exit 2 with the error

`DeployConfig` (what the supervisor needs) is light: reading it imports no JAX. `check` builds
the whole profile with every service's own config classes (which import JAX), so a wrong key or
value anywhere is reported, with its dotted path, before any process starts; the supervisor
runs it in a child process so the supervisor itself never imports JAX or Zenoh and can start
(fork + exec) its children safely.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import tomllib
import typing

from services.common.config import (
    HUB_ENDPOINT,
    ConfigError,
    DashboardConfig,
    RunSection,
    ZenohConfig,
    from_mapping,
    load_toml,
)

ROOT = pathlib.Path(__file__).resolve().parent.parent
PROFILES = ROOT / "deploy" / "profiles"
SERVICES = ("league_db", "learner_predator", "learner_prey", "actor_pool", "evaluator", "dashboard")
DEFAULT_SERVICES = ("league_db", "learner_predator", "learner_prey", "actor_pool", "evaluator")
START_ORDER = {name: k for k, name in enumerate(SERVICES)}  # the hub first; stopped in reverse


def _kind(service: str) -> str:
    return "learner" if service.startswith("learner_") else service


class _PerKind:
    """One number per service kind, each checked against `bounds`; `of(service)` reads the
    service's kind (both learners share `learner`)."""

    bounds: typing.ClassVar[tuple[float, float, str]]  # low, high, the TOML key in errors

    def __post_init__(self):
        low, high, key = self.bounds
        for field in dataclasses.fields(self):
            if not low <= getattr(self, field.name) <= high:
                raise ValueError(f"{key}.{field.name} must be in {low}..{high}")

    def of(self, service: str):
        return getattr(self, _kind(service))


@dataclasses.dataclass(frozen=True)
class MemoryFractions(_PerKind):
    """XLA_PYTHON_CLIENT_MEM_FRACTION per service kind (0: JAX's default); the two learners
    share `learner`, the actor pool's workers inherit `actor_pool` (each worker gets it)."""

    bounds = (0.0, 1.0, "memory_fraction")
    league_db: float = 0.0
    learner: float = 0.0
    actor_pool: float = 0.0
    evaluator: float = 0.0
    dashboard: float = 0.0


@dataclasses.dataclass(frozen=True)
class Devices:
    """CUDA_VISIBLE_DEVICES per service kind ("": every card visible), e.g. learner = "1";
    learner_predator / learner_prey put one role elsewhere, e.g. "0,1" with
    learner.data_parallel (its PPO batch split over both cards)."""

    league_db: str = ""
    learner: str = ""
    learner_predator: str = ""
    learner_prey: str = ""
    actor_pool: str = ""
    evaluator: str = ""
    dashboard: str = ""

    def of(self, service: str) -> str:
        return getattr(self, service, "") or getattr(self, _kind(service))


@dataclasses.dataclass(frozen=True)
class MpsThreads(_PerKind):
    """CUDA_MPS_ACTIVE_THREAD_PERCENTAGE per service kind under deploy.mps (0: no cap): the share
    of the card's SMs that kind's processes may use. The actor pool's workers inherit it. Capping
    the actors leaves SMs free for the learners' short updates (RESULTS.md, issue 5)."""

    bounds = (0, 100, "mps_thread_percentage")
    league_db: int = 0
    learner: int = 0
    actor_pool: int = 0
    evaluator: int = 0
    dashboard: int = 0


ENGINES = ("embedded", "ray")
RAY_SERVICES = ("league_db", "learner_predator", "learner_prey", "actor_pool", "evaluator")


@dataclasses.dataclass(frozen=True)
class DeployConfig:
    engine: str = "embedded"
    """embedded: our supervisor starts the services on this machine (one machine, no Ray);
    ray: each service is a Ray actor on the cluster at [ray].address (deploy/ray_league.py)."""
    services: tuple[str, ...] = DEFAULT_SERVICES
    """What `deploy/up` starts (the hub, league_db, always first)."""
    platform: str = "cpu"
    """cpu | gpu: JAX_PLATFORMS of every JAX process."""
    run_dir: str = "runs/{run}"
    """Run file and logs (relative paths are under the repository)."""
    compilation_cache: str = ".jax_cache"
    """JAX's persistent compilation cache: restarts skip the compiles."""
    backoff_initial_s: float = 0.5
    backoff_max_s: float = 10.0
    stable_after_s: float = 30.0
    """A process that ran this long before it died restarts after backoff_initial_s again."""
    stop_timeout_s: float = 30.0
    """SIGTERM, then this long, then SIGKILL."""
    status_every_s: float = 60.0
    """How often `up` prints its one-line summary."""
    log_max_mb: float = 50.0
    """A service's log past this size is rotated (<name>.log.1, .2, ...; 0: never)."""
    log_backups: int = 3
    """Rotated logs kept per service."""
    memory_fraction: MemoryFractions = MemoryFractions()
    devices: Devices = Devices()
    mps: bool = False
    """Run the services under CUDA's Multi-Process Service (platform gpu): the card runs their
    kernels side by side instead of time-slicing five contexts. The supervisor starts the control
    daemon in private folders before the services and tells it to quit after them."""
    mps_thread_percentage: MpsThreads = MpsThreads()

    def __post_init__(self):
        unknown = [s for s in self.services if s not in SERVICES]
        if unknown:
            raise ValueError(f"deploy.services: unknown service {unknown[0]!r} (known: {', '.join(SERVICES)})")
        if len(set(self.services)) != len(self.services):
            raise ValueError("deploy.services lists a service twice")
        if self.platform not in ("cpu", "gpu"):
            raise ValueError(f"deploy.platform must be cpu or gpu, got {self.platform!r}")
        if self.engine not in ENGINES:
            raise ValueError(f"deploy.engine must be one of {', '.join(ENGINES)}, got {self.engine!r}")
        if self.engine == "ray":
            others = [s for s in self.services if s not in RAY_SERVICES]
            if others:
                raise ValueError(f"deploy.services: {others[0]!r} does not run on the Ray engine (league_db is the "
                                 "hub router there; run `pounce dashboard` where you watch)")
            if self.mps:
                raise ValueError("deploy.mps is the embedded engine's (Ray places the services on cards itself)")
        if self.mps and self.platform != "gpu":
            raise ValueError("deploy.mps needs deploy.platform = gpu (MPS shares a CUDA card)")
        capped = [f.name for f in dataclasses.fields(self.mps_thread_percentage)
                  if getattr(self.mps_thread_percentage, f.name)]
        if capped and not self.mps:
            raise ValueError(f"deploy.mps_thread_percentage.{capped[0]} needs deploy.mps = true "
                             "(the cap is an MPS client setting)")
        if self.log_max_mb < 0 or self.log_backups < 1:
            raise ValueError("deploy.log_max_mb must be >= 0 and deploy.log_backups >= 1")
        if not 0 < self.backoff_initial_s <= self.backoff_max_s:
            raise ValueError("deploy: need 0 < backoff_initial_s <= backoff_max_s")


@dataclasses.dataclass(frozen=True)
class RayCpus(_PerKind):
    """Logical CPUs each service's Ray actor asks for (an actor-pool worker: `actor_pool`)."""

    bounds = (0.0, 1024.0, "ray.num_cpus")
    league_db: float = 1.0
    learner: float = 1.0
    actor_pool: float = 1.0
    evaluator: float = 1.0


@dataclasses.dataclass(frozen=True)
class RayGpus(_PerKind):
    """GPUs each service's Ray actor asks for; Ray sets the actor's CUDA_VISIBLE_DEVICES."""

    bounds = (0.0, 64.0, "ray.num_gpus")
    league_db: float = 0.0
    learner: float = 0.0
    actor_pool: float = 0.0
    evaluator: float = 0.0


@dataclasses.dataclass(frozen=True)
class RaySection:
    """[ray] in a profile with deploy.engine = "ray": the cluster and what each actor asks of it."""

    address: str = ""
    """The head's GCS, ip:port (`python -m deploy.cluster head` listens on 6379)."""
    credentials: str = ""
    """The folder `python -m deploy.cluster credentials` made: Ray's token and TLS pair, and the
    Zenoh member certificate the services get through Ray (every node's address in both)."""
    namespace: str = "pounce"
    """Ray namespace of the run's actors (named `<run>.<service>`)."""
    hub_port: int = 7447
    """league_db's TLS router listens on <its node's address>:hub_port."""
    num_cpus: RayCpus = RayCpus()
    num_gpus: RayGpus = RayGpus()
    db_resource: str = "pounce_league_db"
    """A custom resource only the node with league_db's database volume declares: league_db's
    actor asks for one, so Ray places it (and restarts it) there."""

    def __post_init__(self):
        if not 0 < self.hub_port < 65536:
            raise ValueError("ray.hub_port must be a TCP port")
        if not self.namespace or not self.db_resource:
            raise ValueError("ray.namespace and ray.db_resource must not be empty")


@dataclasses.dataclass(frozen=True)
class HubEndpoint:
    """The one key of [league_db] the supervisor reads (the service's own class imports Zenoh)."""

    endpoint: str = HUB_ENDPOINT


@dataclasses.dataclass(frozen=True)
class PoolView:
    """The keys of [actor_pool] the deploy tools read: the workers' cards, and how many workers
    the Ray engine starts as actors of their own."""

    devices: tuple[str, ...] = ()
    workers: int = 1


# What the supervisor reads of another owner's section: only these keys, with the same loader
# (types coerced and checked); `check` validates the whole section with its owner's class.
_VIEWS = {"league_db": HubEndpoint, "actor_pool": PoolView}


@dataclasses.dataclass(frozen=True)
class DeploySections:
    run: RunSection = RunSection()
    deploy: DeployConfig = DeployConfig()
    dashboard: DashboardConfig = DashboardConfig()
    """Read for its ports: the supervisor prints the viewer's URL once the dashboard listens."""
    zenoh: ZenohConfig = ZenohConfig()
    """The endpoints `deploy/status` and the supervisor's status line dial."""
    league_db: HubEndpoint = HubEndpoint()
    actor_pool: PoolView = PoolView()
    ray: RaySection = RaySection()

    def __post_init__(self):
        if self.deploy.engine != "ray":
            return
        if not (self.ray.address and self.ray.credentials):
            raise ValueError("deploy.engine = ray needs ray.address (the head, ip:6379) and ray.credentials")
        # The bus is the cluster's there: TLS clients of the hub, whose address Ray tells them.
        if self.zenoh != ZenohConfig():
            raise ValueError("on the Ray engine the Zenoh settings come from the cluster "
                             "(mutual TLS with ray.credentials' member pair): remove [zenoh]")
        if self.league_db != HubEndpoint():
            raise ValueError("on the Ray engine league_db's endpoint is its node's address and ray.hub_port: "
                             "remove league_db.endpoint")


def resolve(profile: str) -> pathlib.Path:
    """`local` -> deploy/profiles/local.toml; anything else is a path."""
    named = PROFILES / f"{profile}.toml"
    if "/" not in profile and not profile.endswith(".toml"):
        if not named.is_file():
            known = ", ".join(sorted(p.stem for p in PROFILES.glob("*.toml")))
            raise ConfigError(f"no profile named {profile!r} (known: {known}; or give a file path)")
        return named
    path = pathlib.Path(profile)
    if not path.is_file():
        raise ConfigError(f"profile {path} does not exist")
    return path.resolve()


RETIRED_HOSTS = ("[hosts.*] tables (one hand-started deploy/up per host) were retired: several machines "
                 "run the league on a Ray cluster (deploy/profiles/cluster.toml, README)")


def read_profile(path: pathlib.Path) -> dict:
    """The profile as a mapping."""
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: {err}") from err
    if "hosts" in raw:
        raise ConfigError(RETIRED_HOSTS)
    return raw


def dump_toml(mapping: dict) -> str:
    """TOML for a profile mapping (tables, strings, numbers, booleans, lists of those): the
    standard library reads TOML but does not write it, and this is all a profile needs."""

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)  # a JSON string is a valid TOML basic string
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise ConfigError(f"cannot write {type(v).__name__} to a profile")

    lines: list[str] = []

    def table(prefix: str, t: dict):
        scalars = {k: v for k, v in t.items() if not isinstance(v, dict)}
        if prefix and (scalars or not t):
            lines.append(f"[{prefix}]")
        lines.extend(f"{k} = {value(v)}" for k, v in scalars.items())
        for k, v in t.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}" if prefix else k, v)

    table("", mapping)
    return "\n".join(lines) + "\n"


def load_deploy(mapping: dict, run: str | None = None) -> DeploySections:
    sections = {k: mapping[k] for k in ("run", "deploy", "dashboard", "zenoh", "ray") if k in mapping}
    for name, view in _VIEWS.items():
        if isinstance(mapping.get(name), dict):
            keys = {f.name for f in dataclasses.fields(view)}
            sections[name] = {k: v for k, v in mapping[name].items() if k in keys}
    if run:
        sections["run"] = {**sections.get("run", {}), "name": run}
    return from_mapping(DeploySections, sections)


def run_dir(sections: DeploySections) -> pathlib.Path:
    d = pathlib.Path(sections.deploy.run_dir.format(run=sections.run.name))
    return d if d.is_absolute() else ROOT / d


def learner_sets(path: pathlib.Path) -> list[str]:
    """What deploy adds to each learner's command: `--set learner.compile_ahead_for=[horizon,
    num_envs]` of the profile's [actor_pool] (the batch the actors will send, so the learner
    compiles its update while they compile their rollout), unless [learner] sets it itself."""
    if "compile_ahead_for" in read_profile(path).get("learner", {}):
        return []
    from services.actor_pool.service import load_actor_pool_file

    pool = load_actor_pool_file(path).actor_pool
    return ["--set", f"learner.compile_ahead_for=[{pool.horizon}, {pool.num_envs}]"]


def check(path: pathlib.Path) -> None:
    """Builds every section with its owner's config class; raises ConfigError on anything wrong."""
    mapping = read_profile(pathlib.Path(path))
    from deploy.manifest import ClusterSection
    from services.actor_pool.service import ActorPoolFile
    from services.evaluator.service import EvaluatorFile
    from services.league_db.service import ServiceFile
    from services.learner.service import LearnerFile

    # Every section any service reads, with the class that service reads it with, plus [deploy],
    # [dashboard] (its class lives in services/common, so nothing here imports the dashboard),
    # [cluster] (Kubernetes) and [ray] (the Ray engine).
    sections: dict[str, type] = {"deploy": DeployConfig, "dashboard": DashboardConfig, "cluster": ClusterSection,
                                 "ray": RaySection}
    for service_file in (ServiceFile, LearnerFile, ActorPoolFile, EvaluatorFile):
        sections.update(typing.get_type_hints(service_file))
    # made with real (not string) annotations, so the loader's type hints resolve
    Profile = dataclasses.make_dataclass(
        "Profile", [(name, cls, dataclasses.field(default_factory=cls)) for name, cls in sections.items()],
        frozen=True)
    profile = load_toml(Profile, path)
    sections = load_deploy(mapping)  # the rules across sections ([deploy] with [ray])
    from services.actor_pool.pace import pace_problem

    pool = profile.actor_pool
    problem = pace_problem(pool.max_rollouts_per_version, pool.workers, profile.learner.trajectories_per_update,
                           pool.matchmaking)
    if problem:
        raise ConfigError(problem)
    if sections.deploy.engine == "embedded":
        # Here, where the services will run; a Ray node's image is checked by its services at start.
        problem = profile.env.impl_problem(sections.deploy.platform)
        if problem:
            raise ConfigError(f"[env] {problem}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m deploy.profile", description="validate a run profile")
    parser.add_argument("profile", help="local | gpu | multigpu | cluster | a TOML file")
    args = parser.parse_args(argv)
    try:
        path = resolve(args.profile)
        check(path)
    except (ConfigError, tomllib.TOMLDecodeError) as err:
        print(f"profile error: {err}", file=sys.stderr)
        return 2
    print(f"profile {path}: ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
