"""Match outcomes live in one module (sim/outcome.py): no consumer names an outcome itself, and
a hypothetical new outcome reaches every consumer through it."""

import ast
import json
import pathlib
import subprocess
import sys

import pytest

from sim import outcome

ROOT = pathlib.Path(__file__).resolve().parents[2]
# Literals that equal an outcome's name but mean something else: reward terms, geoms.
NOT_OUTCOMES = {("sim/rewards.py", "caught"), ("sim/rewards.py", "safe_zone"), ("sim/scene.py", "safe_zone")}


def test_no_consumer_names_an_outcome_itself():
    names = set(outcome.COLUMNS)
    found = []
    for folder in ("services", "sim", "deploy"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = str(path.relative_to(ROOT))
            if rel == "sim/outcome.py":
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Constant) and isinstance(node.value, str):
                    text = node.value
                    sql = any(word in text for word in ("SELECT ", "INSERT ", "UPDATE "))
                    hit = text in names or (sql and any(f"{n}," in text or f"({n})" in text for n in names))
                    if hit and (rel, text) not in NOT_OUTCOMES:
                        found.append(f"{rel}:{node.lineno} {text[:60]!r}")
    assert not found, "outcome names written outside sim/outcome.py:\n" + "\n".join(found)


def test_cells_are_named_records_of_the_columns():
    cell = outcome.cells([["p", "q", 3, 1, 2, 1, 0, 7]])[0]
    assert cell.predator == "p" and cell.episodes == 7 and cell.safe_zone == 1
    assert outcome.decided(cell) == 6 and outcome.prey_wins(cell) == 3 and outcome.falls(cell) == 1
    assert outcome.prey_win_rate(cell) == pytest.approx(0.5) and outcome.wins_of("predator", cell) == 3
    assert outcome.count([1, 3, 3, 4, 0], [1, 1, 1, 1, 0]) == {"caught": 1, "safe_zone": 0, "timeout": 2,
                                                                 "pred_fell": 1, "prey_fell": 0}
    assert outcome.winner(outcome.Outcome.TIMEOUT) == "prey" and outcome.winner(outcome.Outcome.PRED_FELL) is None
    with pytest.raises(ValueError, match="fields"):
        outcome.cells([["p", "q", 1, 2]])


# Run in a fresh interpreter with sim/outcome.py grown by a hypothetical predator win,
# PREY_TRAPPED (code 6): every consumer's tables and sums must take it in.
HYPOTHETICAL = r'''
import json, sys, types, pathlib
root = pathlib.Path(sys.argv[1])
src = (root / "sim/outcome.py").read_text()
src = src.replace("    PRED_FELL = 4", "    PREY_TRAPPED = 6\n    PRED_FELL = 4", 1)
src = src.replace("PREDATOR_WINS = (Outcome.CAUGHT,)", "PREDATOR_WINS = (Outcome.CAUGHT, Outcome.PREY_TRAPPED)", 1)
assert "PREY_TRAPPED = 6" in src and "Outcome.PREY_TRAPPED)" in src
import sim
mod = types.ModuleType("sim.outcome")
mod.__file__ = str(root / "sim/outcome.py")
exec(compile(src, mod.__file__, "exec"), mod.__dict__)
sys.modules["sim.outcome"] = mod
sim.outcome = mod

from services.evaluator import matchmaking, ratings
from services.league_db import cli as league_cli
from services.league_db.store import LeagueStore
from sim.curriculum import Curriculum
from sim.terrain.config import CurriculumConfig

out = {"columns": list(mod.COLUMNS)}
# predator, prey, caught, safe_zone, timeout, prey_trapped, pred_fell, prey_fell, episodes
row = ["p", "q", 1, 1, 1, 2, 0, 0, 5]
wins, decided, episodes = ratings.matrix_counts(["p"], ["q"], [row])
out["ratings"] = [float(wins[0, 0]), float(decided[0, 0]), float(episodes[0, 0])]
x, games = matchmaking.learner_win_rates("predator", ["p"], ["q"], [row], 1.0, 0.0)
out["matchmaking"] = [float(x[0]), float(games[0])]
out["league_cli"] = league_cli._matrix_table({"predators": ["p"], "preys": ["q"], "cells": [row]})
cur = Curriculum(CurriculumConfig(), num_levels=2)
cur.pool.update({"caught": 1, "safe_zone": 1, "timeout": 0, "prey_trapped": 2})
out["curriculum_pool"] = sorted(cur.pool)
out["curriculum_prey_win_rate"] = cur.pool_summary()["prey_win_rate"]
out["count"] = mod.count([6, 6, 1, 3])
try:
    LeagueStore(f"sqlite:///{sys.argv[2]}/league.sqlite", f"{sys.argv[2]}/blobs")
    out["store"] = "opened"
except RuntimeError as err:
    out["store"] = str(err)
print(json.dumps(out))
'''


def test_a_hypothetical_outcome_reaches_every_consumer(tmp_path):
    done = subprocess.run([sys.executable, "-c", HYPOTHETICAL, str(ROOT), str(tmp_path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["columns"] == ["caught", "safe_zone", "timeout", "prey_trapped", "pred_fell", "prey_fell"]
    assert out["ratings"] == [3.0, 5.0, 5.0]  # the trapped games are predator wins and decided games
    assert out["matchmaking"] == [pytest.approx(0.6), 5.0]
    assert "0.40/5" in out["league_cli"]  # prey wins 2 of 5 decided games
    assert "prey_trapped" in out["curriculum_pool"] and out["curriculum_prey_win_rate"] == pytest.approx(0.25)
    assert out["count"]["prey_trapped"] == 2
    # league_db's tables were made for the five outcomes: it refuses to run without a migration
    assert "prey_trapped" in out["store"] and "migration" in out["store"]
