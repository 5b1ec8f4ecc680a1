"""benchmarks/opponent_mix.py: whom each learner trained against, from a returned league state:
league shares, the stretches without same-era data, and each actor's last stretches of one cell."""

import json
import subprocess
import sys

import pytest

from services.league_db.store import LeagueStore
from tests.league_db.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import opponent_mix  # noqa: E402


def metrics_line(update, league_rollouts, caught, timeout, league_caught=0, league_timeout=0):
    return {"update_step": update, "rollouts": 2, "vs_league/rollouts": league_rollouts,
            "episodes/caught": caught, "episodes/timeout": timeout, "episodes/prey_fell": 1,
            "vs_league/episodes/caught": league_caught, "vs_league/episodes/timeout": league_timeout}


def result(result_id, pred, prey, caught, timeout, actor, created):
    return {"result_id": result_id, "predator_ckpt": pred, "prey_ckpt": prey, "caught": caught, "safe_zone": 0,
            "timeout": timeout, "pred_fell": 0, "prey_fell": 0, "episodes": caught + timeout, "source": "training",
            "sim_version": "test", "seeds": [0, actor, int(result_id[1:])]}, created


@pytest.fixture
def state(tmp_path):
    folder = tmp_path / "state"
    store = LeagueStore(f"sqlite:///{folder / 'league.sqlite'}", str(folder / "blobs"))
    ids = {}
    for role, step, made in (("predator", 10, 0.0), ("prey", 10, 0.0), ("predator", 20, 50.0)):
        ids[role, step] = store.register_checkpoint("deploy-gpu", {"role": role, "learner_step": step,
                                                                   "env_steps": step, "blob": f"{role}{step}".encode()})["id"]
        store.db.execute("UPDATE checkpoints SET created = ? WHERE id = ?", (made, ids[role, step]))
    p10, p20, y10 = ids["predator", 10], ids["predator", 20], ids["prey", 10]
    rows = [
        result("r1", p10, y10, 1, 9, actor=0, created=10.0),  # same-era: both newest at t=10
        result("r2", p10, y10, 3, 7, actor=0, created=20.0),
        result("r3", p10, y10, 9, 1, actor=0, created=60.0),  # at t=60 predator 10 is frozen: the prey learns
        result("r4", p10, y10, 5, 5, actor=0, created=70.0),
        result("r5", p10, y10, 4, 6, actor=0, created=80.0),
        result("r6", p20, y10, 2, 8, actor=1, created=65.0),  # both newest: same-era
    ]
    store.report_results("deploy-gpu", {"results": [r for r, _ in rows]})
    for r, created in rows:
        store.db.execute("UPDATE results SET created = ? WHERE result_id = ?", (created, r["result_id"]))
    store.close()
    lines = {"predator": [metrics_line(1, 0, 5, 5), metrics_line(2, 1, 5, 5, 1, 1), metrics_line(3, 2, 4, 4, 4, 4)],
             "prey": [metrics_line(1, 2, 2, 2, 2, 2), metrics_line(2, 2, 3, 3, 3, 3), metrics_line(3, 0, 6, 6),
                      metrics_line(4, 2, 1, 1, 1, 1)]}
    for role, rs in lines.items():
        (folder / "run" / f"learner_{role}").mkdir(parents=True)
        (folder / "run" / f"learner_{role}" / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rs))
    return folder, ids


def test_league_shares_stretches_and_the_last_same_era_update(state):
    folder, _ = state
    rep = opponent_mix.report(folder, from_update=0, last=2, tail_s=1000.0, skip=1, run=None)
    predator, prey = rep["learners"]["predator"], rep["learners"]["prey"]
    assert predator["vs_league_share"] == pytest.approx(3 / 6) and predator["last_update_with_same_era"] == 2
    assert predator["league_only_stretches"] == {"count": 1, "longest": 1, "mean": 1.0, "ranges": [[3, 3]]}
    assert prey["league_only_stretches"]["ranges"] == [[1, 2], [4, 4]] and prey["last_update_with_same_era"] == 3
    last = prey["last_updates"]
    assert [t["update"] for t in last] == [3, 4]
    assert last[0]["same_era"]["caught"] == 6 and last[0]["vs_league"]["caught"] == 0
    assert last[1]["same_era"]["timeout"] == 0 and last[1]["vs_league"]["timeout"] == 1  # episodes minus league
    # Counting from update 3 leaves the prey's first stretch out.
    later = opponent_mix.report(folder, from_update=3, last=1, tail_s=1000.0, skip=1, run=None)
    assert later["learners"]["prey"]["league_only_stretches"]["ranges"] == [[4, 4]]
    assert later["learners"]["prey"]["vs_league_share"] == pytest.approx(2 / 4)


def test_actor_stretches_split_by_cell_mark_the_live_sides_and_skip_the_first_rollouts(state):
    folder, ids = state
    rep = opponent_mix.report(folder, from_update=0, last=1, tail_s=1000.0, skip=1, run=None)
    first, frozen_predator, other_actor = rep["actor_stretches"]  # by start time
    assert (first["actor"], first["rollouts"], first["live"]) == (0, 2, ["predator", "prey"])
    assert first["counts"]["caught"] == 4 and first["prey_win"]["n"] == 20
    assert first["counts_after_skip"]["caught"] == 3 and first["prey_win_after_skip"]["hits"] == 7
    # The same cell once predator 20 exists: the prey learns against a frozen predator 10.
    assert (frozen_predator["actor"], frozen_predator["live"], frozen_predator["rollouts"]) == (0, ["prey"], 3)
    assert frozen_predator["counts"]["caught"] == 18 and frozen_predator["prey_win_after_skip"]["hits"] == 11
    assert other_actor["actor"] == 1 and other_actor["live"] == ["predator", "prey"]
    assert other_actor["predator"] == ids["predator", 20]
    # Only stretches ending in the last tail_s seconds (the last result is at t=80).
    short = opponent_mix.report(folder, from_update=0, last=1, tail_s=12.0, skip=0, run=None)
    assert [(s["actor"], s["live"]) for s in short["actor_stretches"]] == [(0, ["prey"])]


def test_the_script_reads_a_packed_state_prints_markdown_and_refuses_bad_input(state, tmp_path):
    folder, _ = state
    packed = tmp_path / "packed"
    packed.mkdir()
    subprocess.run(["bash", str(ROOT / "benchmarks/league_chunk.sh"), "pack", str(folder), str(packed)], check=True)
    out = tmp_path / "mix.json"
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks/opponent_mix.py"), str(packed), "--last", "2",
                          "--tail-s", "1000", "--skip-rollouts", "1", "--json", str(out)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert json.loads(out.read_text())["learners"]["prey"]["last_update_with_same_era"] == 3
    assert "last update with same-era data: 3" in run.stdout and "| 0 | 10 | 10 | prey |" in run.stdout
    bad = subprocess.run([sys.executable, str(ROOT / "benchmarks/opponent_mix.py"), str(packed), "--last", "0"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--last must be >= 1" in bad.stderr
    with pytest.raises(SystemExit, match="no run/learner_predator/metrics.jsonl"):
        opponent_mix.report(tmp_path, from_update=0, last=1, tail_s=1.0, skip=0, run=None)
