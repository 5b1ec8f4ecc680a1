"""Whom each learner trained against, from a league's returned state (issue 26).

    python3 benchmarks/opponent_mix.py STATE [--from-update 450] [--last 8] [--tail-s 60]
                                       [--skip-rollouts 6] [--json OUT]

STATE is an unpacked league state or league_chunk.sh's parts (as for league_report.py). Nothing
needs to run. From each learner's metrics.jsonl (one line per update):
- the share of its rollouts played against a frozen league checkpoint (`vs_league/rollouts`);
- the stretches of updates with no same-era data at all, and the last update that had some;
- its last `--last` updates, with same-era and league outcomes apart.
From league.sqlite's training results (one per actor rollout, attributed to both roles' latest
registered checkpoints, as the actors report them): each actor's stretches of one cell that end
in the last `--tail-s` seconds, with the prey's win rate over the whole stretch and without its
first `--skip-rollouts` rollouts (an assignment starts from fresh resets, and the first catches
of every lane come together). A side whose checkpoint was its role's newest at the time is
marked `live`: both live is a same-era game.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from checkpoint_outcomes import outcome_rates  # noqa: E402
from league_report import league_of, state_folder  # noqa: E402

from services.common.metrics_log import read_jsonl  # noqa: E402
from sim.outcome import COLUMNS as OUTCOMES  # noqa: E402
from sim.scene import ROLES  # noqa: E402


def _counts(row: dict, prefix: str) -> dict[str, int]:
    return {o: int(row.get(f"{prefix}episodes/{o}") or 0) for o in OUTCOMES}


def learner_mix(rows: list[dict], from_update: int, last: int) -> dict:
    """One learner's metrics lines -> its league share, same-era gaps and last updates."""
    rows = [r for r in rows if "update_step" in r and "rollouts" in r]
    if not rows:
        raise SystemExit("no learner metrics with update_step and rollouts")
    tail = []
    for r in rows[-last:]:
        league = _counts(r, "vs_league/")
        same_era = {o: n - league[o] for o, n in _counts(r, "").items()}
        tail.append({"update": r["update_step"], "rollouts": r["rollouts"],
                     "vs_league_rollouts": int(r.get("vs_league/rollouts") or 0),
                     "same_era": same_era, "vs_league": league})
    window = [r for r in rows if r["update_step"] >= from_update]
    gaps, start, prev = [], None, None
    for r in window:
        league_only = int(r.get("vs_league/rollouts") or 0) >= r["rollouts"]
        if league_only and start is None:
            start = r["update_step"]
        elif not league_only and start is not None:
            gaps.append([start, prev])
            start = None
        prev = r["update_step"]
    if start is not None:
        gaps.append([start, prev])
    lengths = [b - a + 1 for a, b in gaps]
    with_same_era = [r["update_step"] for r in rows if int(r.get("vs_league/rollouts") or 0) < r["rollouts"]]
    rollouts = sum(r["rollouts"] for r in window)
    return {
        "updates": [rows[0]["update_step"], rows[-1]["update_step"]],
        "from_update": from_update,
        "vs_league_share": sum(int(r.get("vs_league/rollouts") or 0) for r in window) / rollouts if rollouts else None,
        "league_only_stretches": {"count": len(gaps), "longest": max(lengths, default=0),
                                  "mean": sum(lengths) / len(lengths) if lengths else 0.0, "ranges": gaps},
        "last_update_with_same_era": with_same_era[-1] if with_same_era else None,
        "last_updates": tail,
    }


def actor_stretches(results: list[tuple], checkpoints: list[tuple], tail_s: float, skip: int) -> list[dict]:
    """Training results (created, predator_ckpt, prey_ckpt, *counts, seeds) in time order and the
    checkpoints (id, role, created) -> each actor's runs of one cell, with the same sides live,
    that end in the last tail_s seconds."""
    def newest(role, t):
        ids = [c for c, r, made in checkpoints if r == role and made <= t]
        return ids[-1] if ids else None

    by_actor: dict[int, list[dict]] = {}
    for created, pred, prey, *rest in results:
        counts, seeds = dict(zip(OUTCOMES, map(int, rest[:len(OUTCOMES)]))), json.loads(rest[len(OUTCOMES)])
        actor = int(seeds[1]) if len(seeds) > 1 else 0  # the actors' seeds: [seed, actor index, sequence]
        runs = by_actor.setdefault(actor, [])
        live = [role for role, ckpt in zip(ROLES, (pred, prey)) if newest(role, created) == ckpt]
        if not runs or (runs[-1]["predator"], runs[-1]["prey"], runs[-1]["live"]) != (pred, prey, live):
            runs.append({"actor": actor, "predator": pred, "prey": prey, "live": live, "start": created,
                         "rows": []})
        runs[-1]["end"] = created
        runs[-1]["rows"].append(counts)
    last = max((r[0] for r in results), default=0.0)
    out = []
    for runs in by_actor.values():
        for run in runs:
            if run["end"] < last - tail_s:
                continue
            rows = run.pop("rows")
            total = {o: sum(c[o] for c in rows) for o in OUTCOMES}
            settled = {o: sum(c[o] for c in rows[skip:]) for o in OUTCOMES}
            out.append({**run, "rollouts": len(rows), "counts": total,
                        "prey_win": outcome_rates(total)["prey_win"],
                        "skipped_rollouts": min(skip, len(rows)), "counts_after_skip": settled,
                        "prey_win_after_skip": outcome_rates(settled)["prey_win"]})
    return sorted(out, key=lambda r: (r["start"], r["actor"]))


def _rate(r: dict) -> str:
    if not r["n"]:
        return "–"
    return f"{r['rate']:.3f} ({r['ci95'][0]:.3f}–{r['ci95'][1]:.3f}, of {r['n']})"


def markdown(report: dict) -> str:
    lines = []
    for role, mix in report["learners"].items():
        gaps = mix["league_only_stretches"]
        lines += [f"**{role}** (updates {mix['updates'][0]}–{mix['updates'][1]}; from {mix['from_update']}): "
                  f"vs-league share {mix['vs_league_share']:.2f}; {gaps['count']} stretches with no same-era data "
                  f"(longest {gaps['longest']}, mean {gaps['mean']:.1f}); last update with same-era data: "
                  f"{mix['last_update_with_same_era']}", "",
                  "| update | rollouts (league) | same-era caught / timeout | league caught / timeout |",
                  "|---:|---:|---:|---:|"]
        for t in mix["last_updates"]:
            s, v = t["same_era"], t["vs_league"]
            lines.append(f"| {t['update']} | {t['rollouts']} ({t['vs_league_rollouts']}) | "
                         f"{s['caught']} / {s['timeout']} | {v['caught']} / {v['timeout']} |")
        lines.append("")
    lines += [f"Training results, each actor's stretches ending in the last {report['tail_s']:g} s:", "",
              "| actor | predator | prey | live | seconds before the end | rollouts | caught / timeout | prey win "
              f"| without the first {report['skip_rollouts']} |", "|---:|---|---|---|---|---:|---:|---|---|"]
    end = report["last_result_time"]
    for s in report["actor_stretches"]:
        short = lambda ckpt: ckpt.rsplit(":", 1)[-1].lstrip("0") or "0"  # noqa: E731
        lines.append(f"| {s['actor']} | {short(s['predator'])} | {short(s['prey'])} | {' + '.join(s['live']) or '–'} "
                     f"| {end - s['start']:.0f} → {end - s['end']:.0f} | {s['rollouts']} | "
                     f"{s['counts']['caught']} / {s['counts']['timeout']} | {_rate(s['prey_win'])} | "
                     f"{_rate(s['prey_win_after_skip'])} |")
    return "\n".join(lines)


def report(state: pathlib.Path, from_update: int, last: int, tail_s: float, skip: int, run: str | None) -> dict:
    learners = {}
    for role in ROLES:
        path = state / "run" / f"learner_{role}" / "metrics.jsonl"
        if not path.is_file():
            raise SystemExit(f"{state}: no {path.relative_to(state)}")
        learners[role] = learner_mix(read_jsonl(path), from_update, last)
    with league_of(state, run) as (store, run):
        checkpoints = store.db.query("SELECT id, role, created FROM checkpoints WHERE run = ? ORDER BY created",
                                     (run,))
        results = store.db.query(
            f"SELECT created, predator_ckpt, prey_ckpt, {', '.join(OUTCOMES)}, seeds FROM results"
            " WHERE run = ? AND source = 'training' ORDER BY created", (run,))
    return {"run": run, "learners": learners, "tail_s": tail_s, "skip_rollouts": skip,
            "last_result_time": max((r[0] for r in results), default=None),
            "actor_stretches": actor_stretches(results, checkpoints, tail_s, skip)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("state", type=pathlib.Path, help="an unpacked league state, or league_chunk.sh's parts")
    parser.add_argument("--from-update", type=int, default=0, help="count league shares and stretches from here")
    parser.add_argument("--last", type=int, default=8, help="list each learner's last N updates")
    parser.add_argument("--tail-s", type=float, default=60.0, help="actor stretches ending in the last N seconds")
    parser.add_argument("--skip-rollouts", type=int, default=6, help="rollouts of a stretch left out of its settled rate")
    parser.add_argument("--run", help="the league run in the database (default: its only one)")
    parser.add_argument("--json", type=pathlib.Path)
    args = parser.parse_args(argv)
    if args.last < 1 or args.tail_s <= 0 or args.skip_rollouts < 0:
        parser.error("--last must be >= 1, --tail-s > 0 and --skip-rollouts >= 0")
    with tempfile.TemporaryDirectory(prefix="opponent-mix-") as tmp:
        rep = report(state_folder(args.state, pathlib.Path(tmp)), args.from_update, args.last, args.tail_s,
                     args.skip_rollouts, args.run)
    if args.json:
        args.json.write_text(json.dumps(rep, indent=1) + "\n")
    print(markdown(rep))
    return 0


if __name__ == "__main__":
    sys.exit(main())
