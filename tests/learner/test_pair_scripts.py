"""The benchmarks that play one checkpoint pair (cross-play, action bounds, catch incentive, the
actors' outcome counting, heading), run end to end on a tiny batch.

Their pair is freshly initialised and saved by the fused trainer, without training: these
scripts read checkpoints, they do not judge them. A file of their own lets pytest-xdist run
them beside the fused trainer's own tests (`--dist loadfile` keeps a file on one worker).
"""

import json
import sys

import jax
import pytest

from services.common import checkpoint
from services.common.config import load_toml
from services.learner import fused
from tests.league_db.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import action_bounds  # noqa: E402
import actor_outcome_bias  # noqa: E402
import catch_incentive  # noqa: E402
import cross_play  # noqa: E402
import heading  # noqa: E402


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """Paths of a predator (iteration 3), a prey (iteration 1) and a prey of another game."""
    run_dir = tmp_path_factory.mktemp("pair") / "run"
    trainer = fused.FusedTrainer(load_toml(fused.FusedConfig, None, {
        "train.num_envs": 4, "train.horizon": 8, "train.run_dir": str(run_dir)}))
    prey = trainer.save(trainer.init_learners(jax.random.PRNGKey(1)), 1, 32)["prey"]
    predator = trainer.save(trainer.init_learners(jax.random.PRNGKey(3)), 3, 96)["predator"]
    other = run_dir / "other.prey.ckpt"
    learner, metadata, _ = checkpoint.load(prey, trainer.init_learners(jax.random.PRNGKey(0))["prey"])
    checkpoint.save(other, learner, {**metadata, "sim_version": "pounce-sim-1+another"})
    return {"predator": str(predator), "prey": str(prey), "other": str(other)}


def test_cross_play_counts_whole_episodes_records_one_and_refuses_another_game(pair, tmp_path):
    from services.common import recording

    out, match = tmp_path / "cross.json", tmp_path / "match.mcap"
    cross_play.main(["--predator", pair["predator"], "--prey", pair["prey"], "--num-envs", "2",
                     "--json", str(out), "--record", str(match)])
    played = json.loads(out.read_text())
    assert played["episodes"] == 2 == sum(played["counts"].values()) and played["unfinished"] == 0
    assert len(set(played["sim_version"].values())) == 1 and "ci95" in played["locomotion_failure"]
    # ... and its first episode as a replayable match, as the evaluator records one.
    replay = recording.read_match(match)
    meta = replay["metadata"]
    assert played["recording"] == str(match) and meta["predator_ckpt"] == "iter-00000003.predator.ckpt"
    assert len(replay["steps"]) == int(meta["episode_steps"]) > 0 and meta["outcome"] in played["counts"]
    with pytest.raises(SystemExit, match="different games"):
        cross_play.main(["--predator", pair["predator"], "--prey", pair["other"]])


def test_action_bounds_reports_shares_past_each_threshold_per_role(pair, tmp_path):
    bounds = tmp_path / "bounds.json"
    action_bounds.main(["--pair", pair["predator"], pair["prey"], "--num-envs", "2", "--steps", "3",
                        "--json", str(bounds)])
    (played,) = json.loads(bounds.read_text())["pairs"]
    assert (played["predator_checkpoint"], played["prey_checkpoint"]) == (pair["predator"], pair["prey"])
    for role in ("predator", "prey"):
        shares = [played[role][f"share_past_{t:g}"] for t in action_bounds.THRESHOLDS]
        assert all(0 <= a <= 1 for a in shares) and shares == sorted(shares, reverse=True)
        assert 0 < played[role]["abs_mean_p50"] <= played[role]["abs_mean_max"]
        assert len(played[role]["per_dim_abs_mean_p99"]) == 12  # one per joint
    with pytest.raises(SystemExit, match="another game"):
        action_bounds.main(["--pair", pair["predator"], pair["other"]])
    with pytest.raises(SystemExit, match="a prey checkpoint"):
        action_bounds.main(["--pair", pair["prey"], pair["prey"]])


def test_catch_incentive_prices_a_catch_against_the_critics_heads(pair, tmp_path):
    incentive = tmp_path / "incentive.json"
    catch_incentive.main(["--pair", pair["predator"], pair["prey"], "--num-envs", "2", "--steps", "3",
                          "--json", str(incentive)])
    report = json.loads(incentive.read_text())
    (played,) = report["pairs"]
    assert (played["predator_checkpoint"], played["prey_checkpoint"]) == (pair["predator"], pair["prey"])
    assert report["catch_weight"] == 50.0 and report["dt"] == pytest.approx(0.02)
    table = played["predator"]["by_distance"]
    assert played["first_episodes"]["lanes"] == 2
    assert played["first_episodes"]["came_near_and_caught"] <= played["first_episodes"]["came_near"] <= 2
    assert sum(r["steps"] for r in table) == 2 * 3 - played["episodes_ended"]
    for r in table:
        if r["steps"]:  # early in the episode a catch pays nearly its whole weight x dt
            assert 0.9 < r["catch_pay"] <= 1.0
            heads = [r[f"value_{h}"] for h in ("shaping", "sparse", "regularization")]
            assert r["value"] == pytest.approx(sum(heads), rel=1e-5, abs=1e-5)  # V is the heads' sum
    with pytest.raises(SystemExit, match="a prey checkpoint"):
        catch_incentive.main(["--pair", pair["prey"], pair["prey"]])


def test_actor_outcome_bias_counts_as_the_actors_do_with_and_without_the_random_start(pair, tmp_path):
    # With episodes of 6 steps and assignments of 9, every whole first episode times out at
    # step 6 and the next cannot end by 9; a random first step lets some lanes time out twice.
    short = tmp_path / "short.toml"
    short.write_text("[env]\nepisode_steps = 6\n")
    bias = tmp_path / "bias.json"
    actor_outcome_bias.main(["--predator", pair["predator"], "--prey", pair["prey"], "--config", str(short),
                             "--num-envs", "8", "--assignments", "1", "--assignment-rollouts", "3",
                             "--horizon", "3", "--json", str(bias)])
    random_arm, whole_arm = json.loads(bias.read_text())["arms"]
    assert (random_arm["random_start"], whole_arm["random_start"]) == (True, False)
    assert whole_arm["counts"]["timeout"] == whole_arm["episodes"] == 8
    assert random_arm["counts"]["timeout"] > 8 and random_arm["episodes"] == sum(random_arm["counts"].values())
    with pytest.raises(SystemExit, match="is a prey checkpoint"):
        actor_outcome_bias.main(["--predator", pair["prey"], "--prey", pair["prey"]])


def test_heading_splits_moving_time_by_facing_and_bounds_the_instinct_pay(pair, tmp_path):
    facing = tmp_path / "heading.json"
    heading.main(["--pair", pair["predator"], pair["prey"], "--num-envs", "2", "--steps", "3",
                  "--moving-mps", "0", "--json", str(facing)])
    (played,) = json.loads(facing.read_text())["pairs"]
    assert (played["predator_checkpoint"], played["prey_checkpoint"]) == (pair["predator"], pair["prey"])
    assert played["steps"] == 6 and 0.0 <= played["gap_opened_share"] <= 1.0
    for role in ("predator", "prey"):
        r = played[role]
        assert 0.0 <= r["backwards_share"] <= r["sideways_share"] <= 1.0  # backwards is a = 0
        assert 0.0 <= r["head_first_mean"] <= 1.0 and 0.0 < r["moving_share"] <= 1.0
        # 7 x dt x (1 + a (e^(+-lambda d') - 1)): between the baseline x e^-2 and x e^2 (lambda c = 2)
        assert 0.14 * 0.135 <= r["instinct_per_step"] <= 0.14 * 7.39


def test_set_changes_one_thing_of_the_checkpoints_game_and_refuses_what_is_not_the_game(pair):
    metadata = checkpoint.metadata_of(pair["predator"])
    trained = cross_play.env_section_of(metadata, None)
    gated = cross_play.env_section_of(metadata, None, ["env.reward.head_first_gates=gain", "env.episode_steps=500"])
    assert (trained.reward.head_first_gates, gated.reward.head_first_gates) == ("gain_and_loss", "gain")
    assert gated.episode_steps == 500 and gated.reward.predator == trained.reward.predator  # the rest as trained
    assert gated.env_config().sim_version != trained.env_config().sim_version  # another game, named as one
    with pytest.raises(SystemExit, match=r"--set: only env\.\* keys change the game here"):
        cross_play.env_section_of(metadata, None, ["train.num_envs=8"])
    with pytest.raises(SystemExit, match="--set: .*head_first_gates"):
        cross_play.env_section_of(metadata, None, ["env.reward.head_first_gates=sideways"])
    # Both scripts hand their --set to it (refused before anything compiles).
    with pytest.raises(SystemExit, match="--set: only env"):
        cross_play.main(["--predator", pair["predator"], "--prey", pair["prey"], "--set", "ppo.epochs=1"])
    with pytest.raises(SystemExit, match="--set: .*head_first_gates"):
        heading.main(["--pair", pair["predator"], pair["prey"], "--set", "env.reward.head_first_gates=x"])
