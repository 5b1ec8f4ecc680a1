"""The evaluator service: keeps filling the predator x prey matrix, rates the league, matchmakes.

    pounce service evaluator --config deploy/profiles/local.toml

Each round: list the league's checkpoints -> choose `cells_per_round` cells (schedule.py: new
checkpoints first against a spread of the other role, then the cells that shrink rating
uncertainty most) -> play `episodes_per_cell` episodes of every cell to their end in one batch
(sim.rollout.make_match_runner: one compiled shape, fixed recorded seeds, deterministic or
sampled actions) -> write `evaluation` results (result ids from the round and the cell, so a
retry never double-counts) -> Bradley-Terry ratings with standard errors, online Elo and the
Nash equilibrium of the matrix -> a ratings snapshot in league_db.

Beside the loop, a matchmaking queryable per learning role (`pounce/@v1/<run>/match/<role>`)
answers the actor pool with an opponent drawn from the profile's mix of same-era, PFSP and Nash
(matchmaking.py), from a view of the league refreshed every `matchmaking.refresh_s`.

A restart picks up where it left off: the matrix lives in league_db and the round counter and
Elo ratings in `<state_dir>/state.json` (written atomically after every round).
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import json
import logging
import os
import pathlib
import signal
import threading
import time
from typing import Any

import numpy as np

from services.common import codec, keys
from services.common.config import EnvSection, RunSection, command_overrides, load_sections
from services.common.files import write_atomic
from services.common.metrics_log import MetricsLog
from services.common.progress import progress
from services.common.zenoh_session import ZenohConfig
from services.evaluator import matchmaking as mm
from services.evaluator import ratings as rt
from services.evaluator.schedule import CELL_CHOICES, choose_cells
from sim import outcome as outcomes

log = logging.getLogger("pounce.evaluator")
ROLES = ("predator", "prey")
ELO_START = 1000.0


@dataclasses.dataclass(frozen=True)
class EvaluatorConfig:
    cells_per_round: int = 16
    """Matrix cells played per round (one batch of cells_per_round x episodes_per_cell envs)."""
    episodes_per_cell: int = 16
    max_episodes_per_cell: int = 0
    """A cell with this many episodes is full (0: never): once every cell is full the evaluator
    waits for new checkpoints instead of replaying full cells, leaving the card to the actors."""
    deterministic: bool = False
    """Mean actions (true) or actions sampled from the policies, as they train and as
    benchmarks/checkpoint_outcomes.py plays them (false; the seeds are recorded). With the action
    std capped at 1.2 and actions clipped, the mean action is not how a policy plays: the first
    league's predator checkpoint 500 caught 5 of 64 prey with mean actions, while its sampled
    training episodes ended in a catch 62% of the time (RESULTS.md, issue 26, 2026-12-22)."""
    spread: int = 4
    """How many of the other role's checkpoints a new checkpoint plays first."""
    cell_choice: str = "uncertainty"
    """uncertainty: the cells whose games shrink rating variance most; fewest_games."""
    seed: int = 0
    elo_k: float = 16.0
    steps_per_check: int = 10
    """Env steps between the checks of whether every lane's episode has ended."""
    idle_s: float = 2.0
    """Wait between looks at the league while there is nothing to play."""
    state_dir: str = "runs/{run}/evaluator"
    params_cache: int = 64
    """Checkpoints' policy params kept in memory (keyed by blob sha256)."""
    max_rounds: int = 0
    """Stop after this many rounds (0: run until stopped)."""
    record: bool = True
    """Keep the first lane's states for recordings (false: no recordings, not even on demand)."""
    record_every: int = 10
    """Record one match (the first episode of the round's first cell) every this many rounds
    (0: only on demand: create the file <state_dir>/record-next)."""
    recordings_dir: str = "runs/{run}/recordings"
    metrics_path: str = "runs/{run}/evaluator/metrics.jsonl"
    """One line per round: its summary, the league's Nash value, and each role's latest and
    best-rated checkpoint with rating +- SE, Elo and Nash weight (the rating curves)."""
    tensorboard_dir: str | None = "runs/{run}/tensorboard/evaluator"

    def __post_init__(self):
        if self.cells_per_round < 1 or self.episodes_per_cell < 1:
            raise ValueError("evaluator.cells_per_round and evaluator.episodes_per_cell must be >= 1")
        if self.max_episodes_per_cell < 0:
            raise ValueError("evaluator.max_episodes_per_cell must be >= 0 (0: no cap)")
        if self.cell_choice not in CELL_CHOICES:
            raise ValueError(f"evaluator.cell_choice must be one of {CELL_CHOICES}, got {self.cell_choice!r}")
        if self.spread < 1 or self.steps_per_check < 1:
            raise ValueError("evaluator.spread and evaluator.steps_per_check must be >= 1")


@dataclasses.dataclass(frozen=True)
class EvaluatorFile:
    run: RunSection = RunSection()
    zenoh: ZenohConfig = ZenohConfig()
    env: EnvSection = EnvSection()
    evaluator: EvaluatorConfig = EvaluatorConfig()
    matchmaking: mm.MatchmakingConfig = mm.MatchmakingConfig()


def load_evaluator_file(path, overrides=None) -> EvaluatorFile:
    return load_sections(EvaluatorFile, path, overrides)


class Evaluator:
    def __init__(self, file: EvaluatorFile):
        import jax

        from sim.networks import networks_for, policy_params
        from sim.rollout import make_match_runner

        self.jax, self.file, self.cfg = jax, file, file.evaluator
        self.run = file.run.name
        self.groups = self.cfg.cells_per_round
        self.env = file.env.make(self.groups * self.cfg.episodes_per_cell)
        self.networks = networks_for(self.env)  # the estimator too, for vision checkpoints
        self.template = policy_params(self.networks.init(jax.random.PRNGKey(0)))
        # Whole episodes from step 0: a match is judged on its full 20 s.
        self.reset = jax.jit(functools.partial(self.env.reset, random_start=False))
        self._make_runner = lambda: jax.jit(make_match_runner(
            self.env, self.networks, self.groups, self.cfg.deterministic, self.cfg.steps_per_check,
            record_lanes=1 if self.cfg.record else 0))
        self.recordings = pathlib.Path(self.cfg.recordings_dir.format(run=self.run))
        self.runner = None
        self.compile_s = None
        self.cache = None  # a checkpoint.PolicyCache, once connected
        self.state_path = pathlib.Path(self.cfg.state_dir.format(run=self.run)) / "state.json"
        self.round, self.elo = self._load_state()
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.view: dict[str, Any] = {"checkpoints": {r: [] for r in ROLES}, "cells": [], "nash": {}}
        self.rng = np.random.default_rng(self.cfg.seed)
        self.bad_checkpoints: set[str] = set()
        self.counters = collections.Counter()
        self.matrix_full = False  # the last look at the league found every cell full
        self.last_round: dict[str, Any] = {}
        self.curves: MetricsLog | None = None  # opened with the first round's line

    # --- persistence ---

    def _load_state(self) -> tuple[int, dict[str, float]]:
        if not self.state_path.is_file():
            return 0, {}
        try:
            state = json.loads(self.state_path.read_text())
            return int(state["round"]), {k: float(v) for k, v in state["elo"].items()}
        except (ValueError, KeyError, TypeError) as err:
            raise RuntimeError(f"{self.state_path} is unreadable ({err}); move it away to start over") from err

    def _save_state(self):
        write_atomic(self.state_path, json.dumps({"round": self.round, "elo": self.elo}, sort_keys=True).encode())

    def compile(self):
        """Ahead of time: one batch shape for every round, and the first round's timing is the
        round's, not the compiler's. `serve` calls it after its status queryable is up."""
        jax = self.jax
        t0 = time.monotonic()
        key = jax.random.PRNGKey(0)
        stacked = jax.tree_util.tree_map(lambda x: np.stack([np.asarray(x)] * self.groups), self.template)
        self.runner = self._make_runner().lower({r: stacked for r in ROLES}, jax.eval_shape(self.reset, key),
                                                key).compile()
        self.reset(key)  # compiles reset too
        self.compile_s = time.monotonic() - t0
        progress(log, "evaluator compiled for %d envs in %.1f s; waiting for checkpoints of both roles",
                 self.env.num_envs, self.compile_s)

    def connect(self, league):
        """Attaches the league_db client the rounds read and write through."""
        from services.common.checkpoint import PolicyCache

        self.cache = PolicyCache(self.template, self.cfg.params_cache)

    # --- one round ---

    def play_round(self, league) -> dict[str, Any] | None:
        """Plays one round; -> a summary, or None when the league has nothing to play yet."""
        jax = self.jax
        checkpoints = league.checkpoints()
        by_role = {r: [c for c in checkpoints if c["role"] == r and c["id"] not in self.bad_checkpoints]
                   for r in ROLES}
        if not by_role["predator"] or not by_role["prey"]:
            return None
        predators = [c["id"] for c in by_role["predator"]]
        preys = [c["id"] for c in by_role["prey"]]
        matrix = league.matrix(source="evaluation")
        wins, decided, episodes = rt.matrix_counts(predators, preys, matrix["cells"])
        bt = rt.bradley_terry(wins, decided) if decided.sum() else None
        cells = choose_cells(episodes, self.groups, self.cfg.episodes_per_cell, self.cfg.spread, bt,
                             self.cfg.cell_choice, self.cfg.max_episodes_per_cell)
        if not cells:
            if not self.matrix_full:  # said once per full matrix, not every idle_s
                progress(log, "every cell of the %d x %d matrix has %d episodes; waiting for new checkpoints",
                         len(predators), len(preys), self.cfg.max_episodes_per_cell)
            self.matrix_full = True
            self.counters["idle_full_matrix"] += 1
            return None
        self.matrix_full = False
        if self.runner is None:
            self.compile()
        try:
            params = self._stack_params(league, cells, by_role)
        except _BadCheckpoint as err:
            log.error("skipping checkpoint %s: %s", err.checkpoint_id, err)
            self.bad_checkpoints.add(err.checkpoint_id)
            self.counters["bad_checkpoints"] += 1
            return self.play_round(league)

        t0 = time.monotonic()
        seeds = [self.cfg.seed, self.round]
        key = jax.random.fold_in(jax.random.PRNGKey(self.cfg.seed), self.round)
        reset_key, run_key = jax.random.split(key)
        start = self.reset(reset_key)
        _, res = self.runner(params, start, run_key)
        res = jax.device_get(res)
        seconds = time.monotonic() - t0

        results = self._results(cells, predators, preys, res, seeds)
        if self._record_this_round():
            lane0 = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), jax.device_get(start.info["layout"]))
            results[0]["recording"] = str(self._record(results[0], res, seeds, lane0))
        league.report_results(results)
        self._ensure_elo(by_role)
        for r in results:  # the local copy of the matrix, for this round's ratings
            i, j = predators.index(r["predator_ckpt"]), preys.index(r["prey_ckpt"])
            wins[i, j] += outcomes.predator_wins(r)
            decided[i, j] += outcomes.decided(r)
            episodes[i, j] += r["episodes"]
            self._update_elo(r)
        bt = rt.bradley_terry(wins, decided)
        nash = rt.nash(rt.payoff_matrix(wins, decided, bt))
        league.write_ratings(
            [{"checkpoint_id": c, "rating": float(bt.predator[i]), "rating_se": float(bt.predator_se[i]),
              "elo": self.elo[c], "nash_weight": float(nash.predator[i])} for i, c in enumerate(predators)]
            + [{"checkpoint_id": c, "rating": float(bt.prey[j]), "rating_se": float(bt.prey_se[j]),
                "elo": self.elo[c], "nash_weight": float(nash.prey[j])} for j, c in enumerate(preys)]
        )
        with self.lock:
            self.view["nash"] = {"predator": dict(zip(predators, map(float, nash.predator))),
                                 "prey": dict(zip(preys, map(float, nash.prey)))}
        self.round += 1
        self._save_state()
        steps = int(np.max(res.length)) * self.env.num_envs
        summary = {"round": self.round, "cells": len(cells), "episodes": len(cells) * self.cfg.episodes_per_cell,
                   "seconds": seconds, "env_steps_per_s": steps / seconds, "nash_value": nash.value,
                   "mean_episode_steps": float(np.mean(res.length))}
        self._log_round(summary, {"predator": predators, "prey": preys}, bt, nash)
        self.counters["rounds"] += 1
        self.counters["episodes"] += summary["episodes"]
        self.counters["results_written"] += len(results)
        self.last_round = summary
        line = ("round %d: %d cells x %d episodes in %.1f s (%.0f env-steps/s, mean episode %.0f steps), "
                "Nash value %.3f over %d x %d checkpoints", self.round, len(cells), self.cfg.episodes_per_cell,
                seconds, summary["env_steps_per_s"], summary["mean_episode_steps"], nash.value, len(predators),
                len(preys))
        if self.counters["rounds"] <= 3:  # the first rounds are milestones: standings exist from the first
            progress(log, *line)
        else:
            log.info(*line)
        return summary

    def _log_round(self, summary, ids, bt, nash):
        """The round's line in the evaluator's curves: its summary and, per role, the latest
        checkpoint (checkpoints come oldest first) and the best-rated one."""
        row = dict(summary, time=time.time())
        for role in ROLES:
            rating, se, weight = getattr(bt, role), getattr(bt, f"{role}_se"), getattr(nash, role)
            row[f"checkpoints/{role}"] = len(ids[role])
            for which, i in (("latest", len(ids[role]) - 1), ("best", int(np.argmax(rating)))):
                c = ids[role][i]
                row.update({f"{which}/{role}/checkpoint": c, f"{which}/{role}/rating": float(rating[i]),
                            f"{which}/{role}/rating_se": float(se[i]), f"{which}/{role}/elo": self.elo[c],
                            f"{which}/{role}/nash_weight": float(weight[i])})
        if self.curves is None:
            self.curves = MetricsLog(self.cfg.metrics_path.format(run=self.run),
                                     self.cfg.tensorboard_dir.format(run=self.run) if self.cfg.tensorboard_dir else None)
        self.curves.write(row, step=self.round)

    def _stack_params(self, league, cells, by_role):
        """Params with a leading [groups] axis; unused groups repeat the first cell."""
        from services.common.checkpoint import CheckpointError
        from services.common.league_client import LeagueError

        padded = list(cells) + [cells[0]] * (self.groups - len(cells))
        per_role = {}
        for role, column in (("predator", 0), ("prey", 1)):
            leaves = []
            for cell in padded:
                ckpt = by_role[role][cell[column]]
                try:
                    leaves.append(self.cache.get(league, ckpt["id"], ckpt["blob_sha256"]))
                except (CheckpointError, LeagueError) as err:
                    raise _BadCheckpoint(ckpt["id"], str(err)) from err
            per_role[role] = self.jax.tree_util.tree_map(lambda *x: np.stack(x), *leaves)
        return per_role

    def _results(self, cells, predators, preys, res, seeds):
        E = self.cfg.episodes_per_cell
        out = []
        for g, (i, j) in enumerate(cells):
            lanes = slice(g * E, (g + 1) * E)
            outcome, length, finished = res.outcome[lanes], res.length[lanes], res.finished[lanes]
            counts = outcomes.count(outcome, finished)
            caught = finished & (outcome == outcomes.Outcome.CAUGHT)
            out.append({
                "result_id": f"eval:{self.run}:r{self.round}:{predators[i]}:{preys[j]}",
                "predator_ckpt": predators[i], "prey_ckpt": preys[j], **counts, "episodes": sum(counts.values()),
                "mean_time_to_capture": float(np.mean(length[caught]) * self.env.ctrl_dt_s) if caught.any() else None,
                "source": "evaluation", "seeds": [*seeds, g], "sim_version": self.env.config.sim_version,
            })
        return out

    def _ensure_elo(self, by_role):
        for role in ROLES:  # oldest first, so a parent is rated before its child
            for c in by_role[role]:
                if c["id"] not in self.elo:  # a new checkpoint starts from its parent's rating
                    self.elo[c["id"]] = self.elo.get(c.get("parent_id") or "", ELO_START)

    def _record_this_round(self) -> bool:
        if not self.cfg.record:
            return False
        flag = self.state_path.parent / "record-next"
        if flag.exists():
            flag.unlink(missing_ok=True)
            return True
        return bool(self.cfg.record_every) and self.round % self.cfg.record_every == 0

    def _record(self, result, res, seeds, layout) -> pathlib.Path:
        """The round's first lane (first episode of its first cell) as an MCAP file, with
        that lane's terrain layout (what a replay draws)."""
        from services.common import recording

        length = int(res.length[0])
        outcome = outcomes.NAMES.get(int(res.outcome[0]), "none")
        name = f"r{self.round:06d}-{result['predator_ckpt']}-vs-{result['prey_ckpt']}".replace(":", "_")
        path = recording.write_match(
            self.recordings / f"{name}.mcap", self.env.mj_model, res.qpos[:length, 0], res.scalars[:length, 0],
            self.env.ctrl_dt_s,
            {"run": self.run, "result_id": result["result_id"], "predator_ckpt": result["predator_ckpt"],
             "prey_ckpt": result["prey_ckpt"], "seeds": [*seeds, 0, 0], "sim_version": result["sim_version"],
             "outcome": outcome, "episode_steps": length, "deterministic": self.cfg.deterministic,
             "terrain": self.file.env.terrain, "obs": self.file.env.obs,
             "terrain_layout": recording.layout_json(layout)},
        )
        self.counters["recordings"] += 1
        return path

    def _update_elo(self, result):
        pred, prey = self.elo[result["predator_ckpt"]], self.elo[result["prey_ckpt"]]
        for won, n in ((1.0, outcomes.predator_wins(result)), (0.0, outcomes.prey_wins(result))):
            for _ in range(n):
                pred, prey = rt.elo_update(pred, prey, won, self.cfg.elo_k)
        self.elo[result["predator_ckpt"]], self.elo[result["prey_ckpt"]] = pred, prey

    # --- matchmaking ---

    def refresh_view(self, league):
        checkpoints = league.checkpoints()
        cells = league.matrix()["cells"]  # training and evaluation results
        with self.lock:
            self.view["checkpoints"] = {r: [c for c in checkpoints if c["role"] == r] for r in ROLES}
            self.view["cells"] = cells

    def assignment(self, role: str) -> dict[str, Any]:
        other = "prey" if role == "predator" else "predator"
        with self.lock:
            own = [c["id"] for c in self.view["checkpoints"][role]]
            theirs = {c["id"]: c for c in self.view["checkpoints"][other] if c["id"] not in self.bad_checkpoints}
            cells, nash = self.view["cells"], self.view["nash"].get(other)
        dist = mm.opponent_distribution(role, own, list(theirs), cells, nash, self.file.matchmaking)
        with self.lock:  # queries arrive on several Zenoh threads; a numpy Generator is not thread-safe
            pick = dict(mm.sample(dist, self.rng))
        if pick["opponent"] != mm.LATEST:
            pick["sha256"] = theirs[pick["opponent"]]["blob_sha256"]
        pick["role"] = role
        return pick

    def on_match_query(self, role: str, query):
        try:
            if query.payload is not None:
                codec.decode(query.payload.to_bytes(), max_bytes=4096)  # optional {actor_id}; must be valid
            pick = self.assignment(role)
            self.counters[f"match/{role}/{pick['kind']}"] += 1
            query.reply(keys.match(self.run, role), codec.ok(pick))
        except codec.BadMessage as err:
            self.counters[f"rejected/{err.kind}"] += 1
            query.reply_err(codec.error(str(err), err.kind))
        except Exception as err:  # a query must never take the evaluator down
            log.exception("match query failed")
            self.counters["rejected/internal"] += 1
            query.reply_err(codec.error(f"match failed: {err}", "internal"))

    def status(self):
        return {"service": "evaluator", "round": self.round, "compiled": self.runner is not None,
                "counters": dict(self.counters),
                "last_round": self.last_round, "bad_checkpoints": sorted(self.bad_checkpoints)}

    # --- the loop ---

    def serve(self):
        from services.common.league_client import LeagueClient, LeagueError, LeagueUnavailable
        from services.common.plumbing import declare_status
        from services.common.zenoh_session import open_session

        instance = str(os.getpid())
        with open_session(self.file.zenoh) as session:
            league = LeagueClient(session, self.run, timeout_s=30.0)
            self.connect(league)
            match_queryables = [session.declare_queryable(keys.match(self.run, role),
                                                          lambda q, role=role: self.on_match_query(role, q))
                                for role in ROLES]
            status = declare_status(session, keys.status(self.run, "evaluator", instance), self.status)
            token = session.liveliness().declare_token(keys.alive(self.run, "evaluator", instance))
            refresher = threading.Thread(target=self._refresh_loop, args=(league,), daemon=True)
            refresher.start()
            progress(log, "evaluator serving run %s from round %d (%d envs per round); compiling the match runner",
                     self.run, self.round, self.env.num_envs)
            self.compile()
            try:
                while not self.stop.is_set():
                    if self.cfg.max_rounds and self.counters["rounds"] >= self.cfg.max_rounds:
                        break
                    try:
                        summary = self.play_round(league)
                    except (LeagueError, LeagueUnavailable) as err:
                        log.warning("league_db request failed (retrying): %s", err)
                        self.counters["league_errors"] += 1
                        summary = None
                    if summary is None:
                        self.stop.wait(self.cfg.idle_s)
            finally:
                self.stop.set()
                refresher.join(timeout=10)
                if self.curves is not None:
                    self.curves.close()
                for entity in (token, status, *match_queryables):
                    entity.undeclare()
        log.info("evaluator stopped: %s", json.dumps(self.status()))

    def _refresh_loop(self, league):
        from services.common.league_client import LeagueError, LeagueUnavailable

        while not self.stop.is_set():
            try:
                self.refresh_view(league)
            except (LeagueError, LeagueUnavailable) as err:
                log.warning("matchmaking refresh failed: %s", err)
            self.stop.wait(self.file.matchmaking.refresh_s)


class _BadCheckpoint(RuntimeError):
    def __init__(self, checkpoint_id: str, message: str):
        super().__init__(message)
        self.checkpoint_id = checkpoint_id


def main(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    file = load_evaluator_file(args.config, command_overrides(args, {
        "run.name": getattr(args, "run", None), "evaluator.max_rounds": getattr(args, "rounds", None)}))
    evaluator = Evaluator(file)
    signal.signal(signal.SIGTERM, lambda *_: evaluator.stop.set())
    signal.signal(signal.SIGINT, lambda *_: evaluator.stop.set())
    evaluator.serve()
    return 0
