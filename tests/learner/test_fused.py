"""Two fused iterations on CPU with a tiny batch write checkpoints and metrics; resume continues."""

import json
import subprocess
import sys

import pytest

from services.common.config import ConfigError, load_toml
from services.learner import fused
from sim import stats
from tests.league_db.conftest import ROOT


def test_two_iterations_write_checkpoints_and_metrics_then_resume(tmp_path):
    run_dir = tmp_path / "run"
    cfg = load_toml(fused.FusedConfig, None, {
        "train.num_envs": 4, "train.horizon": 8, "train.iterations": 2,
        "train.checkpoint_every": 1, "train.run_dir": str(run_dir), "train.log_every": 2,
    })
    trainer = fused.FusedTrainer(cfg)
    result = trainer.train(progress=False)
    assert result["iteration"] == 2 and result["env_steps"] == 2 * 4 * 8
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [2]  # one line for the two-iteration window
    assert rows[0]["cap/steps"] == 2 * 4 * 8  # every step of both rollouts is at the level cap here
    for key in ("locomotion_failure_rate", "prey_win_rate", "planar_speed/predator", "planar_speed/prey",
                "env_steps_per_s", "predator/loss/value", "prey/ppo/approx_kl"):
        assert key in rows[-1]
    for it in (1, 2):
        for role in ("predator", "prey"):
            assert (run_dir / "checkpoints" / f"iter-{it:08d}.{role}.ckpt").is_file()
            assert (run_dir / "checkpoints" / f"iter-{it:08d}.{role}.ckpt.sha256").is_file()

    # --resume picks up at iteration 2 and keeps counting.
    cfg3 = load_toml(fused.FusedConfig, None, {
        "train.num_envs": 4, "train.horizon": 8, "train.iterations": 3,
        "train.checkpoint_every": 1, "train.run_dir": str(run_dir),
    })
    trainer3 = fused.FusedTrainer(cfg3)
    learners, metadata = trainer3.restore(__import__("jax").random.PRNGKey(0))
    assert metadata["iteration"] == 2
    assert int(learners["predator"].update_step) == 2
    result = trainer3.train(resume=True, progress=False)
    assert result["iteration"] == 3 and result["env_steps"] == 3 * 4 * 8
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [2, 3]
    assert rows[1]["cap/steps"] == 4 * 8
    assert "reward/prey/regularization/torque" in rows[1] and "collided/predator" in rows[1]  # per-term means
    assert any(p.name.startswith("events.out.tfevents") for p in (run_dir / "tensorboard").iterdir())
    assert "prey/ppo/mean_past_1" in rows[1] and "predator/loss/bounds" in rows[1]  # the action-bounds terms
    # The scripts that play a checkpoint pair (cross-play, ...) are tested in test_pair_scripts.py.


def test_a_log_line_sums_counts_and_averages_the_rest_over_its_window():
    import jax.numpy as jnp

    def iteration(fell, timeout, cap_steps, shaping, loss):
        return {"episodes/pred_fell": jnp.float32(fell), "episodes/timeout": jnp.float32(timeout),
                "episodes/prey_fell": jnp.float32(0), "episodes/caught": jnp.float32(0),
                "episodes/safe_zone": jnp.float32(0),
                "cap/episodes/timeout": jnp.float32(timeout), "cap/steps": jnp.float32(cap_steps),
                "cap/reward/prey/shaping": jnp.float32(shaping), "prey/loss/value": jnp.float32(loss)}

    total = stats.window_sum(None, iteration(3, 0, 100, 0.2, 1.0))
    total = stats.window_sum(total, iteration(1, 60, 300, 0.6, 3.0))
    row = stats.summarize(stats.window_mean({k: float(v) for k, v in total.items()}, 2))
    assert row["episodes/pred_fell"] == 4 and row["episodes/timeout"] == 60 and row["episodes"] == 64
    assert row["cap/episodes/timeout"] == 60 and row["cap/steps"] == 400
    assert row["locomotion_failure_rate"] == 4 / 64  # not the mean of the rollouts' 1.0 and 1/61
    assert abs(row["cap/reward/prey/shaping"] - (0.2 * 100 + 0.6 * 300) / 400) < 1e-6
    assert abs(row["prey/loss/value"] - 2.0) < 1e-6


def test_config_errors_are_clear(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[train]\nnum_envz = 4\n")
    with pytest.raises(ConfigError, match="num_envz"):
        load_toml(fused.FusedConfig, bad)
    bad.write_text("[train]\nnum_envs = 'many'\n")
    with pytest.raises(ConfigError, match="train.num_envs: expected an integer"):
        load_toml(fused.FusedConfig, bad)
    with pytest.raises(ConfigError, match="minibatches"):
        load_toml(fused.FusedConfig, None, {"train.num_envs": 3, "train.horizon": 1})
    with pytest.raises(ConfigError, match="estimator minibatches"):
        load_toml(fused.FusedConfig, None, {"env.obs": "full_vision", "train.num_envs": 6})
    with pytest.raises(ConfigError, match="train_fraction"):
        load_toml(fused.FusedConfig, None, {"env.obs": "full_vision", "estimator.train_fraction": 2.0})


def test_fixed_length_tuples_load_and_round_trip(tmp_path):
    """A pair such as [env.constrained] entrance_width_m keeps its values, from a profile and
    through a checkpoint's config mapping (to_mapping -> JSON -> from_mapping)."""
    from services.common.config import from_mapping, to_mapping

    profile = tmp_path / "pair.toml"
    profile.write_text("[env]\nterrain = 'constrained'\n[env.constrained]\nentrance_width_m = [1.5, 0.9]\n")
    cfg = load_toml(fused.FusedConfig, profile)
    assert cfg.env.constrained.entrance_width_m == (1.5, 0.9)
    again = from_mapping(fused.FusedConfig, json.loads(json.dumps(to_mapping(cfg))))
    assert again == cfg
    profile.write_text("[env.constrained]\nentrance_width_m = [1.5]\n")
    with pytest.raises(ConfigError, match="entrance_width_m: expected 2 items"):
        load_toml(fused.FusedConfig, profile)
    profile.write_text("[env.constrained]\nentrance_width_m = [1.5, 'wide']\n")
    with pytest.raises(ConfigError, match=r"entrance_width_m\[1\]: expected a number"):
        load_toml(fused.FusedConfig, profile)


def test_cli_rejects_a_missing_config_without_a_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "services.cli", "train-fused", "--config", str(tmp_path / "nope.toml")],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    assert "does not exist" in proc.stderr and "Traceback" not in proc.stderr


def test_constrained_terrain_curriculum_promotes_logs_and_survives_resume(tmp_path):
    """Thresholds every rollout passes: the cap climbs one level per decision, the metrics
    carry the difficulty distribution, and a resumed run starts at the saved cap."""
    run_dir = tmp_path / "run"
    overrides = {
        "train.num_envs": 4, "train.horizon": 8, "train.iterations": 2, "train.checkpoint_every": 1,
        "train.run_dir": str(run_dir), "env.terrain": "constrained",
        "env.constrained.levels": 3, "env.constrained.layouts_per_level": 2, "env.constrained.spawn_pairs": 4,
        "curriculum.min_episodes": 1, "curriculum.min_locomotion_success": 0.0,
        "curriculum.min_prey_win_rate": 0.0, "curriculum.max_prey_win_rate": 1.0,
        "curriculum.min_speed_reward": -1e9,
        # Episodes must end inside 16 steps for the curriculum to see any: 5-step episodes.
        "env.episode_steps": 5,
    }
    cfg = load_toml(fused.FusedConfig, None, overrides)
    trainer = fused.FusedTrainer(cfg)
    trainer.train(progress=False)
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["curriculum/level"] for r in rows] == [1, 2]
    assert rows[0]["terrain/level_share/0"] == 1.0  # the first rollout ran at the start level
    assert abs(sum(rows[1][f"terrain/level_share/{i}"] for i in range(3)) - 1.0) < 1e-6
    resumed = fused.FusedTrainer(load_toml(fused.FusedConfig, None, {**overrides, "train.iterations": 3}))
    resumed.train(resume=True, progress=False)
    assert resumed.curriculum.level == 2


def test_a_full_vision_iteration_trains_the_estimator_beside_ppo(tmp_path):
    """One fused iteration of full vision (a small LiDAR): the estimator's losses are logged,
    its weights move, the actor took the ground-truth visibility (first updates)."""
    import jax
    import numpy as np

    cfg = load_toml(fused.FusedConfig, None, {
        "train.num_envs": 4, "train.horizon": 8, "train.iterations": 1, "train.run_dir": str(tmp_path / "run"),
        "env.obs": "full_vision", "env.lidar.beams": 4, "env.lidar.azimuths": 24, "estimator.minibatches": 2,
    })
    trainer = fused.FusedTrainer(cfg)
    before = trainer.init_learners(jax.random.split(jax.random.PRNGKey(cfg.train.seed))[1])
    trainer.train(progress=False)
    row = json.loads((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()[-1])
    for key in ("estimator/loss", "estimator/visibility_accuracy", "estimator/position_mse"):
        assert np.isfinite(row[f"prey/{key}"]), key
    after, _ = trainer.restore(jax.random.PRNGKey(0))
    moved = jax.tree_util.tree_map(lambda a, b: float(np.abs(np.asarray(a) - np.asarray(b)).max()),
                                   before["prey"].params["estimator"], after["prey"].params["estimator"])
    assert max(jax.tree_util.tree_leaves(moved)) > 0
    assert float(after["prey"].params["estimator_truth"]) == 1.0


@pytest.mark.parametrize("name", sorted(p.stem for p in (ROOT / "deploy" / "recipes").glob("fused_*.toml")))
def test_every_shipped_fused_profile_loads(name):
    cfg = load_toml(fused.FusedConfig, ROOT / "deploy" / "recipes" / f"{name}.toml")
    assert cfg.train.num_envs >= 1


def test_both_roles_in_one_vmapped_update_match_two_sequential_updates():
    """train.update_roles_together changes how the two PPO updates are launched, not the maths:
    from the same learners, batch and keys, both give the same params and metrics per role. The
    batch is random numbers of the rollout's shapes (traced, not compiled: no MJX compile)."""
    import dataclasses

    import jax
    import jax.numpy as jnp
    import numpy as np

    from sim.scene import ROLES

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import role_updates

    cfg = load_toml(fused.FusedConfig, None, {"train.num_envs": 8, "train.horizon": 4})
    trainer = fused.FusedTrainer(cfg)
    learners = trainer.init_learners(jax.random.PRNGKey(0))
    # Make the roles differ, as they do after any training, so that a swapped role would show.
    learners["prey"] = learners["prey"].replace(
        params={**learners["prey"].params, "actor": jax.tree_util.tree_map(lambda x: x * 1.5,
                                                                            learners["prey"].params["actor"])})
    traj = role_updates.random_trajectory(trainer, learners, seed=0, done_rate=0.2, terminated_share=0.5)
    keys = list(jax.random.split(jax.random.PRNGKey(3), len(ROLES)))

    def updates(roles_together: bool):
        t = fused.FusedTrainer.__new__(fused.FusedTrainer)
        t.__dict__.update(trainer.__dict__)
        t.cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, update_roles_together=roles_together))
        return jax.jit(t._ppo_updates)(learners, traj, keys)

    together, apart = updates(True), updates(False)
    for role in ROLES:
        (l1, m1), (l2, m2) = together[role], apart[role]
        assert int(l1.update_step) == int(l2.update_step) == 1
        for a, b in zip(jax.tree_util.tree_leaves(l1.params), jax.tree_util.tree_leaves(l2.params)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)
        assert m1.keys() == m2.keys()
        for name in m1:
            np.testing.assert_allclose(float(m1[name]), float(m2[name]), rtol=1e-4, atol=1e-6, err_msg=name)
    # The update did move each role, and differently: the comparison above is not of untouched params.
    moved = [float(sum(jnp.abs(a - b).sum() for a, b in zip(jax.tree_util.tree_leaves(together[r][0].params["actor"]),
                                                             jax.tree_util.tree_leaves(learners[r].params["actor"]))))
             for r in ROLES]
    assert all(m > 0 for m in moved) and moved[0] != moved[1]


def test_capped_advantage_heads_run_in_the_role_updates_and_log_each_heads_scale():
    """ppo.advantage_std_caps reaches both roles' PPO updates from a config's --set (set k's arm),
    changes them where a head is louder than its cap, and each head's advantage std is logged."""
    import jax
    import numpy as np

    from services.common.config import parse_set
    from sim.scene import ROLES

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import role_updates

    def run(*overrides):
        cfg = load_toml(fused.FusedConfig, None, {"train.num_envs": 8, "train.horizon": 4, **parse_set(overrides)})
        trainer = fused.FusedTrainer(cfg)
        learners = trainer.init_learners(jax.random.PRNGKey(0))
        traj = role_updates.random_trajectory(trainer, learners, seed=0, done_rate=0.2, terminated_share=0.5)
        return cfg, jax.jit(trainer._ppo_updates)(learners, traj, list(jax.random.split(jax.random.PRNGKey(3), 2)))

    _, summed = run()
    cfg, capped = run("ppo.advantage_std_caps=[0.01,inf]")
    assert cfg.ppo.advantage_std_caps == (0.01, float("inf"))
    for role in ROLES:
        metrics = capped[role][1]
        assert float(metrics["ppo/advantage_std/sparse"]) > 0.01 * float(metrics["ppo/advantage_std/shaping"])
        moved = [np.abs(np.asarray(a) - np.asarray(b)).max() for a, b in
                 zip(jax.tree_util.tree_leaves(summed[role][0].params["actor"]),
                     jax.tree_util.tree_leaves(capped[role][0].params["actor"]))]
        assert max(moved) > 1e-6 and all(np.isfinite(m) for m in moved)


def test_the_adaptive_learning_rate_runs_in_the_role_updates_each_role_its_own():
    """ppo.learning_rate_schedule=adaptive from a config's --set reaches both roles' vmapped
    updates; each role's rate moves on its own KL and is logged as `ppo/learning_rate`."""
    import jax

    from services.common.config import parse_set
    from sim.scene import ROLES

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import role_updates

    cfg = load_toml(fused.FusedConfig, None, {"train.num_envs": 8, "train.horizon": 4, **parse_set(
        ["ppo.learning_rate_schedule=adaptive", "ppo.learning_rate=1e-5"])})
    assert cfg.ppo.learning_rate_schedule == "adaptive"
    trainer = fused.FusedTrainer(cfg)
    learners = trainer.init_learners(jax.random.PRNGKey(0))
    traj = role_updates.random_trajectory(trainer, learners, seed=0, done_rate=0.2, terminated_share=0.5)
    updated = jax.jit(trainer._ppo_updates)(learners, traj, list(jax.random.split(jax.random.PRNGKey(3), 2)))
    rates = [float(updated[role][0].learning_rate) for role in ROLES]
    assert all(r > 1e-5 for r in rates) and rates[0] != rates[1]  # tiny steps: each climbed on its own KL
    assert all(float(updated[role][1]["ppo/learning_rate"]) > 1e-5 for role in ROLES)
