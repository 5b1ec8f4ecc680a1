"""Opponents for a learning role: same-era, PFSP over the other role's checkpoints, Nash mixture.

The learner's win rate x against opponent j pools the results (evaluation and training) of its
own checkpoints against j, each weighted by `decay ** age` where age counts how many newer own
checkpoints exist (the latest has weight 1), plus `prior_games` pseudo-games at x = 0.5 so an
unplayed opponent reads as even. PFSP weights are `ratings.pfsp_weights` of those x. The
mixture's parts (`same_era`, `pfsp`, `nash`) are renormalised over the parts that exist: with no
checkpoint of the other role there is only same-era; with no ratings yet, no Nash part.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import numpy as np

from services.common.keys import LATEST, SAME_ERA
from services.evaluator.ratings import pfsp_weights
from sim import outcome as outcomes

PFSP_MODES = ("hard", "even")


@dataclasses.dataclass(frozen=True)
class MatchmakingConfig:
    same_era: float = 0.5
    """Share of assignments that are latest vs latest (both roles learn)."""
    pfsp: float = 0.3
    """Share drawn by PFSP over the other role's checkpoints."""
    nash: float = 0.2
    """Share drawn from the other role's Nash mixture."""
    pfsp_mode: str = "hard"
    """hard: (1-x)^2 (opponents the learner loses to); even: x(1-x) (the close ones)."""
    decay: float = 0.7
    """Weight of a result per newer checkpoint of the learner since it was played."""
    prior_games: float = 1.0
    """Pseudo-games at win rate 0.5 added to every opponent."""
    refresh_s: float = 5.0
    """How often the evaluator re-reads checkpoints and results for matchmaking."""

    def __post_init__(self):
        for name in ("same_era", "pfsp", "nash", "prior_games"):
            if getattr(self, name) < 0:
                raise ValueError(f"matchmaking.{name} must be >= 0")
        if self.same_era + self.pfsp + self.nash <= 0:
            raise ValueError("matchmaking: same_era + pfsp + nash must be > 0")
        if self.pfsp_mode not in PFSP_MODES:
            raise ValueError(f"matchmaking.pfsp_mode must be one of {PFSP_MODES}, got {self.pfsp_mode!r}")
        if not 0.0 < self.decay <= 1.0:
            raise ValueError("matchmaking.decay must be in (0, 1]")


def learner_win_rates(role: str, own: Sequence[str], opponents: Sequence[str], cells: Sequence[Sequence[Any]],
                      decay: float, prior_games: float) -> tuple[np.ndarray, np.ndarray]:
    """-> (x [n_opponents], weighted decided games [n_opponents]) for the learner of `role`.

    own / opponents: checkpoint ids oldest to newest; cells: league_db matrix rows
    (`sim.outcome.Cell`: both checkpoints, the outcome counts, episodes)."""
    age = {ckpt: len(own) - 1 - k for k, ckpt in enumerate(own)}
    column = {ckpt: k for k, ckpt in enumerate(opponents)}
    wins = np.zeros(len(opponents))
    games = np.zeros(len(opponents))
    for cell in outcomes.cells(cells):
        mine, theirs = (cell.predator, cell.prey) if role == "predator" else (cell.prey, cell.predator)
        if mine not in age or theirs not in column:
            continue
        w = decay ** age[mine]
        wins[column[theirs]] += w * outcomes.wins_of(role, cell)
        games[column[theirs]] += w * outcomes.decided(cell)  # falls are not game results
    x = (wins + 0.5 * prior_games) / np.maximum(games + prior_games, 1e-12)
    return x, games


def opponent_distribution(role: str, own: Sequence[str], opponents: Sequence[str], cells: Sequence[Sequence[Any]],
                          nash_mixture: dict[str, float] | None, cfg: MatchmakingConfig) -> list[dict[str, Any]]:
    """-> [{opponent, kind, probability}] summing to 1; `opponent` is LATEST or a checkpoint id."""
    parts = {"same_era": cfg.same_era}
    if opponents:
        parts["pfsp"] = cfg.pfsp
        mixture = {k: v for k, v in (nash_mixture or {}).items() if k in set(opponents) and v > 0}
        if mixture:
            parts["nash"] = cfg.nash
    total = sum(parts.values())
    if total <= 0:  # e.g. same_era 0 and no checkpoints yet: nothing else exists
        return [{"opponent": LATEST, "kind": SAME_ERA, "probability": 1.0}]
    out = []
    if parts["same_era"] > 0:
        out.append({"opponent": LATEST, "kind": SAME_ERA, "probability": parts["same_era"] / total})
    if parts.get("pfsp", 0) > 0:
        x, _ = learner_win_rates(role, own, opponents, cells, cfg.decay, cfg.prior_games)
        for ckpt, w, rate in zip(opponents, pfsp_weights(x, cfg.pfsp_mode), x):
            if w > 0:
                out.append({"opponent": ckpt, "kind": "pfsp", "probability": parts["pfsp"] / total * float(w),
                            "win_rate": float(rate)})
    if parts.get("nash", 0) > 0:
        norm = sum(mixture.values())
        for ckpt, w in mixture.items():
            out.append({"opponent": ckpt, "kind": "nash", "probability": parts["nash"] / total * w / norm})
    return out


def sample(distribution: list[dict[str, Any]], rng: np.random.Generator) -> dict[str, Any]:
    p = np.array([d["probability"] for d in distribution])
    return distribution[int(rng.choice(len(distribution), p=p / p.sum()))]
