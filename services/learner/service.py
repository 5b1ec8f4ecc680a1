"""The learner service: one process per role.

    pounce service learner --role predator --config deploy/profiles/local.toml

receive trajectories for its role -> assemble the PPO batch -> update -> publish versioned params
(and answer a latest-params query) -> save a local checkpoint and register it in league_db every
`checkpoint_every` updates. On restart it resumes from its latest local checkpoint; param
versions (one per publish) are persisted, so they keep increasing across restarts. Trajectories whose behaviour version lags the
current one by more than `max_policy_lag` are dropped and counted; undecodable, wrong-version,
wrong-shape or non-finite messages are rejected and counted by kind.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import os
import pathlib
import queue
import signal
import threading
import time
from typing import Any, NamedTuple

import jax
import numpy as np

from services.common import checkpoint, keys, wire
from services.common.config import EnvSection, RunSection, command_overrides, load_sections, to_mapping
from services.common.league_client import LeagueClient, LeagueError, LeagueUnavailable
from services.common.metrics_log import MetricsLog
from services.common.plumbing import BoundedInbox, Rejections, bulk_publisher, declare_status
from services.common.progress import progress
from services.common.zenoh_session import ZenohConfig, open_session
from services.learner import estimator_training, ppo
from sim import compact, observations
from sim.networks import PolicyNetworks, networks_for, policy_params
from sim.stats import summarize, window_mean, window_sum

log = logging.getLogger("pounce.learner")


@dataclasses.dataclass(frozen=True)
class LearnerServiceConfig:
    trajectories_per_update: int = 1
    """Actor trajectories (each T x B_actor) concatenated into one PPO batch."""
    max_policy_lag: int = 4
    """Drop trajectories whose behaviour params are more than this many versions old."""
    checkpoint_every: int = 10
    """Save locally and register in league_db every this many updates."""
    checkpoint_dir: str = "runs/{run}/learner_{role}"
    keep_checkpoints: int = 3
    """Local checkpoint files kept (league_db keeps every registered one)."""
    inbox: int = 8
    """Bounded inbox of trajectory messages."""
    on_full: str = "block"
    """block: a full inbox makes actors wait; drop_oldest: keep the newest."""
    max_truncated: int = 256
    """Padding of the per-trajectory list of timed-out steps (one compiled shape)."""
    seed: int = 0
    metrics_path: str = "runs/{run}/learner_{role}/metrics.jsonl"
    """One line per `log_every` updates: the fused trainer's metrics for this role (its PPO
    losses, action std, the pooled outcomes, speeds and reward-term means of the rollouts it
    learned from, policy lag, learned env-steps/s), and the outcomes and speeds again per
    opponent group: `vs_same_era/...` and `vs_league/...` (`UpdateLog`)."""
    tensorboard_dir: str | None = "runs/{run}/tensorboard/learner_{role}"
    """The same scalars as TensorBoard events (unset: none)."""
    log_every: int = 1
    max_rejected_updates_in_a_row: int = 20
    """Updates dropped for a NaN or inf (ppo.update) before the learner stops with an error."""
    data_parallel: bool = False
    """Split each PPO batch over every card this process sees (deploy's CUDA_VISIBLE_DEVICES
    for the learner) with the params replicated (services/learner/data_parallel.py); false or
    one card: the first card only."""
    compile_ahead_for: tuple[int, ...] = ()
    """[horizon, num_envs] of the actors' trajectories: the update is compiled for that batch
    (on zeros, thrown away) while the learner waits for the first one, so its compile overlaps
    the actors' instead of following it (53 s on an H100, RESULTS.md, issue 26). deploy sets it
    from [actor_pool]; empty: the first batch compiles it. A batch of another shape still
    trains, after its own compile."""

    def __post_init__(self):
        if self.compile_ahead_for and (len(self.compile_ahead_for) != 2 or min(self.compile_ahead_for) < 1):
            raise ValueError(f"learner.compile_ahead_for must be [horizon, num_envs] (both >= 1) or empty, "
                             f"got {list(self.compile_ahead_for)}")


@dataclasses.dataclass
class Batch:
    """`trajectories_per_update` decoded trajectories with their behaviour versions, joined and
    already on the learner's card(s): the decoder thread builds it while the update runs."""

    items: list  # [((CompactTrajectory, VisionCompact | None, rollout stats), behaviour param version)]
    placed: tuple  # (CompactTrajectory, VisionCompact | None) of device arrays


class TrainState(NamedTuple):
    """What `Learner.step` takes and returns: the PPO state (params, optimiser, update step), the
    estimator's own optimiser state (vision; {} otherwise) and the PRNG key of the next update."""

    ppo: ppo.LearnerState
    estimator_opt: Any
    key: jax.Array


@dataclasses.dataclass
class Served:
    """What the serving loop keeps beside the TrainState: the published param version, the
    latest registered checkpoint (the parent of the next) and the env-steps learned from."""

    version: int
    checkpoint_id: str
    env_steps: int


@dataclasses.dataclass(frozen=True)
class LearnerFile:
    run: RunSection = RunSection()
    zenoh: ZenohConfig = ZenohConfig()
    env: EnvSection = EnvSection()
    learner: LearnerServiceConfig = LearnerServiceConfig()
    ppo: ppo.PPOConfig = ppo.PPOConfig()
    estimator: estimator_training.EstimatorTrainConfig = estimator_training.EstimatorTrainConfig()


def load_learner_file(path, overrides=None) -> LearnerFile:
    return load_sections(LearnerFile, path, overrides)


def params_message(role: str, state: ppo.LearnerState, version: int, checkpoint_id: str) -> bytes:
    return wire.encode(wire.Message(
        kind="params", role=role, arrays=wire.flatten_tree(jax.device_get(policy_params(state.params))),
        param_version=version, meta={"checkpoint_id": checkpoint_id, "update_step": int(state.update_step)},
    ))


class Learner:
    def __init__(self, file: LearnerFile, role: str):
        if role not in ("predator", "prey"):
            raise ValueError(f"--role must be predator or prey, got {role!r}")
        self.file, self.role, self.cfg = file, role, file.learner
        self.ppo_cfg = file.ppo.for_role(role)  # [ppo] with this role's [ppo.<role>] applied
        self.run = file.run.name
        game = file.env.env_config()  # (also validates [env])
        self.sim_version = game.sim_version
        self.layout = compact.Layout.of(game, role)
        if file.env.obs in observations.VISION_VARIANTS:
            # The estimator needs the env's LiDAR (ray directions, encoding): a one-env copy,
            # never stepped.
            self.networks = networks_for(file.env.make(1))
        else:
            self.networks = PolicyNetworks(self.layout.actor_width, self.layout.critic_width, 12)
        self.vision = self.networks.vision
        self.checkpoint_dir = pathlib.Path(self.cfg.checkpoint_dir.format(run=self.run, role=role))
        self.rejected = Rejections(f"learner[{role}]")
        self.counters = {"updates": 0, "trajectories": 0, "dropped_stale": 0, "agent_steps": 0,
                         "checkpoints_registered": 0, "wait_s": 0.0, "inbox_dropped": 0,
                         "updates_rejected_non_finite": 0, "resume_skipped_non_finite": 0}
        self.rejected_in_a_row = 0
        self.compiled_ahead = False  # set by the compile-ahead thread once `step` is compiled
        self.lags: collections.deque[int] = collections.deque(maxlen=1000)  # the latest, for the median
        self.batch_lags: list[int] = []  # the lags of the batch the update loop took last
        self.metrics: dict[str, float] = {}  # the latest update's PPO metrics, for status and the curves
        self.terrain: dict[str, dict] = {}  # actor id -> its latest terrain level share and cap
        self.stop = threading.Event()
        # Fresh trajectories of a batch that also held a stale one, handed back by the update
        # loop to the decoder thread, which joins them with the next ones.
        self.returned: collections.deque = collections.deque()
        self.data_parallel = None
        if self.cfg.data_parallel and len(jax.local_devices()) > 1:
            from services.learner.data_parallel import DataParallel

            self.data_parallel = DataParallel()
            self.counters["data_parallel_cards"] = self.data_parallel.size
            # Every output (state, optimiser state, metrics) comes back replicated on the mesh.
            self.step = jax.jit(self._step, out_shardings=self.data_parallel.replicated)
        else:
            self.step = jax.jit(self._step)

    def _step(self, state: TrainState, batch: tuple) -> tuple[TrainState, dict]:
        """One update on a joined batch (CompactTrajectory, VisionCompact | None): PPO, and for
        vision one estimator update on the same window. Pure (jitted as `step`): the seam the
        tests drive, with `serve` only the loop around it."""
        c, v = batch
        key, k = jax.random.split(state.key)
        k_ppo, k_est = jax.random.split(k)
        traj, terminated, truncated = compact.rebuild(self.layout, c, v)
        learner, metrics = ppo.update(state.ppo, self.networks, traj, terminated, truncated, k_ppo, self.ppo_cfg)
        estimator_opt = state.estimator_opt
        if v is not None:
            vision = estimator_training.batch_of(self.networks, traj, compact.estimator_inputs(v), terminated, truncated)
            learner, estimator_opt, em = estimator_training.train_learner(
                learner, estimator_opt, vision, self.networks, self.file.estimator, k_est)
            metrics = {**metrics, **em}
        return TrainState(learner, estimator_opt, key), metrics

    def compile_ahead(self, state: TrainState) -> bool:
        """Compiles `step` for the batch `compile_ahead_for` names (trajectories_per_update
        actors' T x B rollouts, placed as the decoder places them) by running it once on zeros
        and dropping the result. -> False where it is unset."""
        if not self.cfg.compile_ahead_for:
            return False
        T, B = self.cfg.compile_ahead_for
        one = compact.zeros(self.layout, T, B, self.cfg.max_truncated)
        vision = (None if self.vision is None else
                  compact.vision_zeros(T, B, self.vision.config.actor_extra, self.vision.rays, self.vision.config.gru))
        joined = compact.join_with_vision([(one, vision)] * self.cfg.trajectories_per_update)
        jax.block_until_ready(self.step(state, self.place(joined)))
        return True

    def _compile_ahead_logged(self, state: TrainState):
        """`compile_ahead` on the serve loop's helper thread: its time, or why it failed (the
        first batch compiles the update then; nothing else changes)."""
        t0 = time.monotonic()
        try:
            if self.compile_ahead(state):
                self.compiled_ahead = True
                T, B = self.cfg.compile_ahead_for
                progress(log, "learner %s: update compiled ahead for %d x %d x %d agent-steps in %.1f s", self.role,
                         self.cfg.trajectories_per_update, T, B, time.monotonic() - t0)
        except Exception as err:  # noqa: BLE001  an optimisation: its failure must not stop the learner
            log.warning("learner %s: compiling the update ahead failed (%r); the first batch compiles it", self.role, err)

    # --- state ---

    def initial_state(self):
        template = ppo.init_learner(self.networks, self.ppo_cfg, jax.random.PRNGKey(self.cfg.seed))
        files = checkpoint.complete(self.checkpoint_dir, "step-*.ckpt")
        if not files:
            return template, {"checkpoint_id": "", "env_steps": 0}
        # A checkpoint holding NaN or inf (saved by code without ppo's non-finite guard) would be
        # served, rejected by every actor, and stall the league without a word: it is moved
        # aside (kept, as `*.ckpt.non_finite`, out of the resume and pruning globs) and the newest
        # finite one resumes instead. None at all is an error, not a fresh start.
        for path in reversed(files):
            state, metadata, _ = checkpoint.load(path, template)
            if bool(ppo.all_finite((state.params, state.opt_state))):
                log.info("resumed %s from %s (update %d)", self.role, path, int(state.update_step))
                return state, metadata
            self.counters["resume_skipped_non_finite"] += 1
            for f in (path, path.with_name(path.name + ".sha256")):
                os.replace(f, f.with_name(f.name + ".non_finite"))
            log.error("%s: checkpoint %s holds NaN or inf; moved aside, trying an older one", self.role, path)
        raise RuntimeError(f"learner {self.role}: every checkpoint in {self.checkpoint_dir} holds NaN or inf "
                           f"({len(files)} of them); restore a good one or move them aside to start afresh")

    def resume(self) -> tuple[TrainState, Served]:
        """The latest local checkpoint (or fresh params) as a TrainState, and the next param
        version: above every one published before, stored at once."""
        learner, metadata = self.initial_state()
        self.counters["resumed_from_update"] = int(learner.update_step)
        served = Served(max(self.load_version(), int(learner.update_step)) + 1,
                        metadata.get("checkpoint_id", ""), metadata.get("env_steps", 0))
        self.store_version(served.version)
        key = jax.random.fold_in(jax.random.PRNGKey(self.cfg.seed), int(learner.update_step))
        # The estimator's own Adam state (vision only; restarts with the process, its weights
        # are in the checkpoint).
        estimator_opt = ({} if self.vision is None
                         else estimator_training.optimizer(self.file.estimator).init(learner.params["estimator"]))
        state = TrainState(learner, estimator_opt, key)
        if self.data_parallel is not None:
            state = self.data_parallel.place_state(state)
        return state, served

    def load_version(self) -> int:
        path = self.checkpoint_dir / "version.json"
        try:
            return int(json.loads(path.read_text())["version"])
        except (FileNotFoundError, ValueError, KeyError):
            return 0

    def store_version(self, version: int):
        """Published versions survive a crash, so they keep increasing after a restart even when
        the params resume from an older checkpoint (actors keep the newest version they saw)."""
        path = self.checkpoint_dir / "version.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"version": version}))
        os.replace(tmp, path)

    def game_metadata(self) -> dict:
        """The game this checkpoint was trained in: every [env] setting and its sim_version."""
        return {"env": to_mapping(self.file.env), "sim_version": self.sim_version}

    def save(self, state, env_steps: int, league: LeagueClient | None, parent_id: str) -> str:
        step = int(state.update_step)
        path = self.checkpoint_dir / f"step-{step:010d}.ckpt"
        checkpoint_id = parent_id
        if league is not None:
            try:
                blob = checkpoint.policy_to_bytes(policy_params(state.params),
                                                  {"role": self.role, "update_step": step, **self.game_metadata()})
                checkpoint_id = league.register_checkpoint(self.role, step, env_steps, blob, parent_id or None)["id"]
                self.counters["checkpoints_registered"] += 1
            except (LeagueError, LeagueUnavailable) as err:
                log.warning("could not register checkpoint %d in league_db: %s", step, err)
        checkpoint.save(path, state, {"role": self.role, "update_step": step, "env_steps": env_steps,
                                      "checkpoint_id": checkpoint_id, **self.game_metadata()})
        for old in sorted(self.checkpoint_dir.glob("step-*.ckpt"))[: -self.cfg.keep_checkpoints]:
            old.unlink(missing_ok=True)
            old.with_name(old.name + ".sha256").unlink(missing_ok=True)
        return checkpoint_id

    # --- messages ---

    def decode(self, key: str, payload: bytes):
        """A trajectory message -> ((CompactTrajectory, VisionCompact | None, rollout stats,
        opponent group), behaviour version), or None when it is rejected (counted by kind). Runs
        on the decoder thread (serve)."""
        try:
            msg = wire.decode(payload, expect_kind="trajectory")
            if msg.role != self.role:
                raise wire.WireError("wrong_role", f"{msg.role} trajectory on the {self.role} learner")
            c = compact.from_arrays(msg.arrays, self.layout, self.cfg.max_truncated)
            v = None
            if self.vision is not None:
                T, B = c.log_prob.shape
                v = compact.vision_from_arrays(msg.arrays, T, B, self.vision.config.actor_extra, self.vision.rays,
                                               self.vision.config.gru)
        except wire.WireError as err:
            self.rejected(err.kind, str(err))
            return None
        except ValueError as err:
            self.rejected("bad_shape", str(err))
            return None
        self._note_terrain(msg)
        return (c, v, self._rollout_stats(msg), opponent_group(msg.meta)), msg.param_version

    def _lag(self, param_version: int, version: int) -> int | None:
        """-> how many versions `param_version` is behind `version`, or None (counted as stale)
        when that is more than max_policy_lag or negative."""
        lag = version - param_version
        if lag > self.cfg.max_policy_lag or lag < 0:
            self.counters["dropped_stale"] += 1
            return None
        return lag

    def take(self, batch: Batch, version: int):
        """-> the batch's device arrays when every trajectory in it is at most max_policy_lag
        behind `version` (their lags recorded), else None: the stale ones are dropped and
        counted, the fresh ones go back to the decoder to be joined with the next. Runs where the
        update does, so the lag is the one the update sees."""
        fresh = []
        for trajectory, param_version in batch.items:
            lag = self._lag(param_version, version)
            if lag is not None:
                fresh.append((trajectory, param_version, lag))
        if len(fresh) < len(batch.items):
            self.returned.extend((trajectory, param_version) for trajectory, param_version, _ in fresh)
            return None
        self.lags.extend(lag for _, _, lag in fresh)
        self.batch_lags = [lag for _, _, lag in fresh]
        self.counters["trajectories"] += len(fresh)
        return batch.placed

    def place(self, joined: tuple) -> tuple:
        """Host arrays -> the learner's card(s), the copy finished (so the update never waits on it)."""
        if self.data_parallel is not None:
            placed, _ = self.data_parallel.place_batch(*joined)
        else:
            placed = jax.device_put(joined, jax.local_devices()[0])
        return jax.block_until_ready(placed)

    def _note_terrain(self, msg):
        """Each actor's latest terrain difficulty distribution and level cap (from the
        trajectory's meta; malformed values are ignored, they carry no training data)."""
        share, cap = msg.meta.get("terrain_level_share"), msg.meta.get("terrain_level_cap")
        if isinstance(share, list) and 0 < len(share) <= 64 and all(isinstance(x, (int, float)) for x in share):
            self.terrain[msg.actor_id] = {"level_share": [float(x) for x in share],
                                          "level_cap": cap if isinstance(cap, int) else None}
            while len(self.terrain) > 256:  # bounded: long-gone actors drop out first
                self.terrain.pop(next(iter(self.terrain)))

    def _rollout_stats(self, msg) -> dict[str, float]:
        """The actor's statistics of the rollout this trajectory came from (its meta's
        `rollout_stats`: outcome counts, speeds, reward-term means), or {} where they are
        missing or malformed (counted; they carry no training data)."""
        raw = msg.meta.get("rollout_stats")
        if raw is None:
            return {}
        if (not isinstance(raw, dict) or len(raw) > 1024
                or not all(isinstance(k, str) and len(k) <= 128 and isinstance(v, (int, float))
                           and not isinstance(v, bool) and np.isfinite(v) for k, v in raw.items())):
            self.rejected("bad_rollout_stats", f"from {msg.actor_id}")
            return {}
        return {k: float(v) for k, v in raw.items()}

    def terrain_summary(self):
        """The difficulty distribution of the trajectories it learns from: the mean of the
        actors' latest level shares, and each actor's level cap."""
        terrain = list(self.terrain.items())  # one step: the decoder thread writes it
        rows = [t["level_share"] for _, t in terrain]
        if not rows or len({len(r) for r in rows}) != 1:
            return {}
        return {"level_share": [round(sum(col) / len(rows), 4) for col in zip(*rows)],
                "level_cap": {a: t["level_cap"] for a, t in terrain}}

    def status(self):
        lags = sorted(self.lags)  # one C-level copy: the update loop appends to it
        return {"service": "learner", "role": self.role, "counters": dict(self.counters),
                "rejected": self.rejected.snapshot(), "median_policy_lag": lags[len(lags) // 2] if lags else None,
                "metrics": self.metrics, "terrain": self.terrain_summary()}

    # --- the loop ---

    def serve(self):
        state, served = self.resume()
        instance = f"{self.role}-{os.getpid()}"
        with open_session(self.file.zenoh) as session:
            league = LeagueClient(session, self.run, timeout_s=30.0)
            inbox = BoundedInbox(self.cfg.inbox, self.cfg.on_full)
            subscriber = session.declare_subscriber(keys.traj_any_actor(self.run, self.role), inbox)
            publisher = bulk_publisher(session, keys.params(self.run, self.role))
            latest = {"bytes": params_message(self.role, state.ppo, served.version, served.checkpoint_id)}

            def publish(message: bytes):  # pushed to the actors, and the answer to late joiners' query
                latest["bytes"] = message
                publisher.put(message)

            params_queryable = session.declare_queryable(
                keys.params(self.run, self.role), lambda query: query.reply(keys.params(self.run, self.role),
                                                                            latest["bytes"]))
            status = declare_status(session, keys.status(self.run, "learner", instance), self.status)
            token = session.liveliness().declare_token(keys.alive(self.run, "learner", instance))
            publish(latest["bytes"])
            self.counters["version"] = served.version
            progress(log, "learner %s serving at version %d (update %d); waiting for the actors' first trajectories",
                     self.role, served.version, int(state.ppo.update_step))
            # Decoding a trajectory (checksum, finite check, shapes: ~47 ms for 4096 envs x 32
            # steps on a CPU core, benchmarks/learner_decode.py), joining a batch of them (~13 ms
            # for two) and copying it to the card run on a thread of their own, so they overlap
            # the update instead of adding to every cycle. Its queue holds one batch: when it is
            # full the decoder stops taking from the inbox, and a full inbox pushes back on the
            # actors.
            batches: queue.Queue = queue.Queue(maxsize=1)
            decoder = threading.Thread(target=self._decode_loop, args=(inbox, batches), name="decoder", daemon=True)
            decoder.start()
            ahead = threading.Thread(target=self._compile_ahead_logged, args=(state,), name="compile-ahead", daemon=True)
            ahead.start()
            try:
                self._update_loop(state, served, batches, decoder, league, publish, ahead)
            finally:
                self.stop.set()  # ends the decoder thread too
                inbox.close()
                decoder.join(timeout=5.0)
                # A compile still running when a stop comes early: the process ends after it (an
                # exit inside XLA's compile is not a clean one), within the supervisor's stop timeout.
                ahead.join(timeout=25.0)
                for entity in (token, status, params_queryable, subscriber, publisher):
                    entity.undeclare()
        log.info("learner %s stopped: %s", self.role, json.dumps(self.status()))

    def _update_loop(self, state: TrainState, served: Served, batches, decoder, league, publish,
                     ahead: threading.Thread | None = None):
        """Batches -> `step` -> checkpoint, publish, log; until stop. The last state is saved
        locally on the way out. `ahead`, the compile-ahead thread, is waited for before the first
        update (one compile of `step`, not two at once)."""
        curves = UpdateLog(self.role, self.cfg.metrics_path.format(run=self.run, role=self.role),
                           None if not self.cfg.tensorboard_dir
                           else self.cfg.tensorboard_dir.format(run=self.run, role=self.role))
        try:
            while not self.stop.is_set():
                ready = self._next_batch(batches, decoder)
                placed = None if ready is None else self.take(ready, served.version)
                if placed is None:
                    continue
                first = self.counters["updates"] == 0
                if first:
                    t_first = time.monotonic()
                    if ahead is not None and ahead.is_alive():
                        progress(log, "learner %s has its first batch; waiting for the update's compile", self.role)
                        ahead.join()
                    progress(log, "learner %s has its first batch; %s", self.role,
                             "the update was compiled ahead" if self.compiled_ahead else "compiling the update")
                state, metrics = self.step(state, placed)
                m = jax.device_get(metrics)  # scalars, and the wait for the update
                if first:
                    progress(log, "learner %s: first update done in %.1f s (%s)", self.role, time.monotonic() - t_first,
                             "its compile was ahead" if self.compiled_ahead else "compile included")
                if self._rejected_non_finite(m, served):
                    continue
                steps = int(np.prod(placed[0].log_prob.shape))
                served.env_steps += steps
                self.counters["updates"] += 1
                self.counters["agent_steps"] += steps
                self._publish_update(state.ppo, served, league, publish)
                self.metrics = {k: float(v) for k, v in m.items() if np.ndim(v) == 0}
                curves.add(self.metrics, [trajectory[2] for trajectory, _ in ready.items], self.batch_lags, steps,
                           groups=[trajectory[3] for trajectory, _ in ready.items])
                if self.counters["updates"] % self.cfg.log_every == 0:
                    curves.write(int(state.ppo.update_step), served.version, served.env_steps, self.counters)
                if self.counters["updates"] % 10 == 1:
                    log.info("%s v%d  value loss %.3f  kl %.4f  terrain %s", self.role, served.version,
                             self.metrics["loss/value"], self.metrics["ppo/approx_kl"],
                             self.terrain_summary().get("level_share", "-"))
        finally:
            if self.counters["updates"]:
                self.save(state.ppo, served.env_steps, None, served.checkpoint_id)
            curves.close()

    def _rejected_non_finite(self, metrics: dict, served: Served) -> bool:
        """True when `step` dropped its update for a NaN or inf (ppo.update keeps the state as it
        came): counted and logged, nothing published or checkpointed. Many in a row mean the data
        or the state is broken, and the learner stops loudly (the supervisor restarts it from its
        last checkpoint) rather than serve the same params for ever."""
        if not metrics.get("ppo/rejected_non_finite", 0.0):
            self.rejected_in_a_row = 0
            return False
        self.counters["updates_rejected_non_finite"] += 1
        self.rejected_in_a_row += 1
        log.warning("learner %s: update on version %d left NaN or inf (approx KL %s); dropped, params "
                    "unchanged (%d dropped, %d in a row)", self.role, served.version,
                    metrics.get("ppo/approx_kl"), self.counters["updates_rejected_non_finite"], self.rejected_in_a_row)
        if self.rejected_in_a_row >= self.cfg.max_rejected_updates_in_a_row:
            raise RuntimeError(f"learner {self.role}: {self.rejected_in_a_row} updates in a row left NaN or inf")
        return True

    def _publish_update(self, learner: ppo.LearnerState, served: Served, league, publish):
        """After an update: every `checkpoint_every` a checkpoint (local and in the league),
        then the next param version, stored before its params are published."""
        if int(learner.update_step) % self.cfg.checkpoint_every == 0:
            registered = self.counters["checkpoints_registered"]
            served.checkpoint_id = self.save(learner, served.env_steps, league, served.checkpoint_id)
            if registered == 0 and self.counters["checkpoints_registered"] == 1:
                progress(log, "learner %s: first checkpoint %s in the league", self.role, served.checkpoint_id)
        served.version += 1
        self.store_version(served.version)
        publish(params_message(self.role, learner, served.version, served.checkpoint_id))
        self.counters["version"] = served.version

    def _next_batch(self, batches: queue.Queue, decoder: threading.Thread) -> Batch | None:
        """The decoder's next placed batch, or None after 0.5 s without one (time counted in
        wait_s). Raises if the decoder has died while the learner is not stopping. On SIGTERM
        the decoder may see the stop first and end, and that is a stop, not a death."""
        waited = time.monotonic()
        try:
            return batches.get(timeout=0.5)
        except queue.Empty:
            if not decoder.is_alive() and not self.stop.is_set():
                raise RuntimeError("the learner's decoder thread died") from None
            return None
        finally:
            self.counters["wait_s"] = round(self.counters["wait_s"] + time.monotonic() - waited, 3)

    def _decode_loop(self, inbox: BoundedInbox, batches: queue.Queue):
        """Inbox messages -> decoded trajectories -> Batches of `trajectories_per_update` on the
        card, until stop. A rejected message is counted and skipped (decode never raises on bad
        input); trajectories that cannot be joined (actors with different horizons) are counted
        and dropped."""
        items = []
        while not self.stop.is_set():
            while self.returned and len(items) < self.cfg.trajectories_per_update:
                items.append(self.returned.popleft())
            if len(items) < self.cfg.trajectories_per_update:
                got = inbox.get(timeout=0.5)
                self.counters["inbox_dropped"] = inbox.dropped  # drop_oldest's count
                if got is None:
                    continue
                try:
                    trajectory = self.decode(*got)
                except Exception as err:  # noqa: BLE001  decode rejects bad input itself; this is a bug's
                    # exception on some message: counted and logged once, the learner goes on.
                    self.rejected("decode_error", repr(err))
                    continue
                if trajectory is not None:
                    items.append(trajectory)
                continue
            try:
                batch = Batch(items, self.place(compact.join_with_vision([trajectory[:2] for trajectory, _ in items])))
            except ValueError as err:
                self.rejected("join_error", f"{len(items)} trajectories: {err}")
                items = []
                continue
            items = []
            while not self.stop.is_set():
                try:
                    batches.put(batch, timeout=0.5)
                    break
                except queue.Full:
                    continue


def opponent_group(meta: dict) -> str:
    """Whom a trajectory's rollout was played against, from the actor's `assignment` meta:
    `same_era` (the other learner's live params; also an actor that sends no assignment) or
    `league` (a frozen checkpoint that matchmaking drew: pfsp, nash, ...)."""
    return keys.SAME_ERA if meta.get("assignment", keys.SAME_ERA) == keys.SAME_ERA else "league"


# What each opponent group's columns hold (`vs_<group>/...`): its outcome counts, pooled like the
# headline's, and both roles' planar speeds. Learning rollouts against the league hide how the
# live same-era game stands; these columns keep the two apart.
GROUP_KEYS = ("episodes/", "planar_speed/")


class UpdateLog:
    """A learner's curves: each line pools the updates since the last one (their PPO metrics
    averaged, under `<role>/`; the rollout statistics of their trajectories pooled as the fused
    trainer pools its iterations, sim/stats.py), with the policy lag and learned env-steps/s.
    The same pooling per opponent group gives the `vs_same_era/...` and `vs_league/...` columns."""

    def __init__(self, role: str, path: str, tensorboard_dir: str | None):
        self.role = role
        self.out = MetricsLog(path, tensorboard_dir)
        self._reset()

    def _reset(self):
        self.start = time.perf_counter()
        self.updates, self.steps, self.ppo, self.lags = 0, 0, {}, []
        self.rollouts, self.pooled, self.skipped = 0, None, 0
        self.by_group: dict[str, tuple[dict, int]] = {}

    def add(self, ppo_metrics: dict[str, float], rollout_stats: list[dict[str, float]], lags: list[int], steps: int,
            groups: list[str] | None = None):
        """`groups`: each rollout's opponent group (`opponent_group`), beside `rollout_stats`."""
        self.updates += 1
        self.steps += steps
        self.lags.extend(lags)
        for k, v in ppo_metrics.items():
            self.ppo[k] = self.ppo.get(k, 0.0) + v
        for st, group in zip(rollout_stats, groups or [keys.SAME_ERA] * len(rollout_stats)):
            if not st or (self.pooled is not None and st.keys() != self.pooled.keys()):
                self.skipped += 1  # an actor without stats, or of another terrain: not pooled
                continue
            self.pooled = window_sum(self.pooled, st)
            self.rollouts += 1
            pooled, n = self.by_group.get(group, (None, 0))
            self.by_group[group] = (window_sum(pooled, st), n + 1)

    def write(self, update_step: int, version: int, env_steps: int, counters: dict):
        if not self.updates:
            return
        elapsed = time.perf_counter() - self.start
        row = summarize(window_mean(self.pooled, self.rollouts)) if self.pooled is not None else {}
        for group, (pooled, n) in sorted(self.by_group.items()):
            part = summarize(window_mean(pooled, n))
            row.update({f"vs_{group}/{k}": v for k, v in part.items()
                        if k.startswith(GROUP_KEYS) or k in ("prey_win_rate", "locomotion_failure_rate")})
            row[f"vs_{group}/rollouts"] = n
        row.update({f"{self.role}/{k}": v / self.updates for k, v in self.ppo.items()})
        lags = sorted(self.lags)
        row.update({
            "iteration": update_step, "update_step": update_step, "version": version, "env_steps": env_steps,
            "env_steps_per_s": self.steps / elapsed if elapsed > 0 else float("nan"),
            "policy_lag/median": lags[len(lags) // 2] if lags else float("nan"),
            "policy_lag/max": lags[-1] if lags else float("nan"),
            "rollouts": self.rollouts, "rollouts_without_stats": self.skipped,
            "dropped_stale": counters.get("dropped_stale", 0),
            "updates_rejected_non_finite": counters.get("updates_rejected_non_finite", 0), "time": time.time(),
        })
        self.out.write(row, step=update_step)
        self._reset()

    def close(self):
        self.out.close()


def main(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    file = load_learner_file(args.config, command_overrides(args, {"run.name": getattr(args, "run", None)}))
    learner = Learner(file, args.role)
    signal.signal(signal.SIGTERM, lambda *_: learner.stop.set())
    signal.signal(signal.SIGINT, lambda *_: learner.stop.set())
    learner.serve()
    return 0
