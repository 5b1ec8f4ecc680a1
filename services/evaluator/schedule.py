"""Which cells of the predator x prey matrix the evaluator plays next (pure, tested).

A round is a fixed number of cells, each played for the same number of episodes in one batch.
Order of preference:

1. A checkpoint with no evaluation games yet first plays a spread of the other role's
   checkpoints: `spread` of them evenly spaced by learner step, always the oldest and the newest.
2. Then the cells whose games would shrink rating uncertainty most: for cell (i, j) with
   Var(a_i - b_j) ~ se_i^2 + se_j^2 = v and per-game information w = p (1 - p) at the current
   p = sigmoid(a_i - b_j), m more games reduce that variance by v^2 m w / (1 + v m w) (one
   Bayesian update of a Gaussian). With `cell_choice = "fewest_games"`, simply the cells with the
   fewest games. Ties go to fewer games, then to newer checkpoints.

A cell that has `max_games` episodes (when > 0) is full and never chosen again: once every cell
is full the evaluator idles until a new checkpoint arrives, and the card goes to the actors.
"""

from __future__ import annotations

import numpy as np

from services.evaluator.ratings import BradleyTerry

CELL_CHOICES = ("uncertainty", "fewest_games")


def spread_indices(n: int, k: int) -> list[int]:
    """k indices evenly spread over range(n), always including 0 and n - 1 (fewer if n < k)."""
    if n <= 0 or k <= 0:
        return []
    if k >= n:
        return list(range(n))
    if k == 1:
        return [n - 1]
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, k)})


def uncertainty_gain(bt: BradleyTerry, episodes: int) -> np.ndarray:
    """[P, Q] reduction of Var(a_i - b_j) from `episodes` more games of cell (i, j)."""
    var = bt.predator_se[:, None] ** 2 + bt.prey_se[None, :] ** 2
    p = 1.0 / (1.0 + np.exp(-(bt.predator[:, None] - bt.prey[None, :])))
    info = episodes * p * (1.0 - p)
    return var * var * info / (1.0 + var * info)


def choose_cells(games: np.ndarray, cells: int, episodes_per_cell: int, spread: int = 4,
                 bt: BradleyTerry | None = None, cell_choice: str = "uncertainty",
                 max_games: int = 0) -> list[tuple[int, int]]:
    """-> up to `cells` distinct (predator index, prey index) pairs; [] when every cell is full.

    games[i, j]: evaluation episodes played so far between predator i and prey j (rows and
    columns ordered oldest to newest). `bt` must match games' shape when given."""
    if cell_choice not in CELL_CHOICES:
        raise ValueError(f"cell_choice must be one of {CELL_CHOICES}, got {cell_choice!r}")
    games = np.asarray(games)
    P, Q = games.shape
    chosen: list[tuple[int, int]] = []
    taken = (games >= max_games) if max_games > 0 else np.zeros((P, Q), bool)  # full cells count as taken

    def take(i, j):
        if len(chosen) < cells and not taken[i, j]:
            taken[i, j] = True
            chosen.append((int(i), int(j)))

    # 1. new checkpoints, newest first, each against a spread of the other role
    new_predators = [i for i in range(P) if games[i].sum() == 0]
    new_preys = [j for j in range(Q) if games[:, j].sum() == 0]
    queue = [("predator", i) for i in new_predators] + [("prey", j) for j in new_preys]
    queue.sort(key=lambda item: -(item[1] / max(1, (P if item[0] == "predator" else Q) - 1)))
    for role, idx in queue:
        others = spread_indices(Q if role == "predator" else P, spread)
        for other in others[::-1]:  # newest opponents first
            take(*((idx, other) if role == "predator" else (other, idx)))
    if len(chosen) >= cells:
        return chosen

    # 2. the most informative (or least played) of the rest
    if cell_choice == "uncertainty" and bt is not None:
        if bt.predator.shape != (P,) or bt.prey.shape != (Q,):
            raise ValueError("ratings do not match the matrix")
        score = uncertainty_gain(bt, episodes_per_cell)
    else:
        score = -games.astype(float)
    ii, jj = np.meshgrid(np.arange(P), np.arange(Q), indexing="ij")
    # lexsort: last key is primary -> score desc, then fewer games, then newer checkpoints
    order = np.lexsort(((-(ii + jj)).ravel(), games.ravel(), -score.ravel()))
    for flat in order:
        if len(chosen) >= cells:
            break
        take(ii.ravel()[flat], jj.ravel()[flat])
    return chosen
