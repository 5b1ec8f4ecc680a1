"""A returned league state with one source's games forgotten (issue 26's league hour).

    python3 benchmarks/league_forget.py RETURNED_DIR OUT_DIR [--source evaluation]

RETURNED_DIR holds a chunk's league.tar.partNN and league.sha256 (benchmarks/league_chunk.sh).
The state is unpacked, `LeagueStore.forget_source` deletes that source's results, matrix cells,
totals (and, for evaluation, the ratings), the evaluator's Elo is reset (its round counter stays,
so new result ids never meet old ones), and the state is packed again into OUT_DIR the way
league_chunk.sh packs it; then `benchmarks/league_carry.sh OUT_DIR` lays it out for the card.
For a league whose evaluation setting changed mid-run: on 2026-12-22 the evaluator's mean
actions (deterministic) turned out not to be how the std-capped policies play, so the games of
chunks 2-3 were forgotten and are played again, sampled (RESULTS.md, issue 26).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import pathlib
import sys
import tarfile
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

PART_BYTES = 15 * 1024 * 1024  # league_chunk.sh's `split -b 15M`


def read_parts(folder: pathlib.Path) -> bytes:
    manifest = (folder / "league.sha256").read_text().split("\n")
    data = io.BytesIO()
    for line in filter(None, manifest):
        digest, name = line.split(maxsplit=1)
        part = (folder / name.strip()).read_bytes()
        if hashlib.sha256(part).hexdigest() != digest:
            raise SystemExit(f"{folder / name}: does not match league.sha256")
        data.write(part)
    return data.getvalue()


def write_parts(data: bytes, out: pathlib.Path) -> list[str]:
    out.mkdir(parents=True, exist_ok=True)
    lines = []
    for k in range(0, max(len(data), 1), PART_BYTES):
        name = f"league.tar.part{k // PART_BYTES:02d}"
        chunk = data[k:k + PART_BYTES]
        (out / name).write_bytes(chunk)
        lines.append(f"{hashlib.sha256(chunk).hexdigest()}  {name}\n")
    (out / "league.sha256").write_text("".join(lines))
    return [line.split()[1] for line in lines]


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
        with tarfile.open(fileobj=io.BytesIO(read_parts(args.returned))) as tar:
            tar.extractall(state, filter="tar")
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
        packed = io.BytesIO()
        with tarfile.open(fileobj=packed, mode="w") as tar:
            tar.add(state, arcname=".")
        names = write_parts(packed.getvalue(), args.out)
    print(json.dumps({"deleted": deleted, "parts": names, "out": str(args.out)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
