"""The Rerun dashboard and replay: the only code that imports `rerun`.

    pounce dashboard [--config FILE] [--run R]      # live: a Rerun server + web viewer on 127.0.0.1
    pounce replay <result-id | file.mcap> [--out match.rrd]

The dashboard starts the Rerun CLI binary itself (`--serve-web --bind 127.0.0.1`: the Python
serve functions bind 0.0.0.0), by path, so it can stop it by pid; analytics are turned off
first. It then keeps the viewer fed, every `refresh_s`: the win-rate matrix as a heatmap
(`league/matrix`), each checkpoint's rating over time (`ratings/<role>/<checkpoint>`), the
learners' live counters from their status queryables (`learners/<role>/...`), the training curves
that the learners and the evaluator write to the run folder (`curves/...`: rates, speeds, action
std, losses, policy lag, the Nash value and rating curves), and every new evaluation
recording in 3D (`match/...`: robot geometry from the MJCF logged once as static, a transform per
link per step, motion traces, the per-step scalars), laid out by one blueprint.
"""

from __future__ import annotations

import json
import logging
import pathlib
import signal
import subprocess
import threading
import time
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from services.common.config import command_overrides
from services.dashboard.config import DashboardFile, load_dashboard_file
from sim import outcome as outcomes

MATCHES_SHOWN = 15  # the latest results in the matches view

log = logging.getLogger("pounce.dashboard")
MATCH_TIMELINE = "match_time"
WALL_TIMELINE = "wall_time"


def rerun_binary() -> pathlib.Path:
    import rerun_cli

    return pathlib.Path(rerun_cli.__file__).parent / "rerun"


def disable_analytics():
    subprocess.run([str(rerun_binary()), "analytics", "disable"], capture_output=True, timeout=30)


def blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name="latest match", origin="/world"),
                rrb.Horizontal(
                    rrb.TextDocumentView(name="standings", origin="/league/standings"),
                    rrb.TextDocumentView(name="latest matches", origin="/league/matches"),
                ),
                row_shares=[3, 2],
            ),
            rrb.Vertical(
                rrb.TensorView(name="prey win rate (predator x prey)", origin="/league/matrix"),
                rrb.TimeSeriesView(name="ratings (Bradley-Terry)", origin="/ratings"),
                rrb.TimeSeriesView(name="outcomes and speeds", origin="/curves/game"),
                rrb.TimeSeriesView(name="PPO", origin="/curves/ppo"),
                rrb.TimeSeriesView(name="league: Nash value, ratings", origin="/curves/league"),
                rrb.TimeSeriesView(name="learners", origin="/learners"),
                rrb.TimeSeriesView(name="match scalars", origin="/match"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


# --- the league as text: standings and the latest matches ---


def _cell(v, fmt: str = "{:.3f}") -> str:
    if v is None:
        return "–"
    return fmt.format(v) if isinstance(v, float) else str(v)


def standings_markdown(rows: list[dict[str, Any]], run: str) -> str:
    """The league's standings as a Markdown table, per role, best rating first."""
    lines = [f"**run {run}**: {len(rows)} checkpoints, refreshed {time.strftime('%H:%M:%S')}", ""]
    for role in ("predator", "prey"):
        mine = sorted((r for r in rows if r["role"] == role),
                      key=lambda r: (r["rating"] is None, -(r["rating"] or 0.0)))
        lines += [f"### {role}", "", "| checkpoint | step | rating ± se | Elo | games | win rate | Nash weight |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for r in mine:
            rating = "–" if r["rating"] is None else f"{r['rating']:+.2f} ± {r['rating_se']:.2f}"
            lines.append(f"| {r['checkpoint_id'].rsplit(':', 1)[-1]} | {_cell(r['learner_step'])} | {rating} "
                         f"| {_cell(r['elo'], '{:.0f}')} | {_cell(r['games'])} | {_cell(r['win_rate'])} "
                         f"| {_cell(r['nash_weight'])} |")
        if not mine:
            lines.append("| (none yet) | | | | | | |")
        lines.append("")
    return "\n".join(lines)


def matches_markdown(rows: list[dict[str, Any]], outcomes: tuple[str, ...]) -> str:
    """The latest results, newest first; a recorded one says how to replay it."""
    lines = ["| result | predator | prey | " + " | ".join(outcomes) + " | source | replay |",
             "|---|---|---|" + "---:|" * len(outcomes) + "---|---|"]
    for m in rows:
        replay = f"`pounce replay {m['result_id']}`" if m.get("recording") else ""
        lines.append(f"| {m['result_id']} | {m['predator_ckpt'].rsplit(':', 1)[-1]} | {m['prey_ckpt'].rsplit(':', 1)[-1]} | "
                     + " | ".join(str(m.get(o, 0)) for o in outcomes) + f" | {m['source']} | {replay} |")
    if not rows:
        lines.append("| (no results yet) |" + " |" * (len(outcomes) + 4))
    return "\n".join(lines)


# --- matches: geometry, transforms, scalars ---


# A metrics line's keys -> the curve they are drawn as (`curves/<group>/<name>`).
GAME_CURVES = ("locomotion_failure_rate", "prey_win_rate", "planar_speed/predator", "planar_speed/prey",
               "vs_same_era/prey_win_rate", "vs_league/prey_win_rate")  # a service learner's, per opponent group
PPO_CURVES = ("ppo/action_std", "ppo/approx_kl", "ppo/clip_fraction", "ppo/behaviour_kl", "loss/value",
              "loss/policy", "loss/entropy", "ppo/learning_rate")  # behaviour_kl: a service learner's (its data's lag)
LEAGUE_CURVES = ("nash_value", "latest/predator/rating", "latest/prey/rating", "best/predator/rating",
                 "best/prey/rating")


def curve_points(source: str, row: dict[str, Any]) -> dict[str, float]:
    """One metrics line of a learner (`learner_<role>`) or the evaluator -> entity path -> value."""
    out = {}
    if source == "evaluator":
        for k in LEAGUE_CURVES:
            if isinstance(row.get(k), (int, float)):
                out[f"curves/league/{k}"] = float(row[k])
        return out
    role = source.removeprefix("learner_")
    for k in GAME_CURVES:
        if isinstance(row.get(k), (int, float)):
            out[f"curves/game/{role}/{k}"] = float(row[k])
    for k in PPO_CURVES:
        v = row.get(f"{role}/{k}")
        if isinstance(v, (int, float)):
            out[f"curves/ppo/{role}/{k}"] = float(v)
    if isinstance(row.get("policy_lag/median"), (int, float)):
        out[f"curves/ppo/{role}/policy_lag"] = float(row["policy_lag/median"])
    return {k: v for k, v in out.items() if np.isfinite(v)}


class CurveFiles:
    """Follows the run folder's metrics files, handing out the lines written since the last look."""

    SOURCES = ("learner_predator", "learner_prey", "evaluator")

    def __init__(self, run_dir: pathlib.Path):
        self.run_dir = run_dir
        self.offsets = dict.fromkeys(self.SOURCES, 0)

    def new_rows(self):
        for source in self.SOURCES:
            path = self.run_dir / source / "metrics.jsonl"
            if not path.is_file():
                continue
            with open(path, "rb") as f:
                f.seek(self.offsets[source])
                data = f.read()
            end = data.rfind(b"\n") + 1  # a line still being written waits for the next look
            self.offsets[source] += end
            for line in data[:end].splitlines():
                try:
                    yield source, json.loads(line)
                except json.JSONDecodeError:
                    continue


def log_curves(rec: rr.RecordingStream, rows) -> int:
    n = 0
    for source, row in rows:
        if isinstance(row.get("time"), (int, float)):
            rec.set_time(WALL_TIMELINE, timestamp=float(row["time"]))
        for path, value in curve_points(source, row).items():
            rec.log(path, rr.Scalars(value))
        n += 1
    return n


def log_geometry(rec: rr.RecordingStream, model) -> None:
    """Robot links (boxes, capsules, spheres) and the floor, static, under world/<body>/geom_<i>."""
    import mujoco

    for g in range(model.ngeom):
        body = model.geom_bodyid[g]
        name = model.body(body).name
        size, kind = model.geom_size[g], model.geom_type[g]
        rgba = (np.clip(model.geom_rgba[g], 0, 1) * 255).astype(np.uint8)
        if body == 0:
            if kind == mujoco.mjtGeom.mjGEOM_PLANE and abs(model.geom_quat[g][0] - 1) < 1e-6:
                half = size[:2] if size[0] > 0 else (5.0, 5.0)
                rec.log("world/floor", rr.Boxes3D(half_sizes=[[half[0], half[1], 0.001]], colors=[[90, 90, 90]],
                                                  fill_mode="solid"), static=True)
            continue
        path = f"world/{name}/geom_{g}"
        w, x, y, z = model.geom_quat[g]
        rec.log(path, rr.Transform3D(translation=model.geom_pos[g], quaternion=rr.Quaternion(xyzw=[x, y, z, w])),
                static=True)
        if kind == mujoco.mjtGeom.mjGEOM_BOX:
            rec.log(path, rr.Boxes3D(half_sizes=[size[:3]], colors=[rgba], fill_mode="solid"), static=True)
        elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            rec.log(path, rr.Capsules3D(lengths=[2 * size[1]], radii=[size[0]], translations=[[0, 0, -size[1]]],
                                        colors=[rgba]), static=True)
        elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            rec.log(path, rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=[rgba], fill_mode="solid"), static=True)


def log_terrain(rec: rr.RecordingStream, layout_json: str | None) -> None:
    """A recorded match's terrain layout (services.common.recording.layout_json): its boxes
    under world/terrain and the safe zone, static. Nothing for a terrain without geometry."""
    layout = json.loads(layout_json) if layout_json else {}
    boxes = layout.get("boxes", [])
    if boxes:
        rec.log("world/terrain", rr.Boxes3D(
            centers=[b["centre"] for b in boxes], half_sizes=[b["half"] for b in boxes],
            quaternions=[rr.Quaternion(xyzw=[*b["quat"][1:], b["quat"][0]]) for b in boxes],
            colors=[[158, 140, 115]], fill_mode="solid"), static=True)
    if "zone" in layout:
        x0, y0, x1, y1 = layout["zone"]
        rec.log("world/safe_zone", rr.Boxes3D(centers=[[(x0 + x1) / 2, (y0 + y1) / 2, 0.002]],
                                              half_sizes=[[(x1 - x0) / 2, (y1 - y0) / 2, 0.002]],
                                              colors=[[50, 200, 80, 90]], fill_mode="solid"), static=True)


def log_match(rec: rr.RecordingStream, match: dict[str, Any], dt_s: float) -> None:
    """A recording (services.common.recording.read_match) on the match timeline."""
    traces: dict[str, list] = {"pred": [], "prey": []}
    for t, (tf, step) in enumerate(zip(match["transforms"], match["steps"])):
        rec.set_time(MATCH_TIMELINE, duration=t * dt_s)
        for name, (xyz, xyzw) in tf.items():
            rec.log(f"world/{name}", rr.Transform3D(translation=xyz, quaternion=rr.Quaternion(xyzw=xyzw)))
        for robot in traces:
            if f"{robot}/trunk" in tf:
                traces[robot].append(tf[f"{robot}/trunk"][0])
        for k, v in step.items():
            if k != "time_s":
                rec.log(f"match/{k}", rr.Scalars(v))
    colors = {"pred": [220, 60, 50], "prey": [60, 120, 220]}
    for robot, points in traces.items():
        if points:
            rec.log(f"world/trace/{robot}", rr.LineStrips3D([points], colors=[colors[robot]]), static=True)
    meta = match["metadata"]
    rec.log("match/info", rr.TextDocument("\n".join(f"{k}: {v}" for k, v in sorted(meta.items()))), static=True)


def replay(source: str, out: str | None, file: DashboardFile) -> pathlib.Path | None:
    """A recorded match into an .rrd (with `out`) or into a running dashboard."""
    from services.common.recording import read_match

    path = pathlib.Path(source)
    if not path.is_file():
        path = _recording_of(source, file)
    match = read_match(path)
    env = file.env.make(1)
    rec = rr.RecordingStream("pounce_replay", recording_id=path.stem)
    if out:
        rec.save(out, default_blueprint=blueprint())
    else:
        rec.connect_grpc(f"rerun+http://127.0.0.1:{file.dashboard.grpc_port}/proxy", default_blueprint=blueprint())
    log_geometry(rec, env.mj_model)
    log_terrain(rec, match["metadata"].get("terrain_layout"))
    log_match(rec, match, env.ctrl_dt_s)
    rec.flush()
    rec.disconnect()
    return pathlib.Path(out) if out else None


def _recording_of(result_id: str, file: DashboardFile) -> pathlib.Path:
    from services.common.league_client import LeagueClient
    from services.common.zenoh_session import open_session

    with open_session(file.zenoh) as session:
        for m in LeagueClient(session, file.run.name).matches(limit=10_000, source="evaluation"):
            if m["result_id"] == result_id:
                if not m["recording"]:
                    raise ValueError(f"match {result_id!r} has no recording")
                return pathlib.Path(m["recording"])
    raise ValueError(f"no evaluation match {result_id!r} in run {file.run.name!r}")


# --- the live dashboard ---


class Dashboard:
    def __init__(self, file: DashboardFile):
        self.file, self.cfg = file, file.dashboard
        self.run = file.run.name
        self.stop = threading.Event()
        self.server: subprocess.Popen | None = None
        self.shown: set[str] = set()

    def start_server(self):
        disable_analytics()
        self.server = subprocess.Popen(
            [str(rerun_binary()), "--serve-web", "--bind", "127.0.0.1", "--port", str(self.cfg.grpc_port),
             "--web-viewer-port", str(self.cfg.web_port), "--server-memory-limit", self.cfg.memory_limit],
            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
        )
        log.info("Rerun server pid %d: open %s", self.server.pid, self.cfg.viewer_url)

    def serve(self):
        from services.common.league_client import LeagueClient, LeagueError, LeagueUnavailable
        from services.common.zenoh_session import open_session

        self.start_server()
        env = self.file.env.make(1)
        rec = rr.RecordingStream("pounce_dashboard", recording_id=f"dashboard-{self.run}")
        url = f"rerun+http://127.0.0.1:{self.cfg.grpc_port}/proxy"
        for _ in range(50):  # the server takes a moment to listen
            try:
                rec.connect_grpc(url, default_blueprint=blueprint())
                break
            except Exception:
                time.sleep(0.2)
        log_geometry(rec, env.mj_model)
        curves = CurveFiles(pathlib.Path(self.cfg.run_dir.format(run=self.run)))
        try:
            with open_session(self.file.zenoh) as session:
                league = LeagueClient(session, self.run, timeout_s=5.0)
                while not self.stop.is_set():
                    rec.set_time(WALL_TIMELINE, timestamp=time.time())
                    matches = []
                    try:
                        matches = self.log_league(rec, league)
                    except (LeagueError, LeagueUnavailable) as err:
                        log.warning("league_db: %s", err)
                    self.log_learners(rec, session)
                    log_curves(rec, curves.new_rows())
                    rec.set_time(WALL_TIMELINE, timestamp=time.time())
                    self.log_new_recordings(rec, matches, env.ctrl_dt_s)
                    if self.server.poll() is not None:
                        raise RuntimeError(f"the Rerun server exited with {self.server.returncode}")
                    self.stop.wait(self.cfg.refresh_s)
        finally:
            rec.flush()
            rec.disconnect()
            self.server.terminate()
            try:
                self.server.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.server.kill()

    def log_league(self, rec, league):
        m = league.matrix()
        index = {c: i for i, c in enumerate(m["predators"])}, {c: j for j, c in enumerate(m["preys"])}
        rate = np.full((len(m["predators"]), len(m["preys"])), np.nan, np.float32)
        for cell in outcomes.cells(m["cells"]):
            win_rate = outcomes.prey_win_rate(cell)
            if win_rate is not None and cell.predator in index[0] and cell.prey in index[1]:
                rate[index[0][cell.predator], index[1][cell.prey]] = win_rate
        if rate.size:
            rec.log("league/matrix", rr.Tensor(rate, dim_names=("predator", "prey")))
        standings = league.standings()
        rec.log("league/standings", rr.TextDocument(standings_markdown(standings, self.run),
                                                    media_type=rr.MediaType.MARKDOWN))
        matches = league.matches(limit=MATCHES_SHOWN)
        rec.log("league/matches", rr.TextDocument(matches_markdown(matches, outcomes.COLUMNS),
                                                  media_type=rr.MediaType.MARKDOWN))
        for row in standings:
            if row["rating"] is not None:
                step = row["checkpoint_id"].rsplit(":", 1)[-1]
                rec.log(f"ratings/{row['role']}/{step}", rr.Scalars(row["rating"]))
        return matches

    def log_learners(self, rec, session):
        from services.common import keys
        from services.common.plumbing import query_status

        for s in query_status(session, keys.status_any(self.run), timeout_s=1.0):
            if s.get("service") == "learner":
                for k in ("version", "updates", "dropped_stale"):
                    rec.log(f"learners/{s['role']}/{k}", rr.Scalars(s["counters"].get(k, 0)))
                for k, v in (s.get("metrics") or {}).items():
                    rec.log(f"learners/{s['role']}/{k}", rr.Scalars(v))

    def log_new_recordings(self, rec, matches: list[dict[str, Any]], dt_s: float):
        """The newest recorded match not shown yet, found through its result's `recording`
        field (the evaluator's path), drawn in 3D; older ones stay one replay away."""
        from services.common.recording import read_match

        new = [m for m in matches if m.get("recording") and m["result_id"] not in self.shown]  # newest first
        for m in new:
            path = pathlib.Path(m["recording"])
            if path.is_file():
                match = read_match(path)
                log_terrain(rec, match["metadata"].get("terrain_layout"))
                log_match(rec, match, dt_s)
                break
        self.shown.update(m["result_id"] for m in new)


def main(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    file = load_dashboard_file(args.config, command_overrides(args, {
        "run.name": getattr(args, "run", None), "dashboard.grpc_port": getattr(args, "grpc_port", None),
        "dashboard.web_port": getattr(args, "web_port", None)}))
    dash = Dashboard(file)
    signal.signal(signal.SIGTERM, lambda *_: dash.stop.set())
    signal.signal(signal.SIGINT, lambda *_: dash.stop.set())
    dash.serve()
    return 0


def replay_main(args) -> int:
    file = load_dashboard_file(args.config, command_overrides(args, {"run.name": getattr(args, "run", None)}))
    out = replay(args.match, args.out, file)
    print(f"wrote {out}" if out else "sent to the dashboard")
    return 0

