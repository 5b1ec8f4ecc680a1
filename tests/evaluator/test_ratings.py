"""Ratings maths: BT recovers known ratings, Nash values of known games, PFSP weights."""

import numpy as np
import pytest

from services.evaluator import ratings


def test_bradley_terry_recovers_known_ratings_within_error_bars():
    rng = np.random.default_rng(0)
    a = np.array([-1.0, 0.0, 0.7, 1.5])
    b = np.array([-0.5, 0.4, 1.0])
    shift = (a.sum() + b.sum()) / 7  # the fitted gauge: mean of all ratings 0
    games = np.full((4, 3), 400)
    p = 1 / (1 + np.exp(-(a[:, None] - b[None, :])))
    wins = rng.binomial(games, p)
    bt = ratings.bradley_terry(wins, games)
    z_pred = (bt.predator - (a - shift)) / bt.predator_se
    z_prey = (bt.prey - (b - shift)) / bt.prey_se
    assert np.all(np.abs(z_pred) < 3.5) and np.all(np.abs(z_prey) < 3.5)
    assert np.all(bt.predator_se < 0.2)  # 1200 games per predator: tight


def test_bradley_terry_stays_finite_when_one_side_wins_everything():
    bt = ratings.bradley_terry(np.array([[10, 10], [0, 5]]), np.array([[10, 10], [10, 10]]))
    assert np.all(np.isfinite(bt.predator)) and bt.predator[0] > bt.predator[1]


def test_bradley_terry_rejects_bad_counts():
    with pytest.raises(ValueError):
        ratings.bradley_terry(np.array([[5]]), np.array([[3]]))


def test_nash_value_of_matching_pennies_is_one_half():
    game = ratings.nash(np.array([[1.0, 0.0], [0.0, 1.0]]))
    assert game.value == pytest.approx(0.5, abs=1e-9)
    np.testing.assert_allclose(game.predator, [0.5, 0.5], atol=1e-9)
    np.testing.assert_allclose(game.prey, [0.5, 0.5], atol=1e-9)


def test_a_dominated_predator_gets_no_weight():
    # Row 1 is worse than row 0 against every prey.
    game = ratings.nash(np.array([[0.8, 0.6], [0.3, 0.2]]))
    assert game.predator[1] == pytest.approx(0.0, abs=1e-9)
    assert game.value == pytest.approx(0.6, abs=1e-9)  # predator 0 vs the prey's best answer


def test_pfsp_weights_and_the_uniform_fallback():
    # hard: (1-x)^2 for x = 0, 0.5, 1 -> 1, 0.25, 0 -> normalised 0.8, 0.2, 0.
    np.testing.assert_allclose(ratings.pfsp_weights([0.0, 0.5, 1.0], "hard"), [0.8, 0.2, 0.0])
    # even: x(1-x) -> 0, 0.25, 0 -> all weight on the even match.
    np.testing.assert_allclose(ratings.pfsp_weights([0.0, 0.5, 1.0], "even"), [0.0, 1.0, 0.0])
    # Every weight ~0 (the learner beats everyone): uniform.
    np.testing.assert_allclose(ratings.pfsp_weights([1.0, 1.0], "hard"), [0.5, 0.5])


def test_elo_moves_toward_the_result():
    pred, prey = ratings.elo_update(1200.0, 1200.0, 1.0)
    assert pred == pytest.approx(1208.0) and prey == pytest.approx(1192.0)
