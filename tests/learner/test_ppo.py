"""PPO maths: GAE by hand, ratios on fresh data, finite gradients, and learning a toy problem."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from services.learner import ppo
from sim.networks import PolicyNetworks, gaussian_log_prob, policy_params


def test_gae_hand_computed_with_termination_and_truncation():
    # One env, one head, gamma 0.5, lambda 0.5, T = 3:
    #   t=0: r=1, V=2, next V(s1)=3, continues
    #   t=1: r=1, V=3, truncated (timeout): bootstrap from V(final)=4, recursion cut
    #   t=2: r=1, V=1, terminated: no bootstrap
    # deltas: d0 = 1 + 0.5*3 - 2 = 0.5; d1 = 1 + 0.5*4 - 3 = 0; d2 = 1 + 0 - 1 = 0
    # A2 = 0; A1 = d1 (cut by done) = 0; A0 = d0 + 0.25 * A1 = 0.5.
    r = jnp.ones((3, 1, 1))
    v = jnp.array([2.0, 3.0, 1.0]).reshape(3, 1, 1)
    next_v = jnp.array([3.0, 4.0, 99.0]).reshape(3, 1, 1)
    terminated = jnp.array([0.0, 0.0, 1.0]).reshape(3, 1)
    done = jnp.array([0.0, 1.0, 1.0]).reshape(3, 1)
    adv, ret = ppo.compute_gae(r, v, next_v, terminated, done, 0.5, 0.5)
    np.testing.assert_allclose(adv[:, 0, 0], [0.5, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(ret[:, 0, 0], [2.5, 3.0, 1.0], atol=1e-6)


def test_gae_without_episode_end_matches_the_recursion():
    # No ends, gamma 0.9, lambda 0.8, V = 0, next V = 0: A_t = sum_k (0.72)^k r_{t+k}.
    r = jnp.array([1.0, 2.0, 3.0]).reshape(3, 1, 1)
    zeros = jnp.zeros((3, 1, 1))
    adv, _ = ppo.compute_gae(r, zeros, zeros, jnp.zeros((3, 1)), jnp.zeros((3, 1)), 0.9, 0.8)
    np.testing.assert_allclose(adv[:, 0, 0], [1 + 0.72 * 2 + 0.72**2 * 3, 2 + 0.72 * 3, 3.0], rtol=1e-6)


def _toy_batch(networks, params, key, n=64):
    k1, k2 = jax.random.split(key)
    actor_obs = jax.random.normal(k1, (n, networks.actor_obs_size))
    critic_obs = jax.random.normal(k2, (n, networks.critic_obs_size))
    action, log_prob = networks.act(policy_params(params), actor_obs, jax.random.PRNGKey(3))
    return ppo.Batch(
        actor_obs=actor_obs, critic_obs=critic_obs, action=action, behaviour_log_prob=log_prob,
        advantage=jnp.zeros((n, 3)).at[:, 0].set(jax.random.normal(jax.random.PRNGKey(4), (n,))),  # shaping head only
        returns=jnp.zeros((n, 3)),
    )


@pytest.fixture(scope="module")
def small():
    networks = PolicyNetworks(actor_obs_size=6, critic_obs_size=8, action_size=2)
    cfg = ppo.PPOConfig()
    return networks, cfg, ppo.init_learner(networks, cfg, jax.random.PRNGKey(0))


def test_fresh_data_has_ratio_one_and_no_clipping(small):
    networks, cfg, state = small
    batch = _toy_batch(networks, state.params, jax.random.PRNGKey(1))
    trainable = {"actor": state.params["actor"], "critic": state.params["critic"]}
    _, metrics = ppo.ppo_loss(trainable, state.params, networks, batch, cfg)
    assert float(metrics["ppo/ratio_mean"]) == pytest.approx(1.0, abs=1e-6)
    assert float(metrics["ppo/clip_fraction"]) == 0.0
    assert float(metrics["ppo/approx_kl"]) == pytest.approx(0.0, abs=1e-6)


def test_gradients_are_finite(small):
    networks, cfg, state = small
    batch = _toy_batch(networks, state.params, jax.random.PRNGKey(2))
    trainable = {"actor": state.params["actor"], "critic": state.params["critic"]}
    grads, _ = jax.grad(ppo.ppo_loss, has_aux=True)(trainable, state.params, networks, batch, cfg)
    leaves = jax.tree_util.tree_leaves(grads)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in leaves)
    assert float(optax.tree_utils.tree_norm(grads)) > 0


def test_lagging_behaviour_policy_is_corrected_by_the_ratio(small):
    # Log-probs recorded by an older policy: the ratio is exp(new - old) and the surrogate clips it.
    networks, cfg, state = small
    batch = _toy_batch(networks, state.params, jax.random.PRNGKey(5))
    lagged = batch._replace(behaviour_log_prob=batch.behaviour_log_prob - 0.5)
    trainable = {"actor": state.params["actor"], "critic": state.params["critic"]}
    _, metrics = ppo.ppo_loss(trainable, state.params, networks, lagged, cfg)
    assert float(metrics["ppo/ratio_mean"]) == pytest.approx(np.exp(0.5), rel=1e-4)
    assert float(metrics["ppo/clip_fraction"]) == 1.0  # e^0.5 = 1.65 > 1.2 everywhere



def _loss_grads(small, batch):
    networks, cfg, state = small
    trainable = {"actor": state.params["actor"], "critic": state.params["critic"]}
    grads, metrics = jax.grad(ppo.ppo_loss, has_aux=True)(trainable, state.params, networks, batch, cfg)
    return grads["actor"], metrics


@pytest.mark.parametrize("lag_log_ratio, weight", [(0.5, np.exp(0.5)), (1.0, 2.0)])  # 2.0: capped
def test_stale_data_is_clipped_around_the_proximal_policy_and_weighted(small, lag_log_ratio, weight):
    # The decoupled objective: the learner's own params are the proximal policy, so on a
    # behaviour policy that lags (log-probs lower by `lag_log_ratio`) nothing is clipped, the
    # ratio is 1, and each sample's gradient is the on-policy one times pi_prox / pi_behav
    # (capped at behaviour_weight_cap = 2). Plain PPO would clip every sample here (e^0.5 > 1.2).
    batch = _toy_batch(small[0], small[2].params, jax.random.PRNGKey(7))
    fresh, _ = _loss_grads(small, batch)
    stale = batch._replace(proximal_log_prob=batch.behaviour_log_prob,
                           behaviour_log_prob=batch.behaviour_log_prob - lag_log_ratio)
    grads, metrics = _loss_grads(small, stale)
    assert float(metrics["ppo/ratio_mean"]) == pytest.approx(1.0, abs=1e-6)
    assert float(metrics["ppo/clip_fraction"]) == 0.0
    assert float(metrics["ppo/behaviour_kl"]) == pytest.approx(np.expm1(lag_log_ratio) - lag_log_ratio, rel=1e-4)
    assert float(metrics["ppo/behaviour_weight_capped"]) == (1.0 if weight == 2.0 else 0.0)
    # the actor's layers: the value loss does not reach them, nor the entropy bonus (only log_std)
    policy_part = lambda g: {k: v for k, v in g["params"].items() if k != "log_std"}  # noqa: E731
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, weight * b, rtol=2e-4, atol=1e-7),
                           policy_part(grads), policy_part(fresh))


def test_the_decoupled_update_on_fresh_data_is_plain_ppo(small):
    # Acted with the learner's own params: proximal = behaviour, so the update the league's
    # learners run (on_policy=False) ends where the fused trainer's (on_policy=True) does.
    networks, cfg, state = small
    traj, ends = _toy_update_inputs(networks, state)
    k_upd = jax.random.PRNGKey(9)
    plain, _ = ppo.update(state, networks, traj, *ends, k_upd, cfg, on_policy=True)
    decoupled, metrics = ppo.update(state, networks, traj, *ends, k_upd, cfg, on_policy=False)
    assert float(metrics["ppo/behaviour_kl"]) == pytest.approx(0.0, abs=1e-6)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6),
                           decoupled.params["actor"], plain.params["actor"])


def test_behaviour_weight_cap_below_one_is_refused():
    with pytest.raises(ValueError, match="behaviour_weight_cap"):
        ppo.PPOConfig(behaviour_weight_cap=0.5)


def test_target_kl_must_be_positive_and_inf_turns_it_off():
    with pytest.raises(ValueError, match="target_kl"):
        ppo.PPOConfig(target_kl=0.0)
    assert ppo.PPOConfig(target_kl=float("inf")).target_kl is None


def _toy_update_inputs(networks, state, seed=8, T=4, B=16):
    k_obs, k_act = jax.random.split(jax.random.PRNGKey(seed))
    obs = jax.random.normal(k_obs, (T, B, networks.actor_obs_size))
    critic = jnp.zeros((T, B, networks.critic_obs_size))
    action, log_prob = networks.act(policy_params(state.params), obs, k_act)
    traj = ToyTrajectory(actor_obs=obs, critic_obs=critic, action=action, log_prob=log_prob,
                         reward=jnp.stack([-jnp.sum(action**2, -1)] + [jnp.zeros((T, B))] * 2, -1),
                         final_critic_obs=critic, bootstrap_critic_obs=critic[0])
    return traj, (jnp.ones((T, B)), jnp.zeros((T, B)))


def _kl_moved(networks, before, after, traj):
    """approx KL of `after`'s policy from `before`'s on the trajectory's actions."""
    def log_prob(state):
        mean, log_std = networks.distribution(policy_params(state.params), traj.actor_obs)
        return gaussian_log_prob(traj.action, mean, log_std)
    log_ratio = log_prob(after) - log_prob(before)
    return float(jnp.mean(jnp.expm1(log_ratio) - log_ratio))


def test_target_kl_stops_an_update_that_runs_away_and_leaves_a_gentle_one_alone(small):
    # lr 0.05 moves the policy far within the update's 16 minibatch steps; with target_kl the
    # update stops taking steps once a minibatch's KL (measured before its step) passes it. At
    # the default lr the default target never binds, and the update is the unbounded one.
    networks, _, state = small
    traj, ends = _toy_update_inputs(networks, state)
    key = jax.random.PRNGKey(9)
    moved = {}
    for target in (None, 0.02):
        cfg = ppo.PPOConfig(learning_rate=0.05, target_kl=target, max_action_std=None)
        after, metrics = ppo.update(state, networks, traj, *ends, key, cfg)
        moved[target] = _kl_moved(networks, state, after, traj), metrics
    free, free_metrics = moved[None]
    stopped, stopped_metrics = moved[0.02]
    assert free > 0.1 and float(free_metrics["ppo/early_stopped"]) == 0.0
    assert float(free_metrics["ppo/steps_taken"]) == 1.0
    assert float(stopped_metrics["ppo/early_stopped"]) == 1.0
    assert 0 < float(stopped_metrics["ppo/steps_taken"]) < 1  # the first step is always taken (KL 0)
    assert stopped < free / 3

    gentle, gentle_metrics = ppo.update(state, networks, traj, *ends, key, ppo.PPOConfig())
    unbounded, _ = ppo.update(state, networks, traj, *ends, key, ppo.PPOConfig(target_kl=None))
    assert float(gentle_metrics["ppo/early_stopped"]) == 0.0
    jax.tree_util.tree_map(np.testing.assert_array_equal, gentle.params, unbounded.params)


def test_an_update_that_leaves_nan_is_dropped_whole(small):
    # One NaN reward makes every gradient NaN: the update must come back as the state it was
    # given (params, normaliser, optimiser, update step), flagged, never as NaN params.
    networks, cfg, state = small
    traj, ends = _toy_update_inputs(networks, state)
    traj.reward = traj.reward.at[0, 0, 0].set(jnp.nan)
    after, metrics = jax.jit(lambda s, k: ppo.update(s, networks, traj, *ends, k, cfg))(state, jax.random.PRNGKey(9))
    assert float(metrics["ppo/rejected_non_finite"]) == 1.0
    jax.tree_util.tree_map(np.testing.assert_array_equal, (after.params, after.opt_state, after.update_step),
                           (state.params, state.opt_state, state.update_step))
    traj.reward = jnp.nan_to_num(traj.reward)
    fine, metrics = ppo.update(state, networks, traj, *ends, jax.random.PRNGKey(9), cfg)
    assert float(metrics["ppo/rejected_non_finite"]) == 0.0 and int(fine.update_step) == int(state.update_step) + 1


def test_a_ratio_past_float32_stays_finite(small):
    # A sample the policy made e^100 times likelier than its anchor: exp would overflow float32
    # to inf, and inf times a negative advantage to a loss of -inf and NaN gradients.
    networks, cfg, state = small
    batch = _toy_batch(networks, state.params, jax.random.PRNGKey(10))
    far = batch._replace(behaviour_log_prob=batch.behaviour_log_prob - 100.0)
    grads, metrics = _loss_grads(small, far)
    assert float(metrics["ppo/ratio_mean"]) == pytest.approx(np.exp(ppo.MAX_LOG_RATIO), rel=1e-4)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree_util.tree_leaves(grads))



def test_the_bounds_loss_pulls_means_past_the_clip_back_and_is_off_by_default(small):
    # Means pushed to +3 (past the env's clip at 1) on a batch with no advantage to follow: the
    # policy loss gives the means no gradient, so only the bounds loss can move them.
    networks, _, state = small
    actor = state.params["actor"]
    far_out = {**actor, "params": {**actor["params"], "Dense_3": {**actor["params"]["Dense_3"],
                                                                  "bias": jnp.full((2,), 3.0)}}}
    state = state.replace(params={**state.params, "actor": far_out})
    traj, ends = _toy_update_inputs(networks, state)
    traj.reward = jnp.zeros_like(traj.reward)

    def abs_mean(s):
        return float(jnp.abs(networks.distribution(policy_params(s.params), traj.actor_obs)[0]).mean())

    start = abs_mean(state)
    off, metrics = ppo.update(state, networks, traj, *ends, jax.random.PRNGKey(9), ppo.PPOConfig(target_kl=None))
    assert float(metrics["ppo/mean_past_1"]) > 0.9 and float(metrics["loss/bounds"]) > 1.0  # logged either way
    assert abs_mean(off) == pytest.approx(start, abs=1e-3)
    on, _ = ppo.update(state, networks, traj, *ends, jax.random.PRNGKey(9),
                       ppo.PPOConfig(target_kl=None, bounds_loss_coef=1.0))
    assert abs_mean(on) < start - 0.05
    assert ppo.PPOConfig(prey=ppo.RolePPO(bounds_loss_coef=0.5)).for_role("prey").bounds_loss_coef == 0.5
    for bad in ({"bounds_loss_coef": -1.0}, {"bounds_loss_limit": 0.0}):
        with pytest.raises(ValueError, match="bounds_loss"):
            ppo.PPOConfig(**bad)

class ToyTrajectory:
    """Attributes of a RoleTrajectory, for a one-step bandit-like problem."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


def _toy_bandit_run(cfg, iterations=60, loud_noise=0.0):
    """Contextual bandit: observation o ~ N(0, 1)^2, one-step episodes, reward -(a - target(o))^2
    with target(o) = (0.8 o_0, -0.5 o_1) on the shaping head; `loud_noise`: the sparse head is
    paid N(0, loud_noise^2), which no action changes (a rare large event no critic can foresee).
    -> (first sampled reward, last sampled reward, the deterministic policy's last reward, the
    last action std)."""
    networks = PolicyNetworks(actor_obs_size=2, critic_obs_size=2, action_size=2)
    state = ppo.init_learner(networks, cfg, jax.random.PRNGKey(0))
    T, B = 1, 256

    def target(o):
        return jnp.stack([0.8 * o[..., 0], -0.5 * o[..., 1]], -1)

    @jax.jit
    def iteration(state, key):
        k_obs, k_act, k_upd = jax.random.split(key, 3)
        obs = jax.random.normal(k_obs, (T, B, 2))
        action, log_prob = networks.act(policy_params(state.params), obs, k_act)
        reward = -jnp.sum(jnp.square(action - target(obs)), -1)
        noise = loud_noise * jax.random.normal(jax.random.fold_in(k_obs, 1), reward.shape)
        rewards3 = jnp.stack([reward, noise, jnp.zeros_like(reward)], -1)
        traj = ToyTrajectory(
            actor_obs=obs, critic_obs=obs, action=action, log_prob=log_prob, reward=rewards3,
            final_critic_obs=obs, bootstrap_critic_obs=obs[0],
        )
        ones = jnp.ones((T, B))
        state, metrics = ppo.update(state, networks, traj, ones, jnp.zeros((T, B)), k_upd, cfg)
        mean, _ = networks.distribution(policy_params(state.params), obs)
        return state, reward.mean(), -jnp.sum(jnp.square(mean - target(obs)), -1).mean(), metrics

    key = jax.random.PRNGKey(1)
    first_reward = None
    for i in range(iterations):
        key, k = jax.random.split(key)
        state, reward, mean_reward, metrics = iteration(state, k)
        first_reward = float(reward) if first_reward is None else first_reward
    return first_reward, float(reward), float(mean_reward), float(metrics["ppo/action_std"])


def test_ppo_decisively_improves_a_toy_problem():
    # A random policy (std 1.2) earns about -3; PPO must get within a fraction of that in 100 updates.
    # (lr 1e-3, twice the game's, may take steps that target_kl would cut short: off here, as in
    # the test below; test_target_kl_... checks it leaves updates at the game's lr alone. At 3e-3
    # the end point swung between -0.02 and -0.16 with float-level changes to the update.)
    cfg = ppo.PPOConfig(entropy_coef=0.0, learning_rate=1e-3, epochs=4, minibatches=4, target_kl=None)
    first_reward, reward, mean_reward, _ = _toy_bandit_run(cfg, iterations=100)
    # The deterministic policy's error shrinks to a small fraction of where it started
    # (at init the mean is ~0, so its error is E|target|^2 = 0.64 + 0.25 = 0.89).
    assert first_reward < -2.0
    assert mean_reward > -0.1
    assert reward > first_reward / 2


def test_combine_advantages_sums_by_default_and_caps_only_loud_heads_when_asked():
    per_head = jax.random.normal(jax.random.PRNGKey(11), (256, 3)) * jnp.array([1.0, 0.1, 0.3]) + 0.2
    summed = per_head.sum(-1)
    normalised = (summed - summed.mean()) / (summed.std() + 1e-8)
    default = ppo.PPOConfig()
    # The default is the paper's: heads summed, then normalised together (as before the option).
    np.testing.assert_allclose(ppo.combine_advantages(per_head, default), normalised, rtol=1e-5, atol=1e-6)
    # Heads quieter than their caps are left alone (never scaled up).
    capped = ppo.PPOConfig(advantage_std_caps=(1.0, 1.0))
    np.testing.assert_allclose(ppo.combine_advantages(per_head, capped), normalised, rtol=1e-5, atol=1e-6)
    # Summed as they come, a loud head takes the advantage over; capped, it is turned down to
    # its cap times the shaping head's std, and the shaping signal keeps its share.
    loud = per_head.at[:, 1].multiply(1000.0)
    shaping = per_head[:, 0]
    corr = lambda cfg: float(jnp.corrcoef(ppo.combine_advantages(loud, cfg), shaping)[0, 1])  # noqa: E731
    assert corr(default) < 0.05
    assert corr(capped) > 0.6
    sparse_scale = shaping.std() / loud[:, 1].std()
    expected = shaping + sparse_scale * loud[:, 1] + per_head[:, 2]
    np.testing.assert_allclose(ppo.combine_advantages(loud, capped),
                               (expected - expected.mean()) / expected.std(), rtol=1e-4, atol=1e-4)
    # inf leaves a head alone; without normalisation the capped sum is returned as it is.
    assert corr(ppo.PPOConfig(advantage_std_caps=(float("inf"), 1.0))) < 0.05
    raw = ppo.PPOConfig(advantage_std_caps=(0.5, float("inf")), normalize_advantages=False)
    np.testing.assert_allclose(ppo.combine_advantages(loud, raw),
                               shaping + 0.5 * sparse_scale * loud[:, 1] + per_head[:, 2], rtol=1e-4, atol=1e-4)


def test_advantage_std_caps_must_be_two_positive_multiples():
    assert ppo.PPOConfig(advantage_std_caps=[1, float("inf")]).advantage_std_caps == (1.0, float("inf"))
    for bad in ((1.0,), (1.0, 1.0, 1.0), (1.0, 0.0), (-1.0, 1.0), (float("nan"), 1.0)):
        with pytest.raises(ValueError, match="advantage_std_caps"):
            ppo.PPOConfig(advantage_std_caps=bad)


def test_each_heads_advantage_scale_is_logged(small):
    networks, cfg, state = small
    batch = _toy_batch(networks, state.params, jax.random.PRNGKey(2))
    shaping = batch.advantage[:, 0]
    batch = batch._replace(advantage=jnp.stack([shaping, 10.0 * shaping, 0.0 * shaping], -1))
    trainable = {"actor": state.params["actor"], "critic": state.params["critic"]}
    _, metrics = ppo.ppo_loss(trainable, state.params, networks, batch, cfg)
    assert float(metrics["ppo/advantage_std/sparse"]) == pytest.approx(10.0 * float(metrics["ppo/advantage_std/shaping"]),
                                                                       rel=1e-5)
    assert float(metrics["ppo/advantage_std/regularization"]) == 0.0


def test_a_loud_head_no_action_moves_stalls_summed_ppo_but_not_a_capped_one():
    # Set i's failure in miniature: a head whose rewards are large and unforeseeable swamps the
    # normalised sum, so the bandit's signal (the chase's, in the game) is lost and the policy
    # random-walks; capped at the shaping head's scale, the loud head costs only part of it.
    base = dict(entropy_coef=0.0, learning_rate=1e-3, target_kl=None)
    _, _, summed, _ = _toy_bandit_run(ppo.PPOConfig(**base), iterations=100, loud_noise=300.0)
    _, _, capped, _ = _toy_bandit_run(ppo.PPOConfig(**base, advantage_std_caps=(1.0, 1.0)), iterations=100,
                                      loud_noise=300.0)
    assert summed < -0.89  # worse than where the policy started (-3.3 when written)
    assert capped > -0.2  # (-0.075; -0.004 with no loud head)


def test_entropy_bonus_alone_grows_the_std_unless_capped(small):
    # Zero advantages: only the entropy bonus moves the log-std, always upwards (what happens to
    # the dims of a policy whose actions the env clips). The cap holds it at max_action_std.
    networks, _, _ = small
    batch = _toy_batch(networks, small[2].params, jax.random.PRNGKey(6))
    batch = batch._replace(advantage=jnp.zeros_like(batch.advantage))
    stds = {}
    for cap in (None, 1.4):
        cfg = ppo.PPOConfig(entropy_coef=1.0, learning_rate=1e-2, max_action_std=cap)
        state = ppo.init_learner(networks, cfg, jax.random.PRNGKey(0))
        step = jax.jit(lambda s, b, cfg=cfg: ppo.update_minibatch(s, b, networks, cfg))
        for _ in range(40):
            state, metrics = step(state, batch)
        stds[cap] = np.exp(np.asarray(state.params["actor"]["params"]["log_std"]))
    assert np.all(stds[None] > 1.6)  # 1.2 * e^(40 * 0.01)
    np.testing.assert_allclose(stds[1.4], 1.4, rtol=1e-6)


def test_a_capped_std_still_shrinks_and_learns():
    # The cap is a projection, not a clip of the gradient: capped at its initial 1.2, the std
    # still falls where noise costs reward, and PPO still solves the toy problem.
    cfg = ppo.PPOConfig(entropy_coef=0.0, learning_rate=1e-3, max_action_std=1.2, target_kl=None)
    _, _, mean_reward, std = _toy_bandit_run(cfg, iterations=100)
    assert mean_reward > -0.1
    assert std < 1.0


def test_max_action_std_must_be_positive():
    with pytest.raises(ValueError, match="max_action_std"):
        ppo.PPOConfig(max_action_std=0.0)


def test_log_prob_of_a_standard_normal():
    # N(0, 1) in 2 dims at 0: -log(2 pi) = -1.8379.
    lp = gaussian_log_prob(jnp.zeros(2), jnp.zeros(2), jnp.zeros(2))
    assert float(lp) == pytest.approx(-1.837877, abs=1e-5)


def test_the_adaptive_rate_falls_where_steps_move_the_policy_far_and_rises_where_they_barely_do(small):
    # rsl_rl's schedule, per minibatch: /1.5 above 2 x desired_kl, x1.5 under half of it. At a
    # rate that moves the policy far (0.05, as in the target_kl test) it must come down within
    # the update and move the policy less than the fixed rate does; at 1e-5 it must climb.
    networks, _, state = small
    traj, ends = _toy_update_inputs(networks, state)
    key = jax.random.PRNGKey(9)
    common = dict(target_kl=None, max_action_std=None, learning_rate_bounds=(1e-5, 0.1))
    fast = ppo.PPOConfig(learning_rate=0.05, **common)
    fixed, _ = ppo.update(state, networks, traj, *ends, key, fast)
    adaptive_cfg = ppo.PPOConfig(learning_rate=0.05, learning_rate_schedule="adaptive", **common)
    start = ppo.init_learner(networks, adaptive_cfg, jax.random.PRNGKey(0))
    adapted, metrics = ppo.update(start, networks, traj, *ends, key, adaptive_cfg)
    assert float(adapted.learning_rate) < 0.05 / 1.5**3
    assert float(metrics["ppo/learning_rate"]) < 0.05
    assert _kl_moved(networks, state, adapted, traj) < _kl_moved(networks, state, fixed, traj) / 2

    slow_cfg = ppo.PPOConfig(learning_rate=1e-5, learning_rate_schedule="adaptive", target_kl=None)
    slow = ppo.init_learner(networks, slow_cfg, jax.random.PRNGKey(0))
    climbed, metrics = ppo.update(slow, networks, traj, *ends, key, slow_cfg)
    assert float(climbed.learning_rate) > 1e-5 * 1.5**8  # most of its 16 minibatches saw a KL under 0.005
    assert float(climbed.learning_rate) <= 1e-2


def test_an_adaptive_rate_pinned_by_its_bounds_is_the_fixed_update(small):
    # The adaptive path (Adam at rate 1, scaled by the state's rate) is the fixed one's
    # arithmetic where the rate cannot move; the fixed path logs the config's rate.
    networks, cfg, state = small
    traj, ends = _toy_update_inputs(networks, state)
    key = jax.random.PRNGKey(9)
    fixed, fixed_metrics = ppo.update(state, networks, traj, *ends, key, cfg)
    pinned_cfg = ppo.PPOConfig(learning_rate_schedule="adaptive", learning_rate_bounds=(cfg.learning_rate,) * 2)
    pinned, _ = ppo.update(state, networks, traj, *ends, key, pinned_cfg)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-8),
                           fixed.params, pinned.params)
    assert float(fixed_metrics["ppo/learning_rate"]) == pytest.approx(cfg.learning_rate)
    assert float(fixed.learning_rate) == pytest.approx(cfg.learning_rate)


def test_a_stopped_update_still_lowers_its_adaptive_rate(small):
    # target_kl stops the steps; the rate must still answer the KL the update reached, else the
    # next update starts at the rate that overshot.
    networks, _, state = small
    traj, ends = _toy_update_inputs(networks, state)
    cfg = ppo.PPOConfig(learning_rate=0.05, learning_rate_schedule="adaptive", target_kl=0.02,
                        max_action_std=None, learning_rate_bounds=(1e-5, 0.1))
    start = ppo.init_learner(networks, cfg, jax.random.PRNGKey(0))
    after, metrics = ppo.update(start, networks, traj, *ends, jax.random.PRNGKey(9), cfg)
    assert float(metrics["ppo/early_stopped"]) == 1.0
    assert float(after.learning_rate) < 0.05 / 1.5**4


def test_the_learning_rate_goes_on_across_updates_and_checkpoints(small):
    import json

    import flax.serialization

    from services.common import checkpoint

    networks, _, _ = small
    cfg = ppo.PPOConfig(learning_rate=1e-5, learning_rate_schedule="adaptive", target_kl=None)
    state = ppo.init_learner(networks, cfg, jax.random.PRNGKey(0))
    traj, ends = _toy_update_inputs(networks, state)
    once, _ = ppo.update(state, networks, traj, *ends, jax.random.PRNGKey(9), cfg)
    twice, _ = ppo.update(once, networks, traj, *ends, jax.random.PRNGKey(10), cfg)
    reset, _ = ppo.update(once.replace(learning_rate=jnp.float32(1e-5)), networks, traj, *ends,
                          jax.random.PRNGKey(10), cfg)
    assert float(once.learning_rate) > 1e-5 * 1.5**8
    # The second update went on from the first's rate: from the starting rate it is another update.
    assert float(twice.learning_rate) != float(reset.learning_rate)
    assert not np.allclose(twice.params["actor"]["params"]["Dense_0"]["kernel"],
                           reset.params["actor"]["params"]["Dense_0"]["kernel"])
    template = ppo.init_learner(networks, cfg, jax.random.PRNGKey(1))
    restored, _ = checkpoint.from_bytes(template, checkpoint.to_bytes(twice, {"role": "prey"}))
    assert float(restored.learning_rate) == float(twice.learning_rate)
    # A checkpoint written before the rate was part of the state resumes at the config's.
    old = flax.serialization.to_state_dict(jax.device_get(twice))
    del old["learning_rate"]
    old_bytes = flax.serialization.msgpack_serialize({"format": checkpoint.FORMAT, "metadata": json.dumps({}),
                                                      "state": old})
    resumed, _ = checkpoint.from_bytes(template, old_bytes)
    assert float(resumed.learning_rate) == pytest.approx(1e-5)
    jax.tree_util.tree_map(np.testing.assert_array_equal, resumed.params, jax.device_get(twice.params))


@pytest.mark.parametrize("bad", [dict(learning_rate_schedule="cosine"), dict(desired_kl=0.0),
                                 dict(learning_rate_bounds=(1e-3, 1e-4)), dict(learning_rate_bounds=(0.0, 1e-2)),
                                 dict(learning_rate_bounds=(1e-5,)), dict(learning_rate=float("nan")),
                                 dict(learning_rate_schedule="adaptive", learning_rate=0.5)])
def test_bad_learning_rate_settings_are_refused(bad):
    with pytest.raises(ValueError, match="ppo.learning_rate|ppo.desired_kl"):
        ppo.PPOConfig(**bad)
    assert ppo.PPOConfig(learning_rate_bounds=[1e-5, 1e-2]).learning_rate_bounds == (1e-5, 1e-2)


def test_the_adaptive_rate_also_decisively_improves_the_toy_problem():
    # The schedule must not stall learning where steps are gentle: from the game's 5e-4 it
    # raises the rate while the KL stays under half of desired_kl, and learns the bandit.
    cfg = ppo.PPOConfig(entropy_coef=0.0, learning_rate_schedule="adaptive", target_kl=None)
    first_reward, reward, mean_reward, _ = _toy_bandit_run(cfg, iterations=100)
    assert first_reward < -2.0
    assert mean_reward > -0.1
    assert reward > first_reward / 2
