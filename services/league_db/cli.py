"""`pounce league standings | matrix | checkpoints | matches`: readable tables, or --json.

Reads through the running league_db service when one answers on the profile's endpoint, and
straight from the database file (read-only) when none does.
"""

from __future__ import annotations

import json
import sys
from typing import Any

from services.common.config import command_overrides
from services.league_db.service import load_service_file
from sim import outcome as outcomes


def _via_service(cfg, run: str, op: str, body: dict[str, Any]):
    from services.common.league_client import LeagueClient, LeagueUnavailable
    from services.common.zenoh_session import open_hub_client

    import zenoh

    try:
        session = open_hub_client(cfg.zenoh, cfg.league_db.endpoint)
    except zenoh.ZError:  # no router listening: no service runs
        return None
    try:
        return LeagueClient(session, run, timeout_s=1.5).call(op, body)
    except LeagueUnavailable:
        return None
    finally:
        session.close()


def _via_file(cfg, run: str, op: str, body: dict[str, Any]):
    from services.league_db.store import LeagueStore

    store = LeagueStore(cfg.league_db.db_url, cfg.league_db.blob_dir, read_only=True)
    try:
        return store.apply(op, run, body)
    finally:
        store.close()


def _fmt(v):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


def _table(rows: list[dict[str, Any]], columns: list[str]) -> str:
    if not rows:
        return "(none)"
    cells = [[_fmt(r.get(c)) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths))]
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths)) for row in cells]
    return "\n".join(lines)


def _matrix_table(m: dict[str, Any]) -> str:
    if not m["cells"]:
        return "(no results)"
    prey_win = {}
    for cell in outcomes.cells(m["cells"]):
        rate = outcomes.prey_win_rate(cell)
        prey_win[(cell.predator, cell.prey)] = f"{rate:.2f}/{outcomes.decided(cell)}" if rate is not None else "-/0"
    short = lambda s: s.split(":", 1)[-1]  # noqa: E731
    header = ["predator \\ prey"] + [short(p) for p in m["preys"]]
    rows = [[short(pred)] + [prey_win.get((pred, prey), ".") for prey in m["preys"]] for pred in m["predators"]]
    widths = [max(len(header[i]), *(len(r[i]) for r in rows)) for i in range(len(header))]
    out = ["prey win rate / decided games (falls excluded)", "  ".join(h.ljust(w) for h, w in zip(header, widths))]
    out += ["  ".join(v.ljust(w) for v, w in zip(r, widths)) for r in rows]
    return "\n".join(out)


def main(args) -> int:
    cfg = load_service_file(args.config, command_overrides(args))
    run = args.run or cfg.run.name
    body: dict[str, Any] = {}
    if getattr(args, "role", None):
        body["role"] = args.role
    if getattr(args, "source", None):
        body["source"] = args.source
    if getattr(args, "limit", None):
        body["limit"] = args.limit
    op = args.league_command
    result = _via_service(cfg, run, op, body)
    origin = "service"
    if result is None:
        try:
            result = _via_file(cfg, run, op, body)
        except FileNotFoundError as err:
            print(f"pounce league: no league_db answered and {err}", file=sys.stderr)
            return 1
        origin = "file"
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"run {run} ({'via the league_db service' if origin == 'service' else 'read from the database file'})")
    if op == "standings":
        for r in result:
            r["rating ± se"] = None if r["rating"] is None else f"{r['rating']:+.2f} ± {r['rating_se']:.2f}"
        print(_table(result, ["checkpoint_id", "role", "learner_step", "rating ± se", "elo", "games", "wins",
                              "losses", "falls", "win_rate", "nash_weight"]))
    elif op == "checkpoints":
        print(_table(result, ["id", "role", "learner_step", "env_steps", "parent_id", "size", "blob_sha256"]))
    elif op == "matches":
        print(_table(result, ["result_id", "predator_ckpt", "prey_ckpt", *outcomes.COLUMNS, "episodes", "source"]))
    else:
        print(_matrix_table(result))
    return 0
