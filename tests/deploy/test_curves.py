"""benchmarks/curves.py on one learner's metrics file: the columns name whose games they are."""

import json
import sys

from tests.league_db.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import curves  # noqa: E402


def cells_of(path):
    header, _, values = curves.table(curves.load_run(path)).splitlines()
    return dict(zip(header.strip("| ").split(" | "), values.strip("| ").split(" | ")))


def test_a_lone_learners_file_shows_its_league_games_under_its_own_role(tmp_path):
    games = {"iteration": 1, "env_steps": 8, "env_steps_per_s": 1.0, "episodes/caught": 1.0,
             "episodes/timeout": 3.0, "vs_league/episodes/caught": 1.0, "vs_league/episodes/timeout": 3.0,
             "vs_league/prey_win_rate": 0.75}
    (tmp_path / "prey.jsonl").write_text(json.dumps({**games, "prey/ppo/action_std": 1.2}) + "\n")
    (tmp_path / "predator.jsonl").write_text(json.dumps({**games, "predator/ppo/action_std": 1.2}) + "\n")

    prey = cells_of(tmp_path / "prey.jsonl")
    assert prey["prey win, prey vs league"] == "0.75" and "prey win, predator vs league" not in prey
    predator = cells_of(tmp_path / "predator.jsonl")
    assert predator["prey win, predator vs league"] == "0.75" and "prey win, prey vs league" not in predator
