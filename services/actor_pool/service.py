"""The actor pool: W worker processes, each a batched MJX env running the shared rollout.

    pounce service actor-pool --config deploy/profiles/local.toml

Workers are separate processes started with subprocess (`pounce service actor-worker`): never
forked after JAX or Zenoh is imported, and nothing is pickled to them (each reads the profile).

Opponents: every `assignment_rollouts` rollouts a worker asks the evaluator's matchmaking
queryable for an opponent of one learning role (predator and prey in turn). `latest` is
same-era play: both roles act with their learners' latest params and both learn. A checkpoint
id is a league opponent: its frozen policy params (fetched from league_db once, cached by blob
sha256) act for the other role and only the asking role's trajectory is published. When no
evaluator answers, the worker plays same-era and asks again after `match_retry_s`. When the
opponent changes the env is reset, so every reported episode was played against one opponent.

Per rollout a worker takes the latest params of each learning role (pushed by the learners;
queried at start for late joiners), runs the jitted rollout, and publishes the learning roles'
compact trajectories tagged with behaviour param version and the opponent's checkpoint id; with
BLOCK congestion control a slow learner makes it wait. Finished episodes are reported to
league_db as `training` results (result id = actor id + sequence, so a retry never
double-counts) once both sides have a registered checkpoint. Bad params messages and bad
matchmaking replies are rejected and counted; the pool restarts a worker that dies.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import pathlib
import queue
import signal
import subprocess
import sys
import threading
import time
from typing import Any

from services.actor_pool.pace import PaceThrottle
from services.common.config import EnvSection, RunSection, command_overrides, load_sections
from services.common.files import write_atomic
from services.common.keys import LATEST
from services.common.keys import SAME_ERA as SAME_ERA_KIND
from services.common.progress import progress
from services.common.zenoh_session import ZenohConfig
from sim import outcome as outcomes
from sim.terrain.config import CurriculumConfig

log = logging.getLogger("pounce.actor_pool")


@dataclasses.dataclass(frozen=True)
class ActorPoolConfig:
    workers: int = 1
    num_envs: int = 16
    """Envs per worker."""
    horizon: int = 32
    seed: int = 0
    max_truncated: int = 256
    """Must match the learners' learner.max_truncated."""
    report_results: bool = True
    params_timeout_s: float = 300.0
    """How long a worker waits for both learners' first params."""
    matchmaking: bool = True
    """Ask the evaluator for opponents (false: always same-era, latest vs latest)."""
    assignment_rollouts: int = 8
    """Rollouts played per opponent assignment."""
    match_timeout_s: float = 1.0
    match_retry_s: float = 10.0
    """After a matchmaking query nobody answered, play same-era this long before asking again."""
    opponent_cache: int = 8
    """League opponents' params kept in memory (by blob sha256)."""
    state_dir: str = "runs/{run}/actor_pool"
    """Where each worker keeps its terrain curriculum level (curriculum-w<i>.json), so a
    restarted pool never demotes."""
    max_rollouts_per_version: int = 0
    """Pace (services/actor_pool/pace.py): publish at most this many trajectories per role
    under one param version, then wait for the next version; 0: never wait (the learners'
    max_policy_lag drops what arrives too stale). With matchmaking on it must be 0 or at least
    learner.trajectories_per_update (pace.pace_problem; the profile check refuses less)."""
    pace_timeout_s: float = 10.0
    """The longest a paced worker waits for a new version before it rolls out anyway."""
    devices: tuple[str, ...] = ()
    """Cards for the workers, round-robin (worker i: CUDA_VISIBLE_DEVICES = devices[i % n]);
    empty: every worker sees what the pool sees."""

    def __post_init__(self):
        if self.workers < 1 or self.num_envs < 1 or self.horizon < 1 or self.assignment_rollouts < 1:
            raise ValueError("actor_pool.workers, num_envs, horizon and assignment_rollouts must be >= 1")
        if self.max_rollouts_per_version < 0 or self.pace_timeout_s <= 0:
            raise ValueError("actor_pool.max_rollouts_per_version must be >= 0 and pace_timeout_s > 0")


@dataclasses.dataclass(frozen=True)
class ActorPoolFile:
    run: RunSection = RunSection()
    zenoh: ZenohConfig = ZenohConfig()
    env: EnvSection = EnvSection()
    actor_pool: ActorPoolConfig = ActorPoolConfig()
    curriculum: CurriculumConfig = CurriculumConfig()


def load_actor_pool_file(path, overrides=None) -> ActorPoolFile:
    return load_sections(ActorPoolFile, path, overrides)


class Worker:
    """One worker process's loop (everything heavy is imported here, after spawn)."""

    def __init__(self, file: ActorPoolFile, index: int, stop):
        import jax

        from services.common.checkpoint import PolicyCache
        from services.common.plumbing import Rejections
        from sim import compact
        from sim.curriculum import Curriculum
        from sim.networks import networks_for, policy_params
        from sim.rollout import make_rollout, rollout_stats
        from sim.scene import ROLES

        self.jax, self.compact, self.ROLES = jax, compact, ROLES
        self.file, self.cfg, self.index, self.stop = file, file.actor_pool, index, stop
        self.run = file.run.name
        self.actor_id = f"w{index}-{os.getpid()}"
        self.env = file.env.make(self.cfg.num_envs)
        self.sim_version = self.env.config.sim_version  # names this game's settings in every result
        self.networks = networks_for(self.env)  # with the estimator for vision variants
        self.template = policy_params(self.networks.init(jax.random.PRNGKey(0)))
        self.layouts = {r: compact.Layout.of(self.env.config, r) for r in ROLES}
        rollout = make_rollout(self.env, self.networks, self.cfg.horizon)

        def act_and_compact(params_by_role, env_state, key):
            env_state, traj = rollout(params_by_role, env_state, key)
            out = {}
            for role in ROLES:
                v = None
                if traj.vision is not None:
                    v = compact.compact_vision(self.networks.env_actor_obs_size, traj.roles[role], traj.vision[role])
                c = compact.for_learner(self.layouts[role], traj.roles[role], traj.terminated, traj.truncated,
                                        self.cfg.max_truncated, self.networks, params_by_role[role], v)
                out[role] = (c, v)
            ended = traj.terminated + traj.truncated > 0
            counts = {name: jax.numpy.sum(ended & (traj.outcome == code)) for name, code in outcomes.CODES.items()}
            # The rollout's outcome counts, speeds, reward-term means and terrain figures: the
            # learners log them with their updates, the curriculum judges the cap ones.
            return env_state, out, counts, rollout_stats(traj, self.env.terrain.num_levels)

        self.step = jax.jit(act_and_compact)
        # The terrain curriculum of this worker's envs, persisted so a restart never demotes.
        self.curriculum = Curriculum(file.curriculum, self.env.terrain.num_levels, self.env.initial_level)
        self.curriculum_path = pathlib.Path(self.cfg.state_dir.format(run=self.run)) / f"curriculum-w{index}.json"
        if self.curriculum_path.is_file():
            try:
                self.curriculum.load_state_dict(json.loads(self.curriculum_path.read_text()))
            except (ValueError, KeyError, TypeError) as err:
                log.warning("ignoring unreadable %s: %s", self.curriculum_path, err)
        self.rejected = Rejections(f"actor[{self.actor_id}]")
        self.latest: dict[str, tuple] = {}  # role -> (version, checkpoint_id, params)
        self.lock = threading.Lock()
        self.pace = PaceThrottle(self.cfg.max_rollouts_per_version, self.cfg.pace_timeout_s)
        self.sequence = 0
        self.counters = {"rollouts": 0, "agent_steps": 0, "bytes_sent": 0, "results_reported": 0,
                         "results_pending": 0, "assignments_same_era": 0, "assignments_league": 0,
                         "match_fallbacks": 0}
        self.opponents = PolicyCache(self.template, self.cfg.opponent_cache)
        self.assignments = 0
        self.match_backoff_until = 0.0

    def on_params(self, sample):
        from services.common import wire

        try:
            msg = wire.decode(sample.payload.to_bytes(), expect_kind="params")
            if msg.role not in self.ROLES:
                raise wire.WireError("wrong_role", f"params for role {msg.role!r}")
            params = wire.unflatten_tree(self.template, msg.arrays)
        except wire.WireError as err:
            self.rejected(err.kind, str(err))
            return
        with self.lock:
            current = self.latest.get(msg.role)
            if current is None or msg.param_version >= current[0]:
                self.latest[msg.role] = (msg.param_version, str(msg.meta.get("checkpoint_id", "")), params)
        self.pace.saw_version(msg.role, msg.param_version)

    def wait_for_params(self, session):
        from services.common import keys

        deadline = time.monotonic() + self.cfg.params_timeout_s
        while not self.stop.is_set():
            with self.lock:
                if all(r in self.latest for r in self.ROLES):
                    return True
            for role in self.ROLES:
                if role not in self.latest:
                    for reply in session.get(keys.params(self.run, role), timeout=2.0):
                        if reply.ok is not None:
                            self.on_params(reply.ok)
            if time.monotonic() > deadline:
                raise TimeoutError("no params from the learners")
            time.sleep(0.2)
        return False

    # --- opponents ---

    def next_assignment(self, session, league) -> Assignment:
        """Asks matchmaking for an opponent of one learning role (the roles take turns).

        Worker i starts its turns at role i: a league opponent feeds only the asking role's
        learner, so workers that all asked for the same role at once would leave the other
        role's learner with no trajectories for a whole assignment (the first league hour on
        the H100, RESULTS.md, issue 26)."""
        from services.common import codec, keys

        role = self.ROLES[(self.assignments + self.index) % len(self.ROLES)]
        self.assignments += 1
        if not self.cfg.matchmaking or time.monotonic() < self.match_backoff_until:
            return SAME_ERA
        reply = None
        for r in session.get(keys.match(self.run, role), payload=codec.encode({"actor_id": self.actor_id}),
                             timeout=self.cfg.match_timeout_s):
            try:
                if r.ok is None:
                    raise codec.BadMessage("match_error", codec.decode(r.err.payload.to_bytes()).get("error", "?"))
                reply = _parse_match(codec.decode(r.ok.payload.to_bytes(), max_bytes=1 << 16), role)
            except codec.BadMessage as err:
                self.rejected(err.kind, str(err))
            break
        if reply is None:
            self.counters["match_fallbacks"] += 1
            self.match_backoff_until = time.monotonic() + self.cfg.match_retry_s
            return SAME_ERA
        if reply["opponent"] == LATEST:
            return SAME_ERA
        other = "prey" if role == "predator" else "predator"
        try:
            params = self.opponents.get(league, reply["opponent"], reply["sha256"])
        except Exception as err:  # unreachable league_db, corrupt or foreign blob: play same-era instead
            self.rejected("opponent_params", f"{reply['opponent']}: {err}")
            return SAME_ERA
        return Assignment(learning=(role,), frozen_role=other, frozen_id=reply["opponent"], frozen_params=params,
                          kind=reply["kind"])

    def status(self) -> dict:
        return {"service": "actor", "counters": {**self.counters, "opponents_fetched": self.opponents.fetched},
                "rejected": self.rejected.snapshot(), "curriculum": self.curriculum.state_dict()}

    def serve(self):
        from services.common import keys
        from services.common.league_client import LeagueClient
        from services.common.plumbing import bulk_publisher, declare_status
        from services.common.zenoh_session import open_session

        with open_session(self.file.zenoh) as session:
            sub = session.declare_subscriber(f"{keys.run_prefix(self.run)}/params/*", self.on_params)
            publishers = {r: bulk_publisher(session, keys.traj(self.run, r, self.actor_id)) for r in self.ROLES}
            league = LeagueClient(session, self.run, timeout_s=10.0)
            status = declare_status(session, keys.status(self.run, "actor", self.actor_id), self.status)
            token = session.liveliness().declare_token(keys.alive(self.run, "actor", self.actor_id))
            try:
                progress(log, "actor %s waiting for both learners' first params", self.actor_id)
                if not self.wait_for_params(session):
                    return
                progress(log, "actor %s has params; compiling its rollout (the first one takes a while)", self.actor_id)
                # Copying a rollout off the card, encoding and publishing it (~60 MB for both
                # roles at 4096 envs x 32 steps) runs on a thread of its own while the next
                # rollout runs on the card. Its queue holds one rollout: a sender slower than the
                # card makes this loop wait, so memory stays bounded.
                outbox: queue.Queue = queue.Queue(maxsize=1)
                sender = threading.Thread(target=self._send_loop, args=(outbox, publishers, league),
                                          name="sender", daemon=True)
                sender.start()
                try:
                    self._rollout_loop(session, league, outbox, sender)
                finally:
                    # What is queued is still published, then the sender ends; the pool kills a
                    # worker 30 s after asking it to stop.
                    deadline = time.monotonic() + 20.0
                    while sender.is_alive() and time.monotonic() < deadline:
                        with contextlib.suppress(RuntimeError):  # it died meanwhile: nothing to end
                            if self._hand_off(outbox, None, sender):
                                break
                    sender.join(timeout=max(0.0, deadline - time.monotonic()))
            finally:
                for entity in (token, status, sub, *publishers.values()):
                    entity.undeclare()

    def _rollout_loop(self, session, league, outbox: queue.Queue, sender: threading.Thread):
        """Assignment -> rollout (`step`) -> curriculum -> hand-off to the sender, until stop.
        A new opponent resets the envs, so each reported episode had one opponent."""
        jax = self.jax
        key = jax.random.PRNGKey(self.cfg.seed * 1000 + self.index)
        key, reset_key = jax.random.split(key)
        env_state = self.env.reset(reset_key, level_cap=self.curriculum.level)
        self.counters["send_wait_s"] = 0.0
        assignment, rollouts_left = SAME_ERA, 0
        while not self.stop.is_set():
            if rollouts_left == 0:
                new = self.next_assignment(session, league)
                if new.frozen_id != assignment.frozen_id:
                    key, reset_key = jax.random.split(key)
                    env_state = self.env.reset(reset_key, level_cap=self.curriculum.level)
                assignment, rollouts_left = new, self.cfg.assignment_rollouts
                self.counters["assignments_league" if new.frozen_id else "assignments_same_era"] += 1
            rollouts_left -= 1
            self.pace.wait(assignment.learning, self.stop)
            with self.lock:
                snapshot = dict(self.latest)
            if assignment.frozen_id:  # the league opponent acts with its frozen params
                snapshot[assignment.frozen_role] = (-1, assignment.frozen_id, assignment.frozen_params)
            key, k = jax.random.split(key)
            env_state, rollout = self._play(env_state, snapshot, assignment, k)
            for role in assignment.learning:  # counted now: the sender publishes it next
                self.pace.sent(role, snapshot[role][0])
            waited = time.monotonic()
            while not self._hand_off(outbox, rollout, sender) and not self.stop.is_set():
                pass
            self.counters["send_wait_s"] = round(self.counters["send_wait_s"] + time.monotonic() - waited, 3)

    def _play(self, env_state, snapshot: dict, assignment: Assignment, key) -> tuple[Any, Rollout]:
        """One rollout with the snapshot's params; the curriculum sees its statistics (and a
        promotion raises the envs' level cap, persisted at once)."""
        jax = self.jax
        env_state, out, counts, stats = self.step({r: snapshot[r][2] for r in self.ROLES}, env_state, key)
        self.sequence += 1
        if self.sequence == 1:
            jax.block_until_ready(counts)
            progress(log, "actor %s: first rollout done; trajectories flowing", self.actor_id)
        stats = {name: float(v) for name, v in jax.device_get(stats).items()}  # the rollout's end
        if self.curriculum.observe(stats):
            env_state = self.env.set_level_cap(env_state, self.curriculum.level)
            write_atomic(self.curriculum_path, json.dumps(self.curriculum.state_dict()).encode())
            log.info("terrain curriculum promoted to level %d", self.curriculum.level)
        level_share = [stats[f"terrain/level_share/{i}"] for i in range(self.env.terrain.num_levels)]
        return env_state, Rollout(out, counts, snapshot, assignment, self.curriculum.level, level_share,
                                  self.sequence, stats)

    @staticmethod
    def _hand_off(outbox: queue.Queue, rollout, sender: threading.Thread) -> bool:
        """Queues `rollout` for the sender -> True; False after a short wait (try again). A dead
        sender raises: its exception was logged, and the pool restarts this worker."""
        if not sender.is_alive():
            raise RuntimeError("the worker's sender thread died")
        try:
            outbox.put(rollout, timeout=0.5)
            return True
        except queue.Full:
            return False

    def _send_loop(self, outbox: queue.Queue, publishers, league):
        """Rollouts -> their learning roles' trajectories on the wire and their episodes reported
        to league_db, in order, until a None. Results not yet accepted are kept for the next try."""
        from services.common import wire
        from services.common.league_client import LeagueError, LeagueUnavailable

        jax = self.jax
        unreported: list[dict] = []
        try:
            while (rollout := outbox.get()) is not None:
                snapshot = rollout.snapshot
                for role in rollout.assignment.learning:
                    opponent = "prey" if role == "predator" else "predator"
                    msg = wire.Message(
                        kind="trajectory", role=role, arrays=self._arrays(jax.device_get(rollout.out[role])),
                        param_version=snapshot[role][0], opponent_checkpoint=snapshot[opponent][1],
                        actor_id=self.actor_id, sequence=rollout.sequence,
                        meta={"opponent_version": snapshot[opponent][0], "assignment": rollout.assignment.kind,
                              "terrain_level_cap": rollout.level_cap, "terrain_level_share": rollout.level_share,
                              "rollout_stats": rollout.stats},
                    )
                    payload = wire.encode(msg)
                    publishers[role].put(payload)
                    self.counters["bytes_sent"] += len(payload)
                self.counters["rollouts"] += 1
                self.counters["pace_wait_s"] = round(self.pace.waited_s, 3)
                self.counters["pace_timeouts"] = self.pace.timeouts
                self.counters["agent_steps"] += len(rollout.assignment.learning) * self.cfg.horizon * self.cfg.num_envs
                if self.cfg.report_results:
                    result = self._result(jax.device_get(rollout.counts), snapshot, rollout.sequence)
                    if result is not None:
                        unreported.append(result)
                    if unreported and all(snapshot[r][1] for r in self.ROLES):
                        try:
                            league.report_results(unreported)
                            self.counters["results_reported"] += len(unreported)
                            unreported = []
                        except (LeagueError, LeagueUnavailable) as err:
                            log.warning("reporting results failed (kept for retry): %s", err)
                    self.counters["results_pending"] = len(unreported)
        except Exception:
            log.exception("the sender thread failed")
            raise

    def _arrays(self, compacted):
        c, v = compacted
        arrays = self.compact.to_arrays(c)
        if v is not None:
            arrays.update(self.compact.vision_to_arrays(v))
        return arrays

    def _result(self, counts, snapshot, sequence: int):
        """One `training` result per rollout, attributed to both roles' latest registered
        checkpoints (the params in use are at most checkpoint_every updates newer)."""
        episodes = int(sum(int(v) for v in counts.values()))
        pred_ckpt, prey_ckpt = snapshot["predator"][1], snapshot["prey"][1]
        if episodes == 0 or not pred_ckpt or not prey_ckpt:
            return None
        return {
            "result_id": f"{self.actor_id}:{sequence}", "predator_ckpt": pred_ckpt, "prey_ckpt": prey_ckpt,
            **{name: int(v) for name, v in counts.items()}, "episodes": episodes, "source": "training",
            "seeds": [self.cfg.seed, self.index, sequence], "sim_version": self.sim_version,
        }


@dataclasses.dataclass(frozen=True)
class Assignment:
    """Who plays whom for the next rollouts: the learning roles, and a frozen league opponent."""

    learning: tuple[str, ...] = ("predator", "prey")
    frozen_role: str = ""
    frozen_id: str = ""
    frozen_params: Any = None
    kind: str = SAME_ERA_KIND


SAME_ERA = Assignment()


@dataclasses.dataclass(frozen=True)
class Rollout:
    """One rollout on its way to the sender thread: its outputs (still on the card) and what it
    was played with."""

    out: dict
    counts: Any
    snapshot: dict  # role -> (param version, checkpoint id, params)
    assignment: Assignment
    level_cap: int
    level_share: list
    sequence: int
    stats: dict  # name -> float: sim.rollout.rollout_stats of this rollout, for the learners' logs


def _parse_match(body: dict, role: str) -> dict:
    """A matchmaking reply -> {opponent, kind, sha256}; anything else is a BadMessage."""
    from services.common.codec import BadMessage

    result = body.get("result")
    if not isinstance(result, dict) or result.get("role") != role:
        raise BadMessage("bad_match", f"not an assignment for {role}: {result!r:.200}")
    opponent, kind = result.get("opponent"), result.get("kind")
    if not isinstance(opponent, str) or not opponent or not isinstance(kind, str):
        raise BadMessage("bad_match", "assignment without opponent or kind")
    other = "prey" if role == "predator" else "predator"
    if opponent != LATEST:
        # checkpoint ids are <run>:<role>:<step>; only the other role's can act as the opponent
        if opponent.split(":")[-2:-1] != [other] or not isinstance(result.get("sha256"), str):
            raise BadMessage("bad_match", f"{opponent!r} is not a {other} checkpoint with a sha256")
    return {"opponent": opponent, "kind": kind, "sha256": result.get("sha256", "")}


def _overrides(args):
    return command_overrides(args, {"run.name": getattr(args, "run", None),
                                    "actor_pool.workers": getattr(args, "workers", None)})


def worker_main(args) -> int:
    """`pounce service actor-worker --index I`: one worker (started by the pool)."""
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s actor[{args.index}] %(levelname)s %(message)s")
    file = load_actor_pool_file(args.config, _overrides(args))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    Worker(file, args.index, stop).serve()
    return 0


def main(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    file = load_actor_pool_file(args.config, _overrides(args))  # validate before starting anything
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    workers: dict[int, subprocess.Popen] = {}
    restarts = 0

    def start(i):
        cmd = [sys.executable, "-m", "services.cli", "service", "actor-worker", "--index", str(i)]
        if args.config:
            cmd += ["--config", str(args.config)]
        if getattr(args, "run", None):
            cmd += ["--run", args.run]
        for item in getattr(args, "set", None) or []:
            cmd += ["--set", item]
        env = dict(os.environ, POUNCE_PARENT_PID=str(os.getpid()))
        if file.actor_pool.devices:
            env["CUDA_VISIBLE_DEVICES"] = file.actor_pool.devices[i % len(file.actor_pool.devices)]
        workers[i] = subprocess.Popen(cmd, env=env)

    for i in range(file.actor_pool.workers):
        start(i)
    while not stop.is_set():
        stop.wait(1.0)
        for i, p in list(workers.items()):
            if p.poll() is not None and not stop.is_set():
                restarts += 1
                log.warning("worker %d exited with %s; restarting (%d restarts)", i, p.returncode, restarts)
                start(i)
    for p in workers.values():
        p.terminate()
    for p in workers.values():
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
    return 0
