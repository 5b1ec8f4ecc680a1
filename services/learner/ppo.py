"""PPO for one role (paper §3.1, §4, Appendix A), pure and jit-able, readable top to bottom.

    PPOConfig -> compute_gae -> ppo_loss -> update_minibatch -> update_epoch -> update

Advantages are computed once per batch, from the critic's values before the update (Acme's
choice, not brax's recompute-per-minibatch), one GAE per value head on its own reward group, and
summed for the policy loss. The observation normaliser is updated *after* SGD, so the
first minibatch of fresh on-policy data has ratio exactly 1.

Data from an actor whose params lag the learner (the league's services) is learned with the
decoupled objective of Hilton et al. 2021 ("Batch size-invariance for policy optimization"):
the clipped ratio is taken against the *proximal* policy, the learner's own params when the
update starts, and each sample is weighted by pi_proximal / pi_behaviour (capped). Clipping
against the behaviour policy instead anchors every update's trust region one or two versions
back; on the league's trained predator at lag 1 that ran away (approx KL 0.19 -> 1.1 within
five updates, 76-89% of samples clipped) where lag 0 held at 0.03-0.19, and decoupled lag 1 at
0.05-0.19 (benchmarks/lag_stability.py, RESULTS.md, issue 26).
On-policy data (the fused trainer, `on_policy=True`) has proximal = behaviour: plain PPO.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import flax.serialization
import flax.struct
import jax
import jax.numpy as jnp
import optax

from sim.networks import VALUE_HEADS, PolicyNetworks, gaussian_entropy, gaussian_log_prob, update_normalizer
from sim.scene import ROLES

LEARNING_RATE_SCHEDULES = ("fixed", "adaptive")


@dataclasses.dataclass(frozen=True)
class RolePPO:
    """One role's departures from the shared [ppo] values: `[ppo.predator]` and `[ppo.prey]`
    (e.g. `--set ppo.prey.entropy_coef=0.005`). Unset keeps the shared value. Only settings that
    leave the batch's shape alone, the per-role levers of a league (issue 26)."""

    learning_rate: float | None = None
    entropy_coef: float | None = None
    max_action_std: float | None = None
    """The role's own cap; `inf` lifts the shared one for this role."""
    bounds_loss_coef: float | None = None

    def __post_init__(self):
        for name, lowest_ok in (("learning_rate", False), ("entropy_coef", True), ("max_action_std", False),
                                ("bounds_loss_coef", True)):
            value = getattr(self, name)
            if value is None or (name == "max_action_std" and value == math.inf):  # a cap may be lifted
                continue
            if not (math.isfinite(value) and (value >= 0 if lowest_ok else value > 0)):
                raise ValueError(f"ppo.<role>.{name} must be {'>= 0' if lowest_ok else 'positive'} (or unset), "
                                 f"got {value}")


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    gamma: float = 0.99
    """Discount."""
    gae_lambda: float = 0.95
    clip_ratio: float = 0.2
    """Surrogate clip epsilon."""
    value_coef: float = 1.0
    """Weight of the value loss (summed over the three heads)."""
    entropy_coef: float = 0.01
    max_grad_norm: float = 1.0
    learning_rate: float = 5e-4
    """The step size; under the adaptive schedule, the one a run starts at."""
    learning_rate_schedule: str = "fixed"
    """"fixed": `learning_rate` throughout (the paper states 5e-4). "adaptive": rsl_rl's KL schedule
    (the paper's PPO library; IsaacLab's legged-robot configs run it with desired_kl 0.01): before
    each minibatch step the rate is divided by 1.5 where that minibatch's approx KL is above
    2 x `desired_kl` and multiplied by 1.5 where it is under half of it (and above 0), within
    `learning_rate_bounds`. The rate is part of the learner's state, so it goes on across
    updates and checkpoints. A fixed rate cannot slow down when one step moves the policy far:
    the league's prey ran away twice with it, at update 820 and, under target_kl, at ~280 of
    the catch-500 league (per-update KL 0.05 -> 7.8 over 25 updates; RESULTS.md, issue 26)."""
    desired_kl: float = 0.01
    learning_rate_bounds: tuple[float, float] = (1e-5, 1e-2)
    """The adaptive schedule's floor and ceiling (rsl_rl's)."""
    epochs: int = 4
    minibatches: int = 4
    target_kl: float | None = 0.1
    """Early stop (CleanRL's and SB3's `target_kl`): an update takes no further minibatch steps
    once a minibatch's approx KL against the proximal policy, measured before its step, is above
    this. Healthy updates of this game stay well under it (per-update mean KL: median ~0.01, p99
    0.03-0.06, in the league and the fused baseline on the card); the league's prey ran away
    without it at update 820 (mean KL 0.03 -> 0.45 in one update, then 1-13, a ratio of 7e18
    and NaN params by update 848; RESULTS.md, issue 26). `inf` (or None): every step is taken."""
    normalize_advantages: bool = True
    advantage_std_caps: tuple[float, float] | None = None
    """The sparse and regularization heads' advantage std, at most these multiples of the shaping
    head's, per minibatch: a louder head is scaled down to its cap before the three are summed
    (and the sum normalised as ever); a quieter one is left as it is, never scaled up. None (the
    paper's and rsl_rl's way) sums the heads as they come; `inf` leaves that head alone. Summed
    as they come, a catch worth more than the chase it ends swamps the chase's dense signal:
    catch 5000 (100 an event) left the predator standing on both seeds, 1500 on one of two
    (RESULTS.md, issue 26, sets i and j). Normalising each head to unit std instead (multi-critic
    PPO) also scales a nearly silent head's noise up to the chase's weight; a cap only ever turns
    a head down.
    Each head's raw advantage std is logged either way (`ppo/advantage_std/<head>`)."""
    behaviour_weight_cap: float = 2.0
    """Off-policy data only: the cap on each sample's pi_proximal / pi_behaviour weight (the
    decoupled objective above), so a few samples the learner has moved far from cannot dominate
    a minibatch. On-policy data has weight 1."""
    max_action_std: float | None = 1.2
    """Upper bound on the policy's action std, kept by projecting the learned log-std after every
    optimiser step (so the policy gradient can still lower it); 1.2 is the std a policy starts at
    (sim.networks.INIT_STD). The env clips actions to [-1, 1], where noise past the clip costs the
    reward little, and the entropy bonus alone then grows the std without bound: 1.2 -> 8-13 over
    680 vision iterations (issue 10), and in the self-play game the losing role's std climbs to
    2.4-3.0 while it stops learning to run. Capped, the prey wins 8-12% of whole episodes at
    iteration 190 (2-3% uncapped, two seeds each), and by iteration 400 both roles run and the
    prey wins 47% and 60% (RESULTS.md, issue 26). `inf` (or None) keeps the paper's unbounded
    std; a run resumed from before this default resumes capped unless it says `inf`."""

    bounds_loss_coef: float = 0.0
    """Weight of a penalty on action means past +-`bounds_loss_limit` (rl_games' `bounds_loss`,
    IsaacGymEnvs' configs: sum over dims of (|mean| - limit)^2 where positive, averaged over
    samples). The env clips actions to [-1, 1], so a mean past the clip changes nothing the robot
    does while the log-probs in PPO's ratio still move with it. In this game's policies 58-81% of
    the mean components sit past the clip, the median |mean| is 1.2-2.4 and grows with training
    (benchmarks/action_bounds.py, RESULTS.md, issue 26). 0: off (the paper's PPO has none); not
    yet chosen by a learning run."""
    bounds_loss_limit: float = 1.1
    """The soft bound of that penalty, just past the clip (rl_games' 1.1)."""

    predator: RolePPO = RolePPO()
    """[ppo.predator]: the predator's own values of the keys RolePPO names."""
    prey: RolePPO = RolePPO()
    """[ppo.prey]: the prey's own values of the keys RolePPO names."""

    def __post_init__(self):
        if self.advantage_std_caps is not None:
            caps = tuple(float(c) for c in self.advantage_std_caps)
            if len(caps) != len(VALUE_HEADS) - 1 or not all(c > 0 for c in caps):  # NaN fails c > 0
                raise ValueError(f"ppo.advantage_std_caps must be {len(VALUE_HEADS) - 1} positive multiples of the "
                                 f"shaping head's std ({', '.join(VALUE_HEADS[1:])}; inf: no cap), "
                                 f"got {self.advantage_std_caps}")
            object.__setattr__(self, "advantage_std_caps", caps)
        if not (math.isfinite(self.behaviour_weight_cap) and self.behaviour_weight_cap >= 1.0):
            raise ValueError(f"ppo.behaviour_weight_cap must be finite and >= 1, got {self.behaviour_weight_cap}")
        if not (math.isfinite(self.bounds_loss_coef) and self.bounds_loss_coef >= 0):
            raise ValueError(f"ppo.bounds_loss_coef must be finite and >= 0, got {self.bounds_loss_coef}")
        if not (math.isfinite(self.bounds_loss_limit) and self.bounds_loss_limit > 0):
            raise ValueError(f"ppo.bounds_loss_limit must be finite and positive, got {self.bounds_loss_limit}")
        if self.learning_rate_schedule not in LEARNING_RATE_SCHEDULES:
            raise ValueError(f"ppo.learning_rate_schedule must be one of {LEARNING_RATE_SCHEDULES}, "
                             f"got {self.learning_rate_schedule!r}")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"ppo.learning_rate must be finite and positive, got {self.learning_rate}")
        if not (math.isfinite(self.desired_kl) and self.desired_kl > 0):
            raise ValueError(f"ppo.desired_kl must be finite and positive, got {self.desired_kl}")
        bounds = tuple(float(b) for b in self.learning_rate_bounds)
        if len(bounds) != 2 or not (0 < bounds[0] <= bounds[1] < math.inf):  # NaN fails too
            raise ValueError(f"ppo.learning_rate_bounds must be [lowest, highest] with 0 < lowest <= highest "
                             f"(finite), got {self.learning_rate_bounds}")
        object.__setattr__(self, "learning_rate_bounds", bounds)
        if self.learning_rate_schedule == "adaptive" and not bounds[0] <= self.learning_rate <= bounds[1]:
            raise ValueError(f"ppo.learning_rate {self.learning_rate} is outside ppo.learning_rate_bounds {bounds}")
        if self.target_kl is not None and not self.target_kl > 0:
            raise ValueError(f"ppo.target_kl must be positive (inf: no early stop), got {self.target_kl}")
        if self.target_kl == math.inf:
            object.__setattr__(self, "target_kl", None)
        if self.max_action_std is not None and not self.max_action_std > 0:
            raise ValueError(f"ppo.max_action_std must be positive (inf: no cap), got {self.max_action_std}")
        if self.max_action_std == math.inf:  # TOML has no null: inf is how a profile says "no cap"
            object.__setattr__(self, "max_action_std", None)

    def for_role(self, role: str) -> PPOConfig:
        """The config one role's learner runs: the shared values with the role's own applied."""
        if role not in ROLES:
            raise ValueError(f"role must be one of {ROLES}, got {role!r}")
        own = {k: v for k, v in dataclasses.asdict(getattr(self, role)).items() if v is not None}
        return dataclasses.replace(self, predator=RolePPO(), prey=RolePPO(), **own)

    @property
    def roles_differ(self) -> bool:
        return self.for_role("predator") != self.for_role("prey")


@flax.struct.dataclass
class LearnerState:
    params: dict[str, Any]  # actor, critic, actor_normalizer, critic_normalizer
    opt_state: Any
    update_step: jax.Array  # () int32: PPO updates done (env-step counters live on the host:
    # int32 would overflow and float32 loses exactness past 2^24)
    learning_rate: jax.Array  # () float32: the rate the last step took, which the adaptive schedule
    # goes on from (PPOConfig.learning_rate_schedule)


def _learner_state_from_dict(target: LearnerState, state: dict) -> LearnerState:
    """flax's restore of a LearnerState, except that a checkpoint written before the learning
    rate was part of the state (2026-12-24) resumes at the target's, the config's, rate."""
    if "learning_rate" not in state:
        state = {**state, "learning_rate": flax.serialization.to_state_dict(target.learning_rate)}
    return target.replace(**{
        field.name: flax.serialization.from_state_dict(getattr(target, field.name), state[field.name], name=field.name)
        for field in dataclasses.fields(target)
    })


flax.serialization.register_serialization_state(
    LearnerState, lambda s: {f.name: flax.serialization.to_state_dict(getattr(s, f.name)) for f in dataclasses.fields(s)},
    _learner_state_from_dict, override=True)


class Batch(NamedTuple):
    """A flat PPO batch; every array has a leading [N] axis."""

    actor_obs: jax.Array
    critic_obs: jax.Array
    action: jax.Array
    behaviour_log_prob: jax.Array
    advantage: jax.Array  # [N, 3] per value head: see combine_advantages
    returns: jax.Array  # [N, 3]
    proximal_log_prob: jax.Array | None = None  # [N] under the params the update starts from;
    # None: on-policy, the behaviour policy is the proximal one


def make_optimizer(cfg: PPOConfig):
    """Clip by global norm, then Adam. Under the adaptive schedule Adam's direction comes at rate
    1 and `update_minibatch` scales it by the state's rate (the same optimiser state either way,
    so a run may change schedule on resume)."""
    rate = cfg.learning_rate if cfg.learning_rate_schedule == "fixed" else 1.0
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(rate))


def adapt_learning_rate(rate: jax.Array, kl: jax.Array, cfg: PPOConfig) -> jax.Array:
    """rsl_rl's KL-adaptive step (PPOConfig.learning_rate_schedule): the next minibatch's rate
    from this one's approx KL, measured before its step."""
    lowest, highest = cfg.learning_rate_bounds
    rate = jnp.where(kl > 2.0 * cfg.desired_kl, jnp.maximum(rate / 1.5, lowest), rate)
    return jnp.where((kl < 0.5 * cfg.desired_kl) & (kl > 0.0), jnp.minimum(rate * 1.5, highest), rate)


def init_learner(networks: PolicyNetworks, cfg: PPOConfig, key) -> LearnerState:
    params = networks.init(key)
    trainable = {"actor": params["actor"], "critic": params["critic"]}
    return LearnerState(
        params=params,
        opt_state=make_optimizer(cfg).init(trainable),
        update_step=jnp.zeros((), jnp.int32),
        learning_rate=jnp.asarray(cfg.learning_rate, jnp.float32),
    )


def compute_gae(rewards, values, next_values, terminated, done, gamma, gae_lambda):
    """Generalised advantage estimation, per value head.

    Shapes: rewards, values, next_values [T, B, H]; terminated, done [T, B].
    `next_values[t]` is the value of the state step t reached: V(s_{t+1}) while the episode
    goes on, V(final state) where it was truncated (a timeout bootstraps), anything where it
    terminated (masked out by `terminated`). `done` = terminated | truncated cuts the recursion
    at episode boundaries.
    Returns (advantages [T, B, H], returns [T, B, H]).
    """
    not_terminated = (1.0 - terminated)[..., None]
    not_done = (1.0 - done)[..., None]
    deltas = rewards + gamma * not_terminated * next_values - values

    def backwards(carry, xs):
        delta, continues = xs
        advantage = delta + gamma * gae_lambda * continues * carry
        return advantage, advantage

    _, advantages = jax.lax.scan(
        backwards, jnp.zeros_like(deltas[0]), (deltas, not_done), reverse=True
    )
    return advantages, advantages + values


MAX_LOG_RATIO = 20.0
"""The bound on log(pi / pi_anchor) in the surrogate (see ppo_loss)."""


def ppo_loss(trainable, params, networks: PolicyNetworks, batch: Batch, cfg: PPOConfig):
    """-> (loss, metrics). `trainable` holds the actor and critic weights being differentiated."""
    p = {**params, **trainable}
    mean, log_std = networks.distribution(p, batch.actor_obs)
    log_prob = gaussian_log_prob(batch.action, mean, log_std)
    if batch.proximal_log_prob is None:  # on-policy
        anchor, weight = batch.behaviour_log_prob, jnp.ones_like(log_prob)
    else:  # decoupled: the trust region around the proximal policy, the lag corrected by the weight
        anchor = batch.proximal_log_prob
        weight = jnp.minimum(jnp.exp(anchor - batch.behaviour_log_prob), cfg.behaviour_weight_cap)
    # A sample the policy has made e^20 times likelier is far outside any trust region; bounding
    # the exponent keeps its ratio (and the loss) finite where float32 would overflow at e^88.
    log_ratio = jnp.minimum(log_prob - anchor, MAX_LOG_RATIO)
    ratio = jnp.exp(log_ratio)
    advantage = combine_advantages(batch.advantage, cfg)
    surrogate = jnp.minimum(
        ratio * advantage, jnp.clip(ratio, 1.0 - cfg.clip_ratio, 1.0 + cfg.clip_ratio) * advantage
    )
    policy_loss = -(weight * surrogate).mean()
    values = networks.value(p, batch.critic_obs)
    value_loss = 0.5 * jnp.sum(jnp.square(values - batch.returns), axis=-1).mean()
    entropy = gaussian_entropy(log_std).mean()
    bounds_loss = jnp.sum(jnp.square(jnp.maximum(jnp.abs(mean) - cfg.bounds_loss_limit, 0.0)), axis=-1).mean()
    loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy
    if cfg.bounds_loss_coef:
        loss = loss + cfg.bounds_loss_coef * bounds_loss
    metrics = {
        "loss/policy": policy_loss,
        "loss/value": value_loss,
        "loss/entropy": entropy,
        "loss/bounds": bounds_loss,
        "ppo/mean_past_1": jnp.mean(jnp.abs(mean) > 1.0),  # the share of mean components past the env's clip
        "ppo/approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
        "ppo/clip_fraction": jnp.mean(jnp.abs(ratio - 1.0) > cfg.clip_ratio),
        "ppo/ratio_mean": ratio.mean(),
        "ppo/action_std": jnp.exp(log_std).mean(),
    }
    for head, std in zip(VALUE_HEADS, batch.advantage.std(axis=0)):  # each head's scale, before any normalisation
        metrics[f"ppo/advantage_std/{head}"] = std
    if batch.proximal_log_prob is not None:  # how far the behaviour policy lags: 0 on fresh data
        behaviour_log_ratio = batch.proximal_log_prob - batch.behaviour_log_prob
        metrics["ppo/behaviour_kl"] = jnp.mean(jnp.expm1(behaviour_log_ratio) - behaviour_log_ratio)
        metrics["ppo/behaviour_weight_capped"] = jnp.mean(behaviour_log_ratio > math.log(cfg.behaviour_weight_cap))
    return loss, metrics


def combine_advantages(advantage: jax.Array, cfg: PPOConfig) -> jax.Array:
    """A minibatch's advantages, [N, H] per value head -> the [N] one PPO's surrogate uses: the
    heads summed (each louder than `cfg.advantage_std_caps` allows first scaled down to its cap),
    then normalised where `cfg.normalize_advantages`."""
    if cfg.advantage_std_caps is not None:
        std = advantage.std(axis=0)
        caps = jnp.asarray(cfg.advantage_std_caps, advantage.dtype)
        scale = jnp.where(jnp.isinf(caps), 1.0, jnp.minimum(1.0, caps * std[0] / jnp.maximum(std[1:], 1e-8)))
        advantage = advantage * jnp.concatenate([jnp.ones((1,), advantage.dtype), scale])
    advantage = advantage.sum(-1)
    if cfg.normalize_advantages:
        advantage = (advantage - advantage.mean()) / (advantage.std() + 1e-8)
    return advantage


def update_minibatch(state: LearnerState, batch: Batch, networks: PolicyNetworks, cfg: PPOConfig):
    trainable = {"actor": state.params["actor"], "critic": state.params["critic"]}
    (_, metrics), grads = jax.value_and_grad(ppo_loss, has_aux=True)(
        trainable, state.params, networks, batch, cfg
    )
    updates, opt_state = make_optimizer(cfg).update(grads, state.opt_state, trainable)
    if cfg.learning_rate_schedule == "adaptive":
        rate = adapt_learning_rate(state.learning_rate, metrics["ppo/approx_kl"], cfg)
        updates = jax.tree_util.tree_map(lambda u: u * rate.astype(u.dtype), updates)
    else:  # the config's rate, also where a resumed checkpoint's differs
        rate = jnp.asarray(cfg.learning_rate, jnp.float32)
    trainable = optax.apply_updates(trainable, updates)
    if cfg.max_action_std is not None:
        trainable["actor"] = cap_log_std(trainable["actor"], math.log(cfg.max_action_std))
    metrics["ppo/grad_norm"] = optax.tree_utils.tree_norm(grads)
    metrics["ppo/learning_rate"] = rate
    return state.replace(params={**state.params, **trainable}, opt_state=opt_state, learning_rate=rate), metrics


def cap_log_std(actor_params, log_max: float):
    """The actor's params with its learned log-std projected onto (-inf, log_max]."""
    return jax.tree_util.tree_map_with_path(
        lambda path, x: jnp.minimum(x, log_max) if getattr(path[-1], "key", None) == "log_std" else x,
        actor_params,
    )


def update_epoch(state: LearnerState, stopped, batch: Batch, key, networks: PolicyNetworks, cfg: PPOConfig):
    """One pass over the batch in `cfg.minibatches` shuffled minibatches -> ((state, stopped),
    metrics). `stopped`: the update has passed `cfg.target_kl`, and its state stays as it is."""
    n = batch.advantage.shape[0]
    permutation = jax.random.permutation(key, n)
    minibatches = jax.tree_util.tree_map(
        lambda x: x[permutation].reshape((cfg.minibatches, -1) + x.shape[1:]), batch
    )

    def body(carry, mb):
        s, stopped = carry
        stepped, metrics = update_minibatch(s, mb, networks, cfg)
        if cfg.target_kl is not None:  # the KL in `metrics` is this minibatch's before its step
            stopped = stopped | (metrics["ppo/approx_kl"] > cfg.target_kl)
        metrics["ppo/steps_taken"] = 1.0 - stopped.astype(jnp.float32)
        # A stopped update takes no step, but its rate still answers the KL it has reached.
        return (_keep_if(stopped, s.replace(learning_rate=stepped.learning_rate), stepped), stopped), metrics

    return jax.lax.scan(body, (state, stopped), minibatches)


def _keep_if(keep, old, new):
    """`old` where the scalar `keep` holds, else `new`, leaf by leaf (jit- and vmap-safe)."""
    return jax.tree_util.tree_map(lambda o, n: jnp.where(keep, o, n), old, new)


def all_finite(tree) -> jax.Array:
    """Every inexact leaf of `tree` is finite: a scalar bool (jit-safe)."""
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)
              if jnp.issubdtype(jnp.asarray(x).dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.bool_(True)


def make_batch(state: LearnerState, networks: PolicyNetworks, traj, terminated, truncated, cfg: PPOConfig,
               on_policy: bool = False) -> Batch:
    """A role's trajectory ([T, B]) -> the flat PPO batch, with advantages from the current critic
    (and, unless `on_policy`, the proximal log-probs under the current actor)."""
    params = jax.lax.stop_gradient(state.params)
    values = networks.value(params, traj.critic_obs)  # [T, B, 3]
    bootstrap = networks.value(params, traj.bootstrap_critic_obs)  # [B, 3]
    next_obs_values = jnp.concatenate([values[1:], bootstrap[None]], axis=0)
    final_values = networks.value(params, traj.final_critic_obs)
    next_values = jnp.where(truncated[..., None] > 0, final_values, next_obs_values)
    done = jnp.maximum(terminated, truncated)
    advantages, returns = compute_gae(
        traj.reward, values, next_values, terminated, done, cfg.gamma, cfg.gae_lambda
    )
    flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731
    proximal = None
    if not on_policy:
        mean, log_std = networks.distribution(params, traj.actor_obs)
        proximal = flat(gaussian_log_prob(traj.action, mean, log_std))
    return Batch(
        actor_obs=flat(traj.actor_obs),
        critic_obs=flat(traj.critic_obs),
        action=flat(traj.action),
        behaviour_log_prob=flat(traj.log_prob),
        advantage=flat(advantages),
        returns=flat(returns),
        proximal_log_prob=proximal,
    )


def update(state: LearnerState, networks: PolicyNetworks, traj, terminated, truncated, key, cfg: PPOConfig,
           on_policy: bool = False):
    """One PPO update on a role's trajectory -> (state, metrics averaged over minibatches).
    `on_policy`: the trajectory was acted with exactly these params (the fused trainer), so
    the behaviour policy is the proximal one; otherwise the decoupled objective."""
    batch = make_batch(state, networks, traj, terminated, truncated, cfg, on_policy)
    n = batch.advantage.shape[0]
    if n % cfg.minibatches:
        raise ValueError(f"batch of {n} agent-steps does not split into {cfg.minibatches} minibatches")

    def epoch(carry, k):
        s, stopped = carry
        return update_epoch(s, stopped, batch, k, networks, cfg)

    before = state
    (state, stopped), metrics = jax.lax.scan(epoch, (state, jnp.bool_(False)), jax.random.split(key, cfg.epochs))
    metrics = jax.tree_util.tree_map(jnp.mean, metrics)
    metrics["ppo/early_stopped"] = stopped.astype(jnp.float32)
    params = dict(state.params)
    params["actor_normalizer"] = update_normalizer(params["actor_normalizer"], traj.actor_obs)
    params["critic_normalizer"] = update_normalizer(params["critic_normalizer"], traj.critic_obs)
    metrics["value/mean_return"] = batch.returns.sum(-1).mean()
    metrics["value/explained_variance"] = _explained_variance(state, networks, batch)  # after SGD
    state = state.replace(params=params, update_step=state.update_step + 1)
    # An update that left a NaN or inf anywhere (params, normaliser, optimiser moments) is
    # dropped whole: the state stays as it came, and `ppo/rejected_non_finite` says so. The
    # caller decides what else to skip (the learner service publishes nothing for it).
    finite = all_finite((state.params, state.opt_state))
    metrics["ppo/rejected_non_finite"] = 1.0 - finite.astype(jnp.float32)
    return _keep_if(~finite, before, state), metrics


def _explained_variance(state, networks, batch):
    values = networks.value(state.params, batch.critic_obs).sum(-1)
    returns = batch.returns.sum(-1)
    return 1.0 - jnp.var(returns - values) / (jnp.var(returns) + 1e-8)
