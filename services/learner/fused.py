"""The fused self-play trainer: env, shared rollout and both PPO learners in one process.

Same-era self-play (latest predator vs latest prey), the paper's setting (§3.1, §4). It is the
proof that the maths learns and the baseline every service-pipeline figure is compared with.

    pounce train-fused --config deploy/recipes/fused_cpu.toml [--num-envs N] [--resume]

One iteration = a `horizon`-step rollout of `num_envs` envs, then one PPO update per role, all
inside one jitted function. Progress is a live line on stderr; metrics are appended to
`<run_dir>/metrics.jsonl` (and TensorBoard events in `<run_dir>/tensorboard`); checkpoints go to
`<run_dir>/checkpoints/iter-NNNNNNNN.<role>.ckpt` (one file per role) every `checkpoint_every`
iterations, at the end, and on SIGINT / SIGTERM.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import signal
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from services.common import checkpoint
from services.common import config as config_lib
from services.common.config import EnvSection
from services.common.metrics_log import MetricsLog
from services.learner import estimator_training, ppo
from sim import observations
from sim.curriculum import Curriculum
from sim.networks import networks_for, policy_params
from sim.rollout import make_rollout, rollout_stats
from sim.scene import ROLES
from sim.stats import summarize, window_mean, window_sum
from sim.terrain.config import CurriculumConfig


@dataclasses.dataclass(frozen=True)
class TrainSection:
    num_envs: int = 4096
    horizon: int = 32
    """Rollout length in policy steps (Appendix A: 32)."""
    iterations: int = 1000
    seed: int = 0
    checkpoint_every: int = 50
    run_dir: str = "runs/fused"
    log_every: int = 1
    """Iterations between metric lines (each one syncs the device). A line sums the episode
    counts of every rollout since the last one and averages the other scalars over them."""
    tensorboard: bool = True
    """Also write the metric lines as TensorBoard events in <run_dir>/tensorboard."""
    update_roles_together: bool = False
    """Run both roles' PPO updates as one update vmapped over the role axis (their networks and
    batches have the same shapes), so that each SGD step launches one set of kernels for the two
    roles instead of two sets one after the other (issue 30, item 5). The maths is the same per
    role. Off: it does not pay. The update alone is 7% slower vmapped on this CPU and the same
    speed (0.998x) on an H100 at 4096 envs (RESULTS.md; benchmarks/role_updates.py)."""




@dataclasses.dataclass(frozen=True)
class FusedConfig:
    train: TrainSection = TrainSection()
    env: EnvSection = EnvSection()
    ppo: ppo.PPOConfig = ppo.PPOConfig()
    curriculum: CurriculumConfig = CurriculumConfig()
    estimator: estimator_training.EstimatorTrainConfig = estimator_training.EstimatorTrainConfig()
    """[estimator]: the vision variants' estimator training (ignored for privileged)."""

    def __post_init__(self):
        if self.train.num_envs < 1 or self.train.horizon < 1 or self.train.iterations < 0:
            raise ValueError("train.num_envs and train.horizon must be >= 1, iterations >= 0")
        if (self.train.num_envs * self.train.horizon) % self.ppo.minibatches:
            raise ValueError(
                f"num_envs * horizon = {self.train.num_envs * self.train.horizon} must split into "
                f"ppo.minibatches = {self.ppo.minibatches}"
            )
        if self.env.obs in observations.VISION_VARIANTS:
            self.estimator.training_envs(self.train.num_envs)  # raises when the envs do not split
        if self.train.update_roles_together and self.ppo.roles_differ:
            raise ValueError("train.update_roles_together runs both roles' updates as one, with one [ppo]: "
                             "it cannot take [ppo.predator] / [ppo.prey] values that differ")


class FusedTrainer:
    def __init__(self, cfg: FusedConfig):
        self.cfg = cfg
        t = cfg.train
        self.env = cfg.env.make(t.num_envs)
        self.networks = networks_for(self.env)
        self.vision = self.networks.vision is not None
        self.rollout = make_rollout(self.env, self.networks, t.horizon)
        self.run_dir = pathlib.Path(t.run_dir)
        self.checkpoint_dir = self.run_dir / "checkpoints"
        self.iteration_fn = jax.jit(self._iteration)
        self.window_sum_fn = jax.jit(window_sum)
        self.env_steps_per_iteration = t.num_envs * t.horizon
        self.curriculum = Curriculum(cfg.curriculum, self.env.terrain.num_levels, self.env.initial_level)

    def init_learners(self, key):
        k = dict(zip(ROLES, jax.random.split(key, len(ROLES))))
        return {role: ppo.init_learner(self.networks, self.cfg.ppo.for_role(role), k[role]) for role in ROLES}

    def init_estimator_optimizers(self, learners):
        """The estimator's own optimiser state per role ({} without vision)."""
        if not self.vision:
            return {}
        opt = estimator_training.optimizer(self.cfg.estimator)
        return {role: opt.init(learners[role].params["estimator"]) for role in ROLES}

    def _iteration(self, learners, estimator_opt, env_state, key):
        k_rollout, *k_update = jax.random.split(key, 1 + 2 * len(ROLES))
        params_by_role = {role: policy_params(learners[role].params) for role in ROLES}
        env_state, traj = self.rollout(params_by_role, env_state, k_rollout)
        metrics = rollout_stats(traj, self.env.terrain.num_levels)
        updated = self._ppo_updates(learners, traj, k_update[:len(ROLES)])
        new_learners, new_estimator_opt = {}, {}
        for i, role in enumerate(ROLES):
            learner, m = updated[role]
            if self.vision:
                batch = estimator_training.batch_of(self.networks, traj.roles[role], traj.vision[role],
                                                    traj.terminated, traj.truncated)
                learner, new_estimator_opt[role], em = estimator_training.train_learner(
                    learner, estimator_opt[role], batch, self.networks, self.cfg.estimator, k_update[len(ROLES) + i])
                m.update(em)
            new_learners[role] = learner
            metrics.update({f"{role}/{name}": value for name, value in m.items()})
        return new_learners, new_estimator_opt, env_state, metrics

    def _ppo_updates(self, learners, traj, keys) -> dict[str, tuple[ppo.LearnerState, dict]]:
        """Each role's (learner, metrics) after its PPO update on its side of the rollout."""
        def update(learner, role_traj, key, cfg):
            return ppo.update(learner, self.networks, role_traj, traj.terminated, traj.truncated, key, cfg,
                              on_policy=True)  # acted with these very params this iteration

        if not self.cfg.train.update_roles_together:
            return {role: update(learners[role], traj.roles[role], key, self.cfg.ppo.for_role(role))
                    for role, key in zip(ROLES, keys)}
        stack = lambda *xs: jnp.stack(xs)  # noqa: E731
        shared = self.cfg.ppo.for_role("predator")  # == the prey's: FusedConfig checks
        stacked = jax.vmap(lambda learner, role_traj, key: update(learner, role_traj, key, shared))(
            jax.tree_util.tree_map(stack, *(learners[role] for role in ROLES)),
            jax.tree_util.tree_map(stack, *(traj.roles[role] for role in ROLES)),
            jnp.stack(keys),
        )
        return {role: jax.tree_util.tree_map(lambda x, i=i: x[i], stacked) for i, role in enumerate(ROLES)}

    # --- checkpoints ---

    def save(self, learners, iteration: int, env_steps: int) -> dict[str, pathlib.Path]:
        """One file per role (what a role's learner service keeps too); the prey file is
        written last, so a complete pair is the one whose prey file exists."""
        paths = {}
        for role in ROLES:
            paths[role] = self.checkpoint_dir / f"iter-{iteration:08d}.{role}.ckpt"
            metadata = {
                "role": role,
                "iteration": iteration,
                "env_steps": env_steps,
                "config": config_lib.to_mapping(self.cfg),
                "sim_version": self.env.config.sim_version,
                "kind": "fused",
                "curriculum": self.curriculum.state_dict(),
            }
            checkpoint.save(paths[role], learners[role], metadata)
        return paths

    def restore(self, key, iteration: int | None = None):
        """The latest checkpoint pair (or that of `iteration`) -> (learners, prey metadata)."""
        target = self.init_learners(key)
        if iteration is None:
            last_prey = checkpoint.latest(self.checkpoint_dir, "iter-*.prey.ckpt")
            if last_prey is None:
                raise checkpoint.CheckpointError(f"--resume: no checkpoint in {self.checkpoint_dir}")
        else:
            last_prey = self.checkpoint_dir / f"iter-{iteration:08d}.prey.ckpt"
            if not last_prey.is_file():
                raise checkpoint.CheckpointError(f"no checkpoint pair of iteration {iteration} in {self.checkpoint_dir}")
        learners, metadata = {}, {}
        for role in ROLES:
            path = last_prey.with_name(last_prey.name.replace(".prey.", f".{role}."))
            learners[role], metadata[role], _ = checkpoint.load(path, target[role])
        if metadata["predator"]["iteration"] != metadata["prey"]["iteration"]:
            raise checkpoint.CheckpointError("predator and prey checkpoints are from different iterations")
        return learners, metadata["prey"]

    # --- the loop ---

    def train(self, resume: bool = False, progress: bool = True) -> dict[str, Any]:
        t = self.cfg.train
        key = jax.random.PRNGKey(t.seed)
        key, init_key = jax.random.split(key)
        start_iteration, env_steps = 0, 0
        if resume:
            learners, metadata = self.restore(init_key)
            start_iteration, env_steps = metadata["iteration"], metadata["env_steps"]
            if "curriculum" in metadata:
                self.curriculum.load_state_dict(metadata["curriculum"])
        else:
            learners = self.init_learners(init_key)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        # Each iteration's keys come from (seed, iteration), so a resumed run continues the
        # same random stream it would have had.
        env_state = self.env.reset(jax.random.fold_in(key, 10_000_000 + start_iteration),
                                   level_cap=self.curriculum.level)
        # (A resumed run restarts the estimator's Adam moments; its weights are in the checkpoint.)
        estimator_opt = self.init_estimator_optimizers(learners)

        stop = {"signal": None}
        previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

        def on_signal(signum, _frame):
            stop["signal"] = signum

        for s in previous:
            signal.signal(s, on_signal)
        last = {}
        progress_bar = _Progress(t.iterations, start_iteration, enabled=progress)
        curves = MetricsLog(self.run_dir / "metrics.jsonl", self.run_dir / "tensorboard" if t.tensorboard else None)
        try:
            iteration = start_iteration
            window_start, window_steps, window_iterations, window = time.perf_counter(), 0, 0, None
            while iteration < t.iterations and stop["signal"] is None:
                learners, estimator_opt, env_state, metrics = self.iteration_fn(
                    learners, estimator_opt, env_state, jax.random.fold_in(key, iteration))
                window = self.window_sum_fn(window, metrics)  # None (a new window) is an empty pytree
                iteration += 1
                window_iterations += 1
                env_steps += self.env_steps_per_iteration
                window_steps += self.env_steps_per_iteration
                if iteration % t.log_every == 0 or iteration == t.iterations:
                    totals = {k: float(np.asarray(v)) for k, v in jax.device_get(window).items()}
                    elapsed = time.perf_counter() - window_start
                    last = summarize(window_mean(totals, window_iterations))
                    if self.curriculum.observe(last):
                        env_state = self.env.set_level_cap(env_state, self.curriculum.level)
                    last.update(
                        iteration=iteration,
                        env_steps=env_steps,
                        env_steps_per_s=window_steps / elapsed,
                        time=time.time(),
                    )
                    last["curriculum/level"] = self.curriculum.level
                    last["curriculum/difficulty"] = float(self.env.terrain.difficulty_of(self.curriculum.level))
                    curves.write(last, step=iteration)
                    progress_bar.update(iteration, last)
                    window_start, window_steps, window_iterations, window = time.perf_counter(), 0, 0, None
                if iteration % t.checkpoint_every == 0:
                    self.save(learners, iteration, env_steps)
            self.save(learners, iteration, env_steps)
        finally:
            progress_bar.close()
            curves.close()
            for s, handler in previous.items():
                signal.signal(s, handler)
        return {"iteration": iteration, "env_steps": env_steps, "stopped_by_signal": stop["signal"], "last": last}


class _Progress:
    """The live progress line (rich)."""

    def __init__(self, total: int, start: int, enabled: bool):
        self.enabled = enabled
        if not enabled:
            return
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self.progress = Progress(
            TextColumn("iter"), MofNCompleteColumn(), BarColumn(), TimeRemainingColumn(),
            TextColumn("{task.fields[line]}"), transient=False,
        )
        self.task = self.progress.add_task("train", total=total, completed=start, line="compiling...")
        self.progress.start()

    def update(self, iteration: int, m: dict[str, float]):
        if not self.enabled:
            return
        line = (
            f"{m['env_steps_per_s']:9.0f} env-steps/s  fail {m['locomotion_failure_rate']:.2f}  "
            f"prey-win {m['prey_win_rate']:.2f}  v_pred {m['planar_speed/predator']:.2f}  "
            f"v_prey {m['planar_speed/prey']:.2f} m/s  level {m['curriculum/level']}"
        )
        self.progress.update(self.task, completed=iteration, line=line)

    def close(self):
        if self.enabled:
            self.progress.stop()


def main(args) -> int:
    overrides = config_lib.command_overrides(args, {
        "train.num_envs": args.num_envs,
        "train.iterations": args.iterations,
        "train.run_dir": args.run_dir,
        "train.seed": args.seed,
        "train.horizon": args.horizon,
        "train.checkpoint_every": args.checkpoint_every,
    })
    cfg = config_lib.load_toml(FusedConfig, args.config, overrides)
    trainer = FusedTrainer(cfg)
    result = trainer.train(resume=args.resume, progress=not args.no_progress)
    print(json.dumps({k: v for k, v in result.items() if k != "last"}))
    return 0
