"""benchmarks/league_report.py: a returned league state -> each role's rating curve, the Nash value
of the whole checkpoint history (from the evaluation games only) and the final pair, read from
the parts league_chunk.sh returns, with nothing running."""

import json
import subprocess
import sys

import pytest

from services.league_db.store import LeagueStore
from tests.league_db.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import league_report  # noqa: E402


def games(result_id, pred, prey, caught, timeout, source="evaluation"):
    return {"result_id": result_id, "predator_ckpt": pred, "prey_ckpt": prey, "caught": caught, "safe_zone": 0,
            "timeout": timeout, "pred_fell": 0, "prey_fell": 1, "episodes": caught + timeout + 1, "source": source,
            "sim_version": "test", "seeds": [0]}


@pytest.fixture
def state(tmp_path):
    folder = tmp_path / "state"
    store = LeagueStore(f"sqlite:///{folder / 'league.sqlite'}", str(folder / "blobs"))
    ids = {}
    for role in ("predator", "prey"):
        for step in (20, 10):  # registered out of order: the curve is by learner step
            ids[role, step] = store.register_checkpoint(
                "deploy-gpu", {"role": role, "learner_step": step, "env_steps": 1000 * step,
                               "blob": f"{role}{step}".encode()})["id"]
    # Predator 20 dominates; prey 20 holds it to 0.8: the equilibrium is that pair, value 0.8.
    rates = {(20, 10): (9, 1), (20, 20): (8, 2), (10, 10): (1, 9), (10, 20): (2, 8)}
    rows = [games(f"e{a}{b}", ids["predator", a], ids["prey", b], *cw) for (a, b), cw in rates.items()]
    rows.append(games("t1", ids["predator", 10], ids["prey", 20], 50, 0, source="training"))  # not in the matrix
    store.report_results("deploy-gpu", {"results": rows})
    for snapshot_rating in (0.0, 1.5):
        store.write_ratings("deploy-gpu", {"ratings": [
            {"checkpoint_id": ids["predator", 20], "rating": snapshot_rating, "rating_se": 0.3, "elo": 1100.0,
             "nash_weight": 1.0}]})
    store.close()
    (folder / "run" / "evaluator").mkdir(parents=True)
    (folder / "run" / "evaluator" / "metrics.jsonl").write_text(
        '{"round": 1, "time": 5.0, "nash_value": 0.9, "checkpoints/predator": 1, "checkpoints/prey": 1}\n'
        '{"round": 2, "time": 9.0, "nash_value": 0.8, "checkpoints/predator": 2, "checkpoints/prey": 2}\n{"rou')
    (folder / "run" / "learner_prey").mkdir()
    (folder / "run" / "learner_prey" / "metrics.jsonl").write_text(json.dumps(
        {"iteration": 3, "env_steps": 30, "prey_win_rate": 0.5, "vs_league/prey_win_rate": 0.25,
         "prey/ppo/approx_kl": 0.01, "reward/prey/alive": 0.2}) + "\n")
    return folder, ids


def test_the_report_reads_a_packed_state_and_computes_the_nash_of_the_evaluation_games(state, tmp_path):
    folder, ids = state
    packed = tmp_path / "packed"
    packed.mkdir()
    subprocess.run(["bash", str(ROOT / "benchmarks/league_chunk.sh"), "pack", str(folder), str(packed)], check=True)
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks/league_report.py"), str(packed), str(out),
                          "--name", "league_t"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    rep = json.loads((out / "league_t_ratings.json").read_text())
    assert rep["run"] == "deploy-gpu" and rep["rating_snapshot"] == 2
    assert [r["learner_step"] for r in rep["rating_curves"]["predator"]] == [10, 20]
    newest = rep["rating_curves"]["predator"][1]
    assert newest["rating"] == 1.5 and newest["evaluation_games"] == 22  # the latest snapshot; evaluation only
    assert rep["rating_curves"]["prey"][0]["rating"] is None  # never rated
    assert rep["nash"]["value"] == pytest.approx(0.8)
    assert rep["nash"]["predator_mixture"] == pytest.approx({ids["predator", 20]: 1.0})
    assert rep["nash"]["prey_mixture"] == pytest.approx({ids["prey", 20]: 1.0})
    assert rep["nash"]["evaluation_episodes"] == 44 and rep["nash"]["cells_played"] == 4
    assert [r["nash_value"] for r in rep["nash_by_round"]] == [0.9, 0.8]  # the torn line left out
    assert rep["final_pair"] == {"predator": ids["predator", 20], "prey": ids["prey", 20]}
    assert "**0.800**" in run.stdout and "| 20 | 0.0M | +1.50 ± 0.30 |" in run.stdout
    trimmed = json.loads((out / "league_t_prey.jsonl").read_text())
    assert trimmed["vs_league/prey_win_rate"] == 0.25 and "reward/prey/alive" not in trimmed
    assert (out / "league_t_evaluator.jsonl").is_file() and not (out / "league_t_predator.jsonl").exists()


def test_a_database_of_several_runs_needs_the_run_named(state):
    folder, _ = state
    store = LeagueStore(f"sqlite:///{folder / 'league.sqlite'}", str(folder / "blobs"))
    store.register_checkpoint("other", {"role": "prey", "learner_step": 1, "env_steps": 1, "blob": b"x"})
    store.close()
    with pytest.raises(SystemExit, match="name one with --run"):
        league_report.report(folder)
    with pytest.raises(SystemExit, match="no checkpoints of run 'nope'"):
        league_report.report(folder, "nope")
    assert league_report.report(folder, "other")["nash"] is None  # no evaluation games: no Nash value
