"""The game's open parameters (issue 26): actuators, collision termination, random episode
starts, spawn distance range, validation and the game's name in sim_version."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from services.common import config as config_lib
from sim import Outcome, make_env, observations
from sim.actuators import JointDrive
from sim.env import EnvConfig
from sim.game_config import ActuatorConfig, PredatorRewardWeights, PreyRewardWeights, RewardConfig
from sim.scene import NUM_JOINTS, mjcf_joint_drives

from .conftest import spawn_state, with_qvel, zero_actions

LOW, HIGH = np.full(NUM_JOINTS, -10.0), np.full(NUM_JOINTS, 10.0)


def test_default_drive_is_the_mjcf_servo():
    drive = JointDrive(ActuatorConfig(), LOW, HIGH)
    mjcf = mjcf_joint_drives()
    np.testing.assert_allclose(drive.kp, 50.0)
    np.testing.assert_allclose(drive.kd, 0.5)
    np.testing.assert_allclose(drive.torque_limit, mjcf.torque_limit)
    q, qd = jnp.zeros(12), jnp.full(12, 2.0)
    target = jnp.full(12, 0.1)
    # 50 * 0.1 - 0.5 * 2 = 4 Nm, inside every limit.
    np.testing.assert_allclose(drive.torque(target, q, qd), 4.0, rtol=1e-6)
    # Far from the target: clipped at 23.7 (abduction, hip) and 45.43 (knee).
    np.testing.assert_allclose(drive.torque(jnp.full(12, 5.0), q, jnp.zeros(12)), mjcf.torque_limit, rtol=1e-6)


def test_dc_motor_line_matches_isaaclab():
    # IsaacLab's Go2: 23.5 Nm, 30 rad/s. At +15 rad/s a joint can push forward with at most
    # 23.5 * (1 - 0.5) = 11.75 Nm and brake with up to 23.5 (the line's -35.25 clipped).
    cfg = ActuatorConfig(kp=25.0, kd=0.5, torque_limit_nm=(23.5, 23.5, 23.5), velocity_limit_rad_s=30.0)
    drive = JointDrive(cfg, LOW, HIGH)
    q, qd = jnp.zeros(12), jnp.full(12, 15.0)
    np.testing.assert_allclose(drive.torque(jnp.full(12, 5.0), q, qd), 11.75, rtol=1e-6)
    np.testing.assert_allclose(drive.torque(jnp.full(12, -5.0), q, qd), -23.5, rtol=1e-6)
    # Past the velocity limit no forward torque is left at all.
    np.testing.assert_allclose(drive.torque(jnp.full(12, 5.0), q, jnp.full(12, 31.0)), 0.0, atol=1e-6)


def test_action_scale_and_clip():
    drive = JointDrive(ActuatorConfig(action_scale_rad=0.5, action_clip=0.5), LOW, HIGH)
    a = drive.clip_action(jnp.full(12, 3.0))
    np.testing.assert_allclose(a, 0.5)
    default = np.asarray(drive.target(jnp.zeros(12)))
    np.testing.assert_allclose(np.asarray(drive.target(a)) - default, 0.25, rtol=1e-6)


@pytest.mark.parametrize("bad", [
    dict(kp=-1.0), dict(torque_limit_nm=(1.0, 0.0, 1.0)), dict(saturation_torque_nm=20.0),
    dict(action_clip=0.0),
])
def test_bad_actuator_settings_are_rejected(bad):
    with pytest.raises(ValueError, match="actuators"):
        ActuatorConfig(**bad)


def test_profile_sections_validate_with_dotted_paths(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text(
        "[env]\nrandom_episode_start = true\nspawn_max_separation_m = 4.0\ncollision_termination = true\n"
        "[env.arena]\nhalf_size_m = 7.5\n[env.actuators]\nkp = 25.0\nvelocity_limit_rad_s = 30.0\n"
        "[env.reward.prey]\ninstinct_lambda_s_per_m = 0.5\nsurvival = 100.0\n")
    cfg = config_lib.load_toml(_EnvFile, good).env.env_config()
    assert cfg.arena.half_size_m == 7.5 and cfg.actuators.kp == 25.0
    assert cfg.reward.prey.survival == 100.0 and cfg.reward.predator.instinct_lambda_s_per_m == 1.0
    bad = tmp_path / "bad.toml"
    bad.write_text("[env.reward.prey]\ncatch = 1.0\n")  # a predator-only term
    with pytest.raises(config_lib.ConfigError, match=r"env\.reward\.prey.*catch"):
        config_lib.load_toml(_EnvFile, bad)
    bad.write_text("[env.actuators]\nkp = -3.0\n")
    with pytest.raises(config_lib.ConfigError, match=r"env\.actuators.*kp"):
        config_lib.load_toml(_EnvFile, bad)
    with pytest.raises(ValueError, match="spawn_max_separation_m"):
        EnvConfig(spawn_max_separation_m=1.0)


@dataclasses.dataclass(frozen=True)
class _EnvFile:
    env: config_lib.EnvSection = config_lib.EnvSection()


def test_sim_version_names_the_game():
    base = EnvConfig()
    assert base.sim_version == EnvConfig().sim_version
    assert base.sim_version.startswith("pounce-sim-")
    changed = EnvConfig(reward=RewardConfig(prey=PreyRewardWeights(survival=60.0)))
    assert changed.sim_version != base.sim_version


def test_the_point_kernel_is_not_the_game():
    # The estimator's fused kernel computes the same function as its XLA path: a run with it
    # plays the same game (one league, one cross-play), and the default game keeps the name it
    # has had since before the kernel existed. Its compute dtype is part of the game.
    from sim.vision_config import EstimatorConfig

    base = EnvConfig()
    assert base.sim_version == "pounce-sim-1+a75e9f763714"  # its name before the kernel was left out
    kernel = EnvConfig(estimator=EstimatorConfig(point_kernel="pallas"))
    assert kernel.sim_version == base.sim_version
    assert EnvConfig(estimator=EstimatorConfig(point_dtype="bfloat16")).sim_version != base.sim_version


def test_the_head_first_gate_is_part_of_the_game_and_its_default_keeps_the_old_name():
    # The league of issue 26 (catch 500, KL-adaptive rate) was named before the setting existed:
    # at its default that name stays, so the league resumes under the new code; off it, it is
    # another game.
    league = config_lib.EnvSection(reward=RewardConfig(predator=PredatorRewardWeights(catch=500.0)))
    league = dataclasses.replace(league, terrain="flat", obs="privileged", random_episode_start=True)
    assert league.env_config().sim_version == "pounce-sim-1+7488ebc751de"
    gated = dataclasses.replace(league, reward=dataclasses.replace(league.reward, head_first_gates="gain"))
    assert gated.env_config().sim_version not in (league.env_config().sim_version, EnvConfig().sim_version)
    assert EnvConfig().sim_version == "pounce-sim-1+a75e9f763714"
    # A profile sets it, and a bad value is refused with the setting's name.
    loaded = config_lib.load_sections(_EnvFile, None, {"env.reward.head_first_gates": "gain"}).env
    assert loaded.reward.head_first_gates == "gain"
    with pytest.raises(config_lib.ConfigError, match="head_first_gates"):
        config_lib.load_sections(_EnvFile, None, {"env.reward.head_first_gates": "backwards"})


def test_the_instinct_progress_is_part_of_the_game_and_its_default_keeps_the_old_name():
    assert EnvConfig(reward=RewardConfig(instinct_progress="exp")).sim_version == "pounce-sim-1+a75e9f763714"
    assert EnvConfig(reward=RewardConfig(instinct_progress="linear")).sim_version != "pounce-sim-1+a75e9f763714"
    loaded = config_lib.load_sections(_EnvFile, None, {"env.reward.instinct_progress": "linear"}).env
    assert loaded.reward.instinct_progress == "linear"
    with pytest.raises(config_lib.ConfigError, match="instinct_progress"):
        config_lib.load_sections(_EnvFile, None, {"env.reward.instinct_progress": "cubic"})


def test_random_episode_start_and_whole_episodes():
    env = make_env("flat", num_envs=8, random_episode_start=True, episode_steps=50,
                   spawn_min_separation_m=2.0, spawn_max_separation_m=2.5, collision_termination=True)
    state = env.reset(jax.random.PRNGKey(0))
    steps = np.asarray(state.info["step"])
    assert steps.min() >= 0 and steps.max() < 50 and len(set(steps.tolist())) > 1
    time_to_go = np.asarray(state.obs["prey"]["actor"][:, observations.slot_offsets(env.actor_slots)["time_to_go"]])
    np.testing.assert_allclose(time_to_go[:, 0], (50 - steps) / 50, rtol=1e-6)
    whole = env.reset(jax.random.PRNGKey(0), random_start=False)
    assert int(np.asarray(whole.info["step"]).max()) == 0
    # The spawn distance range holds for every env.
    q = np.asarray(whole.data.qpos)
    p, r = env.ids.predator.root_qpos, env.ids.prey.root_qpos
    d = np.linalg.norm(q[:, p:p + 2] - q[:, r:r + 2], axis=1)
    assert (d >= 2.0 - 1e-5).all() and (d <= 2.5 + 1e-5).all()


# The predator, its trunk 0.2 m from the east wall (x = 5) and facing it, is thrown at it at 2 m/s.
NEAR_WALL = dict(predator=(4.6, 0.0, 0.0), prey=(-2.0, 0.0, 0.0))


def _into_the_wall(env, steps=25):
    """Steps until the predator's first wall contact -> the state of that step."""
    state = with_qvel(env, spawn_state(env, **NEAR_WALL), "predator", (2.0, 0.0, 0.0))
    for _ in range(steps):
        state = env.step(state, zero_actions(env))
        if float(state.metrics["collided/predator"][0]) == 1.0:
            return state
    raise AssertionError(f"no wall contact in {steps} steps")


def test_collision_with_a_wall_terminates_as_a_fall():
    env = make_env("flat", num_envs=1, collision_termination=True)
    state = _into_the_wall(env)
    assert int(state.outcome[0]) == Outcome.PRED_FELL
    assert float(state.metrics["collided/prey"][0]) == 0.0
    assert float(state.reward["predator"]["sparse"][0]) == pytest.approx(-10.0 * env.ctrl_dt_s)


def test_collision_without_the_rule_is_only_penalised(env1):
    state = _into_the_wall(env1)
    assert int(state.outcome[0]) == Outcome.NONE
    assert float(state.metrics["reward/predator/regularization/collision"][0]) < 0
