"""Matchmaking: decayed win rates, the PFSP/same-era/Nash mix and its fallbacks."""

import numpy as np
import pytest

from services.evaluator import matchmaking as mm

OWN = ["r:predator:1", "r:predator:2"]
OPP = ["r:prey:1", "r:prey:2", "r:prey:3"]


def cell(pred, prey, caught, prey_wins, falls=0):
    return [pred, prey, caught, 0, prey_wins, falls, 0, caught + prey_wins + falls]


def test_win_rates_decay_older_own_checkpoints_and_ignore_falls():
    cells = [cell(OWN[1], OPP[0], 9, 1, falls=50), cell(OWN[0], OPP[0], 0, 10)]
    x, games = mm.learner_win_rates("predator", OWN, OPP, cells, decay=0.5, prior_games=0.0)
    assert games[0] == pytest.approx(10 + 0.5 * 10)
    assert x[0] == pytest.approx(9 / 15)
    # unplayed opponents read as even through the prior
    x, _ = mm.learner_win_rates("predator", OWN, OPP, cells, decay=0.5, prior_games=1.0)
    assert x[1] == x[2] == pytest.approx(0.5)


def test_the_prey_learner_counts_timeouts_and_safe_zone_as_its_wins():
    cells = [["r:predator:2", "r:prey:3", 2, 3, 5, 0, 0, 10]]
    x, _ = mm.learner_win_rates("prey", ["r:prey:3"], ["r:predator:2"], cells, 1.0, 0.0)
    assert x[0] == pytest.approx(0.8)


def test_the_mix_sums_to_one_and_pfsp_favours_the_opponent_the_learner_loses_to():
    cfg = mm.MatchmakingConfig(same_era=0.5, pfsp=0.5, nash=0.0)
    cells = [cell(OWN[1], OPP[0], 10, 0), cell(OWN[1], OPP[1], 0, 10), cell(OWN[1], OPP[2], 5, 5)]
    dist = mm.opponent_distribution("predator", OWN, OPP, cells, None, cfg)
    assert sum(d["probability"] for d in dist) == pytest.approx(1.0)
    pfsp = {d["opponent"]: d["probability"] for d in dist if d["kind"] == "pfsp"}
    assert pfsp[OPP[1]] > pfsp[OPP[2]] > pfsp[OPP[0]]
    assert [d for d in dist if d["kind"] == "same_era"][0]["probability"] == pytest.approx(0.5)


def test_nash_part_follows_the_mixture_and_no_opponents_means_same_era_only():
    cfg = mm.MatchmakingConfig(same_era=0.0, pfsp=0.0, nash=1.0)
    dist = mm.opponent_distribution("predator", OWN, OPP, [], {OPP[2]: 1.0, OPP[0]: 0.0}, cfg)
    assert dist == [{"opponent": OPP[2], "kind": "nash", "probability": 1.0}]
    dist = mm.opponent_distribution("predator", OWN, [], [], None, mm.MatchmakingConfig())
    assert dist == [{"opponent": mm.LATEST, "kind": "same_era", "probability": 1.0}]


def test_when_the_learner_beats_everyone_even_mode_falls_back_to_uniform():
    cfg = mm.MatchmakingConfig(same_era=0.0, pfsp=1.0, nash=0.0, pfsp_mode="even", prior_games=0.0)
    cells = [cell(OWN[1], o, 10, 0) for o in OPP]
    dist = mm.opponent_distribution("predator", OWN, OPP, cells, None, cfg)
    np.testing.assert_allclose([d["probability"] for d in dist], [1 / 3] * 3)


def test_sampling_follows_the_probabilities():
    dist = [{"opponent": "a", "probability": 0.8}, {"opponent": "b", "probability": 0.2}]
    rng = np.random.default_rng(0)
    picks = [mm.sample(dist, rng)["opponent"] for _ in range(2000)]
    assert picks.count("a") / 2000 == pytest.approx(0.8, abs=0.03)


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="pfsp_mode"):
        mm.MatchmakingConfig(pfsp_mode="easy")
    with pytest.raises(ValueError, match="decay"):
        mm.MatchmakingConfig(decay=0.0)
