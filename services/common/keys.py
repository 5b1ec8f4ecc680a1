"""Key expressions (DESIGN.md): one builder each, everything under `pounce/@v1/<run>/`."""

PREFIX = "pounce/@v1"
LEAGUE_OPS = ("register_checkpoint", "blob", "checkpoints", "results", "standings", "matrix", "matches", "ratings")


def _check(part: str, what: str) -> str:
    if not part or any(c in part for c in "/*$?#@ "):
        raise ValueError(f"{what} {part!r} must be non-empty and free of / * $ ? # @ and spaces")
    return part


def run_prefix(run: str) -> str:
    return f"{PREFIX}/{_check(run, 'run id')}"


def league(run: str, op: str) -> str:
    """The league_db queryable for one operation, e.g. `pounce/@v1/r1/league/standings`."""
    if op not in LEAGUE_OPS:
        raise ValueError(f"unknown league operation {op!r}")
    return f"{run_prefix(run)}/league/{op}"


def league_any_run(op: str) -> str:
    """What league_db declares: it serves every run that shares its router."""
    if op not in LEAGUE_OPS:
        raise ValueError(f"unknown league operation {op!r}")
    return f"{PREFIX}/*/league/{op}"


def run_of(key_expr: str) -> str:
    """The run id inside a `pounce/@v1/<run>/...` key."""
    parts = str(key_expr).split("/")
    if len(parts) < 3 or "/".join(parts[:2]) != PREFIX:
        raise ValueError(f"{key_expr!r} is not a pounce key")
    return parts[2]


def alive(run: str, service: str, instance: str) -> str:
    return f"{run_prefix(run)}/alive/{_check(service, 'service')}/{_check(instance, 'instance')}"


def alive_any_run(service: str, instance: str) -> str:
    return f"{PREFIX}/*/alive/{_check(service, 'service')}/{_check(instance, 'instance')}"


ROLE_NAMES = ("predator", "prey")


def _role(role: str) -> str:
    if role not in ROLE_NAMES:
        raise ValueError(f"role must be predator or prey, got {role!r}")
    return role


def traj(run: str, role: str, actor_id: str) -> str:
    """Where an actor publishes one role's trajectories."""
    return f"{run_prefix(run)}/traj/{_role(role)}/{_check(actor_id, 'actor id')}"


def traj_any_actor(run: str, role: str) -> str:
    """What a role's learner subscribes to."""
    return f"{run_prefix(run)}/traj/{_role(role)}/*"


def params(run: str, role: str) -> str:
    """A learner's published params (and its latest-params queryable)."""
    return f"{run_prefix(run)}/params/{_role(role)}"


def status(run: str, service: str, instance: str) -> str:
    """A process's counters (a queryable answering JSON)."""
    return f"{run_prefix(run)}/status/{_check(service, 'service')}/{_check(instance, 'instance')}"


def status_any(run: str) -> str:
    return f"{run_prefix(run)}/status/**"


def match(run: str, role: str) -> str:
    """The evaluator's matchmaking queryable for one learning role."""
    return f"{run_prefix(run)}/match/{_role(role)}"


# A matchmaking reply's same-era assignment (evaluator -> actor -> trajectory meta -> learner):
# the opponent is the other learner's current params, not a checkpoint id.
LATEST = "latest"
SAME_ERA = "same_era"
