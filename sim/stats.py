"""Pooling per-rollout statistics into log lines, and the headline rates (JAX-free).

A rollout's statistics (`sim.rollout.rollout_stats`: outcome counts, speeds, reward-term means,
the curriculum's `cap/...` figures) are pooled over a log window: counts add, cap means weigh by
their rollout's cap steps, every other scalar is averaged. The fused trainer pools its iterations
this way; a learner service pools the rollouts of its batches (sent in each trajectory's meta).
"""

from __future__ import annotations

from typing import Any

from sim.outcome import DECIDED, FALLS, PREY_WINS


def _is_count(key: str) -> bool:
    return key.startswith(("episodes/", "cap/episodes/")) or key == "cap/steps"


def _is_cap_mean(key: str) -> bool:
    """A per-step mean over the `cap/steps` of one rollout (the curriculum's speed reward)."""
    return key.startswith("cap/reward/")


def window_sum(total: dict[str, Any] | None, metrics: dict[str, Any]) -> dict[str, Any]:
    """Adds one iteration's metrics to the log window's running sums (arrays or floats): counts
    add, cap means add weighted by their rollout's cap steps, every other scalar adds for its
    mean. So a logged line and the curriculum see every rollout since the last line, not only
    the last one (which may or may not hold the burst of lanes that time out together)."""
    weighted = {k: v * metrics["cap/steps"] if _is_cap_mean(k) else v for k, v in metrics.items()}
    return weighted if total is None else {k: total[k] + weighted[k] for k in weighted}


def window_mean(total: dict[str, float], iterations: int) -> dict[str, float]:
    """The log window's sums -> counts over the window, cap means over its cap steps, and every
    other scalar's mean over its iterations (host side, after device_get)."""
    cap_steps = max(total.get("cap/steps", 0.0), 1.0)
    return {k: v if _is_count(k) else v / cap_steps if _is_cap_mean(k) else v / iterations
            for k, v in total.items()}


def summarize(stats: dict[str, float]) -> dict[str, float]:
    """Adds the headline rates: falls over all ended episodes; prey wins over non-fall ones."""
    count = lambda outcomes: sum(stats[f"episodes/{o.name.lower()}"] for o in outcomes)  # noqa: E731
    episodes, falls, decided = count(FALLS + DECIDED), count(FALLS), count(DECIDED)
    out = dict(stats)
    out["episodes"] = episodes
    out["locomotion_failure_rate"] = falls / episodes if episodes else float("nan")
    out["prey_win_rate"] = count(PREY_WINS) / decided if decided else float("nan")
    return out
