"""What a league run learned, from its returned state (issue 26, item 6), as files to commit.

    python3 benchmarks/league_report.py STATE OUT_DIR [--name league_2026-12-24] [--run RUN]

STATE is an unpacked league state (league.sqlite, blobs/, run/) or a folder of the parts that
benchmarks/league_chunk.sh returns (league.tar.partNN and league.sha256, checked and unpacked
into a temp folder). The database is read read-only; nothing needs to run. Writes into OUT_DIR:
- NAME_ratings.json: each role's rating curve (every checkpoint by learner step: its latest
  Bradley-Terry rating ± se, Elo, Nash weight, evaluation games and win rate); the Nash value of
  the whole checkpoint history, computed from the evaluation matrix as the evaluator computes it
  (the predator's equilibrium win rate, with both mixtures), and the evaluator's own Nash value
  at each round; the final pair (each role's newest checkpoint); the evaluation matrix.
- NAME_evaluator.jsonl, NAME_predator.jsonl, NAME_prey.jsonl: the evaluator's and the learners'
  metrics (the learners' trimmed by benchmarks/trim_metrics.py).
It prints the rating curves and the Nash value as markdown, for RESULTS.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pathlib
import shutil
import sys
import tempfile
from typing import Iterator

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from league_forget import unpack  # noqa: E402
from trim_metrics import main as trim  # noqa: E402

from services.common.metrics_log import read_jsonl  # noqa: E402
from services.evaluator import ratings as rt  # noqa: E402
from services.league_db.store import LeagueStore  # noqa: E402
from sim.scene import ROLES  # noqa: E402


@contextlib.contextmanager
def league_of(state: pathlib.Path, run: str | None = None) -> Iterator[tuple[LeagueStore, str]]:
    """The league database of an unpacked state, read-only, and the run to read (its only one
    unless `run` names one)."""
    db = state / "league.sqlite"
    if not db.is_file():
        raise SystemExit(f"{state}: no league.sqlite (an unpacked league state, or league_chunk.sh's parts)")
    store = LeagueStore(f"sqlite:///{db}", str(state / "blobs"), read_only=True)
    try:
        runs = [r[0] for r in store.db.query("SELECT DISTINCT run FROM checkpoints ORDER BY run")]
        if run is None:
            if len(runs) != 1:
                raise SystemExit(f"{db} holds the runs {runs}: name one with --run")
            run = runs[0]
        elif run not in runs:
            raise SystemExit(f"{db} has no checkpoints of run {run!r} (it holds {runs})")
        yield store, run
    finally:
        store.close()


def report(state: pathlib.Path, run: str | None = None) -> dict:
    """The league in `state` (an unpacked state folder) -> the report's JSON object."""
    with league_of(state, run) as (store, run):
        matrix = store.matrix(run, "evaluation")
        games = {r["checkpoint_id"]: r for r in store.standings(run, source="evaluation")}
        snapshot = store.db.query("SELECT MAX(snapshot) FROM ratings WHERE run = ?", (run,))[0][0]

    curves = {}
    for role in ROLES:
        rows = sorted((r for r in games.values() if r["role"] == role), key=lambda r: r["learner_step"])
        curves[role] = [{"checkpoint_id": r["checkpoint_id"], "learner_step": r["learner_step"],
                         "env_steps": r["env_steps"], "rating": r["rating"], "rating_se": r["rating_se"],
                         "elo": r["elo"], "nash_weight": r["nash_weight"], "evaluation_games": r["games"],
                         "evaluation_win_rate": r["win_rate"]} for r in rows]
    nash = None
    predators, preys = matrix["predators"], matrix["preys"]
    if predators and preys:
        wins, decided, episodes = rt.matrix_counts(predators, preys, matrix["cells"])
        if decided.sum() > 0:
            eq = rt.nash(rt.payoff_matrix(wins, decided, rt.bradley_terry(wins, decided)))
            nash = {"value": eq.value, "predators": len(predators), "preys": len(preys),
                    "cells_played": int((episodes > 0).sum()), "evaluation_episodes": int(episodes.sum()),
                    "predator_mixture": {c: float(w) for c, w in zip(predators, eq.predator) if w > 1e-6},
                    "prey_mixture": {c: float(w) for c, w in zip(preys, eq.prey) if w > 1e-6}}
    evaluator = state / "run" / "evaluator" / "metrics.jsonl"
    rounds = [{"round": r["round"], "time": r.get("time"), "nash_value": r["nash_value"],
               "predators": r.get("checkpoints/predator"), "preys": r.get("checkpoints/prey")}
              for r in (read_jsonl(evaluator) if evaluator.is_file() else []) if "nash_value" in r]
    final = {role: curves[role][-1]["checkpoint_id"] if curves[role] else None for role in ROLES}
    return {"run": run, "rating_snapshot": snapshot, "rating_curves": curves, "nash": nash,
            "nash_by_round": rounds, "final_pair": final, "evaluation_matrix": matrix}


def _fmt(v, spec):
    return "–" if v is None else format(v, spec)


def markdown(rep: dict) -> str:
    out = []
    for role in ROLES:
        out += [f"**{role}** (run {rep['run']}, rating snapshot {rep['rating_snapshot']})", "",
                "| learner step | env-steps | rating ± se | Elo | Nash weight | evaluation games | win rate |",
                "|---:|---:|---|---:|---:|---:|---:|"]
        for r in rep["rating_curves"][role]:
            rating = "–" if r["rating"] is None else f"{r['rating']:+.2f} ± {r['rating_se']:.2f}"
            out.append(f"| {r['learner_step']} | {r['env_steps'] / 1e6:.1f}M | {rating} | {_fmt(r['elo'], '.0f')} | "
                       f"{_fmt(r['nash_weight'], '.2f')} | {r['evaluation_games']} | "
                       f"{_fmt(r['evaluation_win_rate'], '.2f')} |")
        out.append("")
    n = rep["nash"]
    if n is None:
        out.append("No evaluation games yet: no Nash value.")
    else:
        out.append(f"Nash value of the whole history ({n['predators']} predators x {n['preys']} preys, "
                   f"{n['cells_played']} cells played, {n['evaluation_episodes']} evaluation episodes): "
                   f"**{n['value']:.3f}** (the predator's equilibrium win rate over decided games).")
        for role in ROLES:
            mix = ", ".join(f"{c.rsplit(':', 1)[-1]}: {w:.2f}" for c, w in n[f"{role}_mixture"].items())
            out.append(f"- {role} mixture: {mix}")
    return "\n".join(out)


def state_folder(state: pathlib.Path, tmp: pathlib.Path) -> pathlib.Path:
    """An unpacked league state as it is, or league_chunk.sh's parts checked and unpacked into tmp."""
    if (state / "league.sha256").is_file() and not (state / "league.sqlite").is_file():
        unpack(state, tmp)
        return tmp
    return state


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("state", type=pathlib.Path, help="an unpacked league state, or league_chunk.sh's parts")
    parser.add_argument("out", type=pathlib.Path)
    parser.add_argument("--name", default="league", help="the files' prefix, e.g. league_2026-12-24")
    parser.add_argument("--run", help="the league run in the database (default: its only one)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="league-report-") as tmp:
        state = state_folder(args.state, pathlib.Path(tmp))
        rep = report(state, args.run)
        (args.out / f"{args.name}_ratings.json").write_text(json.dumps(rep, indent=1) + "\n")
        evaluator = state / "run" / "evaluator" / "metrics.jsonl"
        if evaluator.is_file():
            shutil.copyfile(evaluator, args.out / f"{args.name}_evaluator.jsonl")
        for role in ROLES:
            metrics = state / "run" / f"learner_{role}" / "metrics.jsonl"
            if metrics.is_file():
                trim(metrics, args.out / f"{args.name}_{role}.jsonl")
    print(markdown(rep))
    return 0


if __name__ == "__main__":
    sys.exit(main())
