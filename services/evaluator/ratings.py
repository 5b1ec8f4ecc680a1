"""Ratings of the bipartite league: Bradley-Terry MLE, online Elo, the Nash value, PFSP weights.

The matrix is predator checkpoints x prey checkpoints; cell (i, j) holds predator wins w_ij
(captures) and decided games n_ij (captures + safe-zone + timeouts; falls are excluded, they
are locomotion failures, not game results).

- Bradley-Terry: P(predator i beats prey j) = sigmoid(a_i - b_j). Only differences are
  identified, so the gauge is fixed by mean(a) + mean(b) = 0. Standard errors from the inverse
  Fisher information in that gauge. A small Gaussian prior (ridge, `prior_var`) keeps ratings
  finite for checkpoints that won or lost everything.
- Elo: the online rating the dashboards plot as live curves.
- Nash: the value and optimal mixtures of the zero-sum game with payoff = predator win rate
  (linear programming); the value is the league-balance number (0.5 = balanced).
- PFSP: opponent weights (1-x)^2 ("hard") or x(1-x) ("even") on the learner's win rate x,
  normalised on their sum, uniform when that sum is ~0.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import optimize

from sim import outcome as outcomes


@dataclasses.dataclass
class BradleyTerry:
    predator: np.ndarray  # [P] ratings a_i
    prey: np.ndarray  # [Q] ratings b_j
    predator_se: np.ndarray  # [P]
    prey_se: np.ndarray  # [Q]


def bradley_terry(wins: np.ndarray, games: np.ndarray, prior_var: float = 100.0, iterations: int = 100) -> BradleyTerry:
    """MLE (MAP with a weak N(0, prior_var) prior) of bipartite Bradley-Terry ratings by Newton."""
    wins = np.asarray(wins, float)
    games = np.asarray(games, float)
    if wins.shape != games.shape or wins.ndim != 2:
        raise ValueError("wins and games must be matrices of the same shape")
    if np.any(wins < 0) or np.any(wins > games):
        raise ValueError("need 0 <= wins <= games in every cell")
    P, Q = wins.shape
    theta = np.zeros(P + Q)  # [a; b]

    def grad_hess(theta):
        a, b = theta[:P], theta[P:]
        p = 1.0 / (1.0 + np.exp(-(a[:, None] - b[None, :])))
        resid = wins - games * p  # d loglik / d (a_i - b_j)
        g = np.concatenate([resid.sum(1), -resid.sum(0)]) - theta / prior_var
        w = games * p * (1 - p)
        h = np.zeros((P + Q, P + Q))
        h[np.arange(P), np.arange(P)] = w.sum(1)
        h[P + np.arange(Q), P + np.arange(Q)] = w.sum(0)
        h[:P, P:] = -w
        h[P:, :P] = -w.T
        return g, h + np.eye(P + Q) / prior_var  # h: Fisher information (negative Hessian)

    for _ in range(iterations):
        g, h = grad_hess(theta)
        step = np.linalg.solve(h, g)
        theta = theta + step
        if np.max(np.abs(step)) < 1e-10:
            break
    shift = theta.mean()  # gauge: mean of all ratings 0 (differences unchanged)
    _, h = grad_hess(theta)
    cov = np.linalg.inv(h)
    # Covariance of the gauge-fixed ratings: project out the common shift.
    centre = np.eye(P + Q) - np.ones((P + Q, P + Q)) / (P + Q)
    cov = centre @ cov @ centre.T
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    theta = theta - shift
    return BradleyTerry(theta[:P], theta[P:], se[:P], se[P:])


def elo_update(predator: float, prey: float, predator_won: float, k: float = 16.0) -> tuple[float, float]:
    """One game (predator_won in [0, 1]) on the 400-point logistic Elo scale."""
    expected = 1.0 / (1.0 + 10 ** ((prey - predator) / 400.0))
    delta = k * (predator_won - expected)
    return predator + delta, prey - delta


@dataclasses.dataclass
class Nash:
    value: float  # predator's equilibrium win rate
    predator: np.ndarray  # [P] mixture
    prey: np.ndarray  # [Q] mixture


def _maximin(payoff: np.ndarray) -> tuple[float, np.ndarray]:
    """max_x min_j x^T A e_j over the simplex, by linear programming."""
    P, Q = payoff.shape
    # variables [x (P), v]; maximise v  s.t.  v - x^T A[:, j] <= 0, sum x = 1, x >= 0
    c = np.zeros(P + 1)
    c[-1] = -1.0
    a_ub = np.hstack([-payoff.T, np.ones((Q, 1))])
    a_eq = np.concatenate([np.ones(P), [0.0]])[None]
    res = optimize.linprog(c, A_ub=a_ub, b_ub=np.zeros(Q), A_eq=a_eq, b_eq=[1.0],
                           bounds=[(0, None)] * P + [(None, None)], method="highs")
    if not res.success:
        raise RuntimeError(f"Nash LP failed: {res.message}")
    x = np.maximum(res.x[:P], 0.0)
    return float(res.x[-1]), x / x.sum()


def nash(payoff: np.ndarray) -> Nash:
    """payoff[i, j] = P(predator i beats prey j); the prey's payoff is 1 - payoff."""
    payoff = np.asarray(payoff, float)
    value, predator = _maximin(payoff)
    _, prey = _maximin(1.0 - payoff.T)
    return Nash(float(np.clip(value, 0.0, 1.0)) + 0.0, predator, prey)  # LP round-off can leave -1e-12


def pfsp_weights(win_rates: np.ndarray, mode: str = "hard", eps: float = 1e-8) -> np.ndarray:
    """Opponent sampling weights from the learner's win rate x against each opponent."""
    x = np.clip(np.asarray(win_rates, float), 0.0, 1.0)
    if mode == "hard":
        w = (1.0 - x) ** 2
    elif mode == "even":
        w = x * (1.0 - x)
    else:
        raise ValueError(f"PFSP mode must be hard or even, got {mode!r}")
    total = w.sum()
    if total < eps:
        return np.full_like(x, 1.0 / len(x))
    return w / total


def matrix_counts(predators: list[str], preys: list[str], cells) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """league_db matrix rows -> (predator wins, decided games, all episodes), each [P, Q]."""
    row = {c: i for i, c in enumerate(predators)}
    col = {c: j for j, c in enumerate(preys)}
    wins, decided, episodes = (np.zeros((len(predators), len(preys))) for _ in range(3))
    for cell in outcomes.cells(cells):
        if cell.predator in row and cell.prey in col:
            i, j = row[cell.predator], col[cell.prey]
            wins[i, j] += outcomes.predator_wins(cell)
            decided[i, j] += outcomes.decided(cell)
            episodes[i, j] += cell.episodes
    return wins, decided, episodes


def payoff_matrix(wins: np.ndarray, decided: np.ndarray, bt: BradleyTerry) -> np.ndarray:
    """P(predator i beats prey j): the observed rate where the cell has decided games, the
    Bradley-Terry prediction where it has none (so the Nash LP sees every pair)."""
    predicted = 1.0 / (1.0 + np.exp(-(bt.predator[:, None] - bt.prey[None, :])))
    return np.where(decided > 0, wins / np.maximum(decided, 1), predicted)
