"""The promotion-only terrain curriculum (paper §4 "Training Curriculum").

One level cap for all envs (a difficulty band): resets draw layouts at the cap or below it
(`ConstrainedConfig.current_level_fraction`). Episodes that end on a layout *at* the cap are
pooled; once `min_episodes` of them have been seen since the last decision, the cap is
promoted when all of these pass, and otherwise the pool starts again:

- locomotion success (1 - falls / episodes) >= min_locomotion_success,
- the prey win rate over decided episodes within [min_prey_win_rate, max_prey_win_rate]
  (neither side has collapsed),
- each role's mean per-step speed reward (the instinct shaping term) >= min_speed_reward.

The cap is never lowered, also not across a restart: its state goes into every checkpoint.
The trainer feeds it the `cap/...` statistics of `sim.rollout.rollout_stats`.
"""

from __future__ import annotations

from typing import Any

from sim import outcome
from sim.scene import ROLES
from sim.terrain.config import CurriculumConfig


OUTCOMES = outcome.COLUMNS


class Curriculum:
    """Host-side state: the level cap and the pool of cap-level episodes since the last decision."""

    def __init__(self, cfg: CurriculumConfig, num_levels: int, level: int = 0):
        if not 0 <= level < num_levels:
            raise ValueError(f"curriculum level {level} outside [0, {num_levels - 1}]")
        self.cfg = cfg
        self.num_levels = num_levels
        self.level = level
        self.promotions = 0
        self._reset_pool()

    def _reset_pool(self):
        self.pool = {o: 0.0 for o in OUTCOMES}
        self.pool_steps = 0.0
        self.pool_speed = {role: 0.0 for role in ROLES}

    def observe(self, stats: dict[str, float]) -> bool:
        """Adds one rollout's cap-level statistics; returns True when the cap was promoted."""
        if not self.cfg.enabled or self.level >= self.num_levels - 1:
            return False
        for o in OUTCOMES:
            self.pool[o] += float(stats.get(f"cap/episodes/{o}", 0.0))
        steps = float(stats.get("cap/steps", 0.0))
        self.pool_steps += steps
        for role in ROLES:
            self.pool_speed[role] += steps * float(stats.get(f"cap/reward/{role}/shaping", 0.0))
        episodes = sum(self.pool.values())
        if episodes < self.cfg.min_episodes:
            return False
        verdict = self.passes()
        self._reset_pool()
        if verdict:
            self.level += 1
            self.promotions += 1
        return verdict

    def pool_summary(self) -> dict[str, float]:
        episodes = sum(self.pool.values())
        falls = outcome.falls(self.pool)
        decided = outcome.decided(self.pool)
        return {
            "episodes": episodes,
            "locomotion_success": 1.0 - falls / episodes if episodes else float("nan"),
            "prey_win_rate": outcome.prey_wins(self.pool) / decided if decided else float("nan"),
            **{f"speed_reward/{r}": self.pool_speed[r] / self.pool_steps if self.pool_steps else float("nan") for r in ROLES},
        }

    def passes(self) -> bool:
        s, c = self.pool_summary(), self.cfg
        return (
            s["locomotion_success"] >= c.min_locomotion_success
            and c.min_prey_win_rate <= s["prey_win_rate"] <= c.max_prey_win_rate
            and all(s[f"speed_reward/{r}"] >= c.min_speed_reward for r in ROLES)
        )

    def state_dict(self) -> dict[str, Any]:
        return {"level": self.level, "promotions": self.promotions}

    def load_state_dict(self, state: dict[str, Any]):
        # max(): a restored cap can only keep or raise the current one (never demote).
        self.level = max(self.level, min(int(state["level"]), self.num_levels - 1))
        self.promotions = int(state.get("promotions", 0))
