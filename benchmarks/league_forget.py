"""A returned league state with one source's games forgotten (issue 26's league hour).

    python3 benchmarks/league_forget.py RETURNED_DIR OUT_DIR [--source evaluation]

RETURNED_DIR holds a chunk's league.tar.partNN and league.sha256 (benchmarks/league_chunk.sh).
The state is unpacked, `LeagueStore.forget_source` deletes that source's results, matrix cells,
totals (and, for evaluation, the ratings), the evaluator's Elo is reset (its round counter stays,
so new result ids never meet old ones), and `league_chunk.sh pack` packs the state again into
OUT_DIR; then `benchmarks/league_carry.sh OUT_DIR` lays it out for the card.
For a league whose evaluation setting changed mid-run: on 2026-12-22 the evaluator's mean
actions (deterministic) turned out not to be how the std-capped policies play, so the games of
chunks 2-3 were forgotten and are played again, sampled (RESULTS.md, issue 26).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def unpack(returned: pathlib.Path, state: pathlib.Path) -> None:
    """Every part league.sha256 names, unchanged, into `state`, as league_chunk.sh resumes one (it
    knows the parts' format: a gzipped tar, or a plain one from before 2026-12-23)."""
    if not (returned / "league.sha256").is_file():
        raise SystemExit(f"{returned}: no league.sha256 (league_chunk.sh's parts)")
    done = subprocess.run(["bash", str(ROOT / "benchmarks/league_chunk.sh"), "unpack", str(returned), str(state)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{returned}: the parts do not match league.sha256 or do not unpack\n{done.stdout}{done.stderr}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("returned", type=pathlib.Path)
    parser.add_argument("out", type=pathlib.Path)
    parser.add_argument("--source", default="evaluation", choices=("evaluation", "training"))
    args = parser.parse_args(argv)
    if args.out.exists() and any(args.out.iterdir()):
        parser.error(f"{args.out} is not empty")

    from services.league_db.store import LeagueStore

    with tempfile.TemporaryDirectory(prefix="league-forget-") as tmp:
        state = pathlib.Path(tmp)
        unpack(args.returned, state)
        store = LeagueStore(f"sqlite:///{state / 'league.sqlite'}", str(state / "blobs"))
        try:  # every run in the file (deploy_gpu.py names its run deploy-gpu, whatever the profile says)
            runs = [r[0] for r in store.db.query("SELECT run FROM runs")]
            deleted = {r: store.forget_source(r, args.source) for r in runs}
        finally:
            store.close()
        evaluator_state = state / "run" / "evaluator" / "state.json"
        if args.source == "evaluation" and evaluator_state.is_file():
            saved = json.loads(evaluator_state.read_text())
            evaluator_state.write_text(json.dumps({**saved, "elo": {}}, sort_keys=True))
        subprocess.run(["bash", str(ROOT / "benchmarks/league_chunk.sh"), "pack", str(state), str(args.out)],
                       check=True)
    names = sorted(p.name for p in args.out.glob("league.tar.part*"))
    print(json.dumps({"deleted": deleted, "parts": names, "out": str(args.out)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
