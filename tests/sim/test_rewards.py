"""Reward terms computed by hand (paper eqs. 13-15 and the clip of Appendix B)."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from sim import rewards
from sim.game_config import PredatorRewardWeights, PreyRewardWeights
from sim.scene import DEFAULT_JOINT_POS


def inputs(**kw):
    z3, z12 = jnp.zeros(3), jnp.zeros(12)
    base = dict(
        lin_vel_body=z3, ang_vel_body=z3, gravity_body=jnp.array([0.0, 0.0, -1.0]),
        joint_pos=jnp.asarray(DEFAULT_JOINT_POS), joint_vel=z12, prev_joint_vel=z12,
        action=z12, prev_action=z12, torque=z12, prev_torque=z12,
        penalized_contact_force=jnp.zeros(5), obstacle_contact_force=jnp.zeros(5), foot_force_normal=jnp.full(4, 37.0),
        foot_force_tangential=jnp.zeros(4), gap_rate=jnp.zeros(()),
        caught=jnp.array(False), safe_zone=jnp.array(False), timeout=jnp.array(False),
        fell=jnp.array(False), time_to_go=jnp.ones(()), ctrl_dt_s=0.02,
    )
    base.update(kw)
    return rewards.RewardInputs(**base)


# Hand-computed values below use the paper's raw weights (no x dt); one test checks the dt scale.
CFG = rewards.RewardConfig(scale_by_dt=False)


def instinct(x, role, cfg=CFG):
    return rewards.instinct(x, -1.0 if role == "predator" else 1.0, cfg.weights(role), cfg)


def test_instinct_matches_eq_15():
    # Predator straight ahead at 1 m/s, gap closing at 1 m/s: a = 1/(1 + 0.05), lambda = 1:
    # r = 1 + a (e^1 - 1) = 1 + 0.95238 * 1.71828 = 2.63646.
    x = inputs(lin_vel_body=jnp.array([1.0, 0.0, 0.0]), gap_rate=jnp.array(-1.0))
    assert float(instinct(x, "predator")) == pytest.approx(2.63646, abs=1e-4)
    # The prey sees the same gap change as losing: r = 1 + a (e^-1 - 1) = 0.39800.
    assert float(instinct(x, "prey")) == pytest.approx(0.39800, abs=1e-4)


def test_gap_rate_is_clipped_at_c():
    fast = inputs(lin_vel_body=jnp.array([1.0, 0.0, 0.0]), gap_rate=jnp.array(-50.0))
    at_c = inputs(lin_vel_body=jnp.array([1.0, 0.0, 0.0]), gap_rate=jnp.array(-CFG.predator.gap_rate_clip_mps))
    assert float(instinct(fast, "predator")) == pytest.approx(float(instinct(at_c, "predator")))


def test_head_first_factor_is_zero_sideways_and_backwards():
    assert float(rewards.head_first_factor(jnp.array([0.0, 1.0, 0.0]), 0.05)) == 0.0
    assert float(rewards.head_first_factor(jnp.array([-1.0, 0.0, 0.0]), 0.05)) == 0.0


def test_a_gain_only_gate_makes_a_robot_that_turns_its_back_pay_for_a_loss():
    # The prey running backwards (a = 0) while the predator closes at 1 m/s: eq. 15 as written
    # pays it the baseline (7 x 1); with the gate on the gain only it pays 7 (1 + e^-1 - 1).
    backwards = inputs(lin_vel_body=jnp.array([-1.5, 0.0, 0.0]), gap_rate=jnp.array(-1.0))
    gain_only = rewards.RewardConfig(scale_by_dt=False, head_first_gates="gain")
    paper, _ = rewards.role_rewards("prey", backwards, CFG)
    gated, metrics = rewards.role_rewards("prey", backwards, gain_only)
    assert float(paper["shaping"]) == pytest.approx(7.0)
    assert float(gated["shaping"]) == pytest.approx(7.0 * np.exp(-1.0), abs=1e-4)
    assert float(metrics["reward/prey/shaping/instinct"]) == pytest.approx(7.0 * np.exp(-1.0), abs=1e-4)
    # A gain is scaled by a either way: the predator closing head-first is paid as before, and
    # backwards it is paid the baseline only.
    ahead = inputs(lin_vel_body=jnp.array([1.0, 0.0, 0.0]), gap_rate=jnp.array(-1.0))
    for x in (ahead, backwards):
        assert float(rewards.role_rewards("predator", x, gain_only)[0]["shaping"]) == pytest.approx(
            float(rewards.role_rewards("predator", x, CFG)[0]["shaping"]))
    with pytest.raises(ValueError, match="head_first_gates must be one of gain_and_loss, gain"):
        rewards.RewardConfig(head_first_gates="loss")


def test_a_linear_instinct_weighs_a_gain_and_a_loss_alike():
    # Head-first (a = 1 / 1.05) at a gap rate of 1 m/s, lambda 1: "exp" pays the closer
    # 1 + a (e - 1) and charges the opener only 1 + a (e^-1 - 1); "linear" is 1 + a and 1 - a.
    linear = rewards.RewardConfig(scale_by_dt=False, instinct_progress="linear")
    a = 1.0 / 1.05
    closing = inputs(lin_vel_body=jnp.array([1.0, 0.0, 0.0]), gap_rate=jnp.array(-1.0))
    opening = inputs(lin_vel_body=jnp.array([1.0, 0.0, 0.0]), gap_rate=jnp.array(1.0))
    assert float(instinct(closing, "predator", CFG)) == pytest.approx(1 + a * (np.e - 1), abs=1e-5)
    assert float(rewards.role_rewards("predator", closing, linear)[1]["reward/predator/shaping/instinct"]) \
        == pytest.approx(7.0 * (1 + a), abs=1e-4)
    assert float(rewards.role_rewards("predator", opening, linear)[1]["reward/predator/shaping/instinct"]) \
        == pytest.approx(7.0 * (1 - a), abs=1e-4)
    assert float(rewards.role_rewards("prey", opening, linear)[1]["reward/prey/shaping/instinct"]) \
        == pytest.approx(7.0 * (1 + a), abs=1e-4)
    with pytest.raises(ValueError, match="instinct_progress must be one of exp, linear"):
        rewards.RewardConfig(instinct_progress="quadratic")


def test_a_swinging_gap_pays_the_predator_under_eq_15_and_charges_it_under_set_n():
    # One step closing head-first at 2 m/s, one step opening at 2 m/s with its back turned:
    # the gap ends where it began. Eq. 15, even without its `1 +`, pays the predator for the pair
    # of steps; set n's game (linear, the gate on the gain only, no baseline, no clip) charges it.
    closing = inputs(lin_vel_body=jnp.array([2.0, 0.0, 0.0]), gap_rate=jnp.array(-2.0))
    opening = inputs(lin_vel_body=jnp.array([-2.0, 0.0, 0.0]), gap_rate=jnp.array(2.0))
    no_baseline = PredatorRewardWeights(instinct_baseline=0.0)
    eq15 = rewards.RewardConfig(scale_by_dt=False, predator=no_baseline)
    set_n = rewards.RewardConfig(scale_by_dt=False, predator=no_baseline, head_first_gates="gain",
                                 instinct_progress="linear", only_positive_rewards=False)

    def dense(cfg):
        return sum(float(g["shaping"] + g["regularization"])
                   for g, _ in (rewards.role_rewards("predator", x, cfg) for x in (closing, opening)))

    a = 2.0 / 2.05
    assert dense(eq15) == pytest.approx(7.0 * a * (np.exp(2.0) - 1), rel=1e-4)  # the turned back pays no loss
    assert dense(set_n) == pytest.approx(7.0 * (2 * a - 2), abs=1e-4)
    assert dense(set_n) < 0


def test_regularizers_are_penalties():
    x = inputs(
        lin_vel_body=jnp.array([0.0, 0.0, 0.5]), action=jnp.ones(12),
        penalized_contact_force=jnp.array([0.0, 5.0, 0.0, 0.0, 0.0]),
    )
    groups, metrics = rewards.role_rewards("prey", x, rewards.RewardConfig(scale_by_dt=False, only_positive_rewards=False))
    # v_z^2 * -1 = -0.25; action rate 12 * -0.01 = -0.12; one penalized contact * -10.
    assert float(metrics["reward/prey/regularization/lin_vel_z"]) == pytest.approx(-0.25)
    assert float(metrics["reward/prey/regularization/action_rate"]) == pytest.approx(-0.12)
    assert float(metrics["reward/prey/regularization/collision"]) == pytest.approx(-10.0)
    assert float(groups["regularization"]) == pytest.approx(-10.37, abs=1e-4)


def test_non_negative_clip_acts_on_the_dense_part_only():
    # Shaping 7 (standing still: 7 * 1), regularization -10 (a collision): clipped to -7 so the
    # dense sum is 0; the sparse caught penalty (-10) stays.
    x = inputs(penalized_contact_force=jnp.array([5.0, 0, 0, 0, 0]), caught=jnp.array(True))
    groups, metrics = rewards.role_rewards("prey", x, CFG)
    assert float(groups["shaping"]) == pytest.approx(7.0)
    assert float(groups["regularization"]) == pytest.approx(-7.0)
    assert float(metrics["reward/prey/clip_correction"]) == pytest.approx(3.0)
    assert float(groups["sparse"]) == pytest.approx(-10.0)


def test_catch_reward_is_time_discounted():
    early = inputs(caught=jnp.array(True), time_to_go=jnp.array(0.9))
    late = inputs(caught=jnp.array(True), time_to_go=jnp.array(0.1))
    g_early, _ = rewards.role_rewards("predator", early, CFG)
    g_late, _ = rewards.role_rewards("predator", late, CFG)
    assert float(g_early["sparse"]) == pytest.approx(45.0)
    assert float(g_late["sparse"]) == pytest.approx(5.0)


def test_weights_are_per_role():
    cfg = rewards.RewardConfig(scale_by_dt=False, predator=PredatorRewardWeights(catch=100.0),
                               prey=PreyRewardWeights(collision=-1.0))
    g, _ = rewards.role_rewards("predator", inputs(caught=jnp.array(True)), cfg)
    assert float(g["sparse"]) == pytest.approx(100.0)
    assert np.isfinite(float(g["regularization"]))
    # The prey's collision weight is its own; the predator keeps the paper's -10.
    hit = inputs(penalized_contact_force=jnp.array([5.0, 0, 0, 0, 0]))
    _, m_prey = rewards.role_rewards("prey", hit, dataclasses.replace(cfg, only_positive_rewards=False))
    _, m_pred = rewards.role_rewards("predator", hit, dataclasses.replace(cfg, only_positive_rewards=False))
    assert float(m_prey["reward/prey/regularization/collision"]) == pytest.approx(-1.0)
    assert float(m_pred["reward/predator/regularization/collision"]) == pytest.approx(-10.0)


def test_instinct_parameters_are_per_role():
    # lambda 0.25 for the prey only: 1 + a (e^(0.25 * -1) - 1) with a = 1 / 1.05.
    cfg = rewards.RewardConfig(scale_by_dt=False, prey=PreyRewardWeights(instinct_lambda_s_per_m=0.25,
                                                                         instinct_baseline=0.5))
    x = inputs(lin_vel_body=jnp.array([1.0, 0.0, 0.0]), gap_rate=jnp.array(-1.0))
    assert float(instinct(x, "prey", cfg)) == pytest.approx(0.5 + (np.exp(-0.25) - 1) / 1.05, abs=1e-5)
    assert float(instinct(x, "predator", cfg)) == pytest.approx(2.63646, abs=1e-4)


def test_every_table_term_has_a_weight_for_its_role():
    for role in ("predator", "prey"):
        weights = {f.name for f in dataclasses.fields(rewards.RewardConfig().weights(role))}
        for table in (rewards.SHAPING[role], rewards.SPARSE[role], rewards.REGULARIZATION):
            assert set(table) <= weights, set(table) - weights


def test_obstacle_contact_is_off_by_default_and_counts_per_geom():
    x = inputs(obstacle_contact_force=jnp.array([3.0, 0.0, 2.0, 0.0, 0.0]),
               penalized_contact_force=jnp.array([3.0, 0.0, 2.0, 0.0, 0.0]))
    off = rewards.RewardConfig(scale_by_dt=False, only_positive_rewards=False)
    _, m = rewards.role_rewards("prey", x, off)
    assert float(m["reward/prey/regularization/obstacle_contact"]) == 0.0
    on = dataclasses.replace(off, prey=PreyRewardWeights(obstacle_contact=-2.0))
    _, m = rewards.role_rewards("prey", x, on)
    assert float(m["reward/prey/regularization/obstacle_contact"]) == pytest.approx(-4.0)


def test_terms_are_scaled_by_the_policy_step_by_default():
    # Standing still: instinct = 7 * 1 per second -> 7 * 0.02 = 0.14 per 20 ms step; a catch at
    # the first step 50 * 1 * 0.02 = 1.0.
    g, _ = rewards.role_rewards("predator", inputs(caught=jnp.array(True)), rewards.RewardConfig())
    assert float(g["shaping"]) == pytest.approx(0.14)
    assert float(g["sparse"]) == pytest.approx(1.0)
