"""Cell choice: new checkpoints first against a spread; then uncertainty (or fewest games)."""

import numpy as np
import pytest

from services.evaluator.ratings import bradley_terry
from services.evaluator.schedule import choose_cells, spread_indices, uncertainty_gain


def test_spread_always_holds_the_oldest_and_the_newest():
    assert spread_indices(10, 4) == [0, 3, 6, 9]
    assert spread_indices(3, 5) == [0, 1, 2]
    assert spread_indices(7, 1) == [6]
    assert spread_indices(0, 3) == []


def test_a_new_checkpoint_is_scheduled_before_anything_else():
    games = np.full((4, 5), 50)
    games[3] = 0  # predator 3 is new
    bt = bradley_terry(games // 2, games)
    cells = choose_cells(games, cells=3, episodes_per_cell=16, spread=3, bt=bt)
    assert cells == [(3, 4), (3, 2), (3, 0)]  # newest opponents first, spread over all preys


def test_new_checkpoints_of_both_roles_come_first_newest_first():
    games = np.full((3, 3), 10)
    games[1] = 0
    games[:, 2] = 0
    cells = choose_cells(games, cells=20, episodes_per_cell=8, spread=2)
    first = cells[:4]
    assert all(i == 1 or j == 2 for i, j in first)
    assert len(set(cells)) == len(cells) == 9  # every cell once, no repeats


def test_uncertainty_prefers_the_unplayed_even_cell_over_a_well_measured_one():
    wins = np.array([[40.0, 0.0], [20.0, 20.0]])
    games = np.array([[80.0, 0.0], [40.0, 40.0]])
    games_played = games.copy()
    bt = bradley_terry(wins, games)
    gain = uncertainty_gain(bt, 16)
    assert gain[0, 1] == gain.max()
    assert choose_cells(games_played, cells=1, episodes_per_cell=16, bt=bt) == [(0, 1)]


def test_fewest_games_mode_ignores_ratings():
    games = np.array([[5, 1], [9, 3]])
    assert choose_cells(games, cells=2, episodes_per_cell=4, cell_choice="fewest_games") == [(0, 1), (1, 1)]


def test_a_bad_mode_is_refused():
    with pytest.raises(ValueError, match="cell_choice"):
        choose_cells(np.zeros((1, 1)), 1, 1, cell_choice="random")


def test_full_cells_are_never_chosen_and_a_full_matrix_chooses_nothing():
    games = np.array([[64, 32], [64, 64]])
    assert choose_cells(games, cells=4, episodes_per_cell=16, max_games=64, cell_choice="fewest_games") == [(0, 1)]
    assert choose_cells(games, cells=4, episodes_per_cell=16, max_games=32) == []
    assert len(choose_cells(games, cells=4, episodes_per_cell=16, max_games=0)) == 4  # no cap
    # A new checkpoint's row is empty, so it is played first whatever the cap.
    grown = np.vstack([games, np.zeros((1, 2), int)])
    assert sorted(choose_cells(grown, cells=4, episodes_per_cell=16, max_games=32)) == [(2, 0), (2, 1)]
