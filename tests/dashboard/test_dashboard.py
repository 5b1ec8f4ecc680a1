"""Recordings and the dashboard: an MCAP match read back message by message and checked by
Rerun, an .rrd written headlessly that Rerun verifies, and a dashboard bound to loopback only."""

import pathlib
import subprocess
import sys
import time

import jax
import mujoco
import numpy as np
import pytest

from services.common import recording
from sim import make_env
from sim.networks import PolicyNetworks, policy_params
from sim.rollout import RECORDED_SCALARS, make_match_runner
from sim.scene import ROLES
from tests.league_db.conftest import ROOT, free_port

RERUN = pathlib.Path(sys.executable).parent / "rerun"


@pytest.fixture(scope="module")
def match(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("recording")
    env = make_env("flat", obs="privileged", num_envs=2, episode_steps=20)
    networks = PolicyNetworks(env.obs_size["actor"], env.obs_size["critic"], env.action_size)
    params = {r: jax.tree_util.tree_map(lambda x: np.stack([np.asarray(x)]),
                                        policy_params(networks.init(jax.random.PRNGKey(i))))
              for i, r in enumerate(ROLES)}
    runner = jax.jit(make_match_runner(env, networks, groups=1, deterministic=False, steps_per_check=5,
                                       record_lanes=1))
    _, res = runner(params, env.reset(jax.random.PRNGKey(0)), jax.random.PRNGKey(1))
    res = jax.device_get(res)
    length = int(res.length[0])
    # A constrained-terrain lane's layout: one wall (the second slot is parked) and a safe zone.
    layout = {"level": 3, "centre": np.array([[1.0, 0.0, 0.3], [0.0, 0.0, -5.0]]),
              "quat": np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0]]), "half": np.array([[0.06, 1.0, 0.3], [0.01] * 3]),
              "zone": np.array([3.6, 3.6, 5.0, 5.0])}
    meta = {"result_id": "eval:t:r0:a:b", "predator_ckpt": "t:predator:1", "prey_ckpt": "t:prey:1",
            "seeds": [0, 0, 0, 0], "outcome": "timeout", "episode_steps": length,
            "terrain_layout": recording.layout_json(layout)}
    path = recording.write_match(tmp / "m.mcap", env.mj_model, res.qpos[:length, 0], res.scalars[:length, 0],
                                 env.ctrl_dt_s, meta)
    return env, res, length, path, meta, tmp


def test_a_recorded_match_reads_back_message_by_message(match):
    env, res, length, path, meta, _ = match
    assert path.is_file() and not path.with_name(path.name + ".tmp").exists()
    back = recording.read_match(path)
    assert back["metadata"] == {k: str(v) for k, v in meta.items()}
    assert len(back["transforms"]) == len(back["steps"]) == length
    bodies = recording.robot_bodies(env.mj_model)
    assert all(len(tf) == len(bodies) for tf in back["transforms"])
    assert np.allclose(np.diff(back["log_times"]), env.ctrl_dt_s * 1e9)
    assert abs(back["log_times"][0] / 1e9 - time.time()) < 3600  # wall-clock, not 1970
    for t in (0, length - 1):
        pred_root = res.qpos[t, 0, env.ids.predator.root_qpos : env.ids.predator.root_qpos + 3]
        np.testing.assert_allclose(back["transforms"][t]["pred/trunk"][0], pred_root, atol=1e-5)
        want = dict(zip(recording.STEP_FIELDS[1:], res.scalars[t, 0]))
        for k, v in want.items():
            assert back["steps"][t][k] == pytest.approx(float(v), abs=1e-5)
    assert len(RECORDED_SCALARS) == len(recording.STEP_FIELDS) - 1


def test_an_independent_reader_finds_the_geometry_frame_locked_to_the_links(match):
    """The plain `mcap` reader (no project code): a foxglove.SceneUpdate channel beside /tf whose
    entities are the robots' links, frame-locked, and the arena, terrain and safe zone in world."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    env, _, _, path, _, _ = match
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        channels = {c.topic: reader.get_summary().schemas[c.schema_id].name
                    for c in reader.get_summary().channels.values()}
        messages = list(reader.iter_decoded_messages(topics=["/scene", "/tf"]))
    assert channels["/scene"] == "foxglove.SceneUpdate" and channels["/tf"] == "foxglove.FrameTransforms"
    scenes = [m for m in messages if m[1].topic == "/scene"]
    assert len(scenes) == 1 and scenes[0][2].log_time <= messages[1][2].log_time  # drawn before the first pose
    entities = {e.frame_id: e for e in scenes[0][3].entities}
    links = {name for _, name in recording.robot_bodies(env.mj_model)}
    tf_frames = {x.child_frame_id for x in messages[1][3].transforms}
    drawn = set(entities) - {"world"}
    assert drawn <= tf_frames == links and {"pred/trunk", "prey/trunk", "pred/FL_calf", "prey/RR_calf"} <= drawn
    assert all(e.frame_locked for e in entities.values())
    trunk = entities["pred/trunk"].cubes[0]
    m = env.mj_model
    box = next(g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body("pred/trunk").id
               and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX)
    np.testing.assert_allclose([trunk.size.x, trunk.size.y, trunk.size.z], 2 * m.geom_size[box], rtol=1e-6)
    calf = entities["pred/FL_calf"]
    assert len(calf.cylinders) >= 1 and len(calf.spheres) >= 2  # a capsule: a cylinder and its two caps
    world = entities["world"]
    # the floor and four walls, the fixture's one live wall box and its safe zone
    assert len(world.cubes) == 5 + 1 + 1
    assert any(c.color.g > 0.7 and c.color.a < 1 for c in world.cubes)  # the safe zone, translucent green


def test_rerun_checks_the_mcap_file(match):
    path = match[3]
    done = subprocess.run([str(RERUN), "mcap", "check", str(path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr


def test_a_replay_written_headlessly_verifies_and_holds_the_entities(match, tmp_path):
    path = match[3]
    out = tmp_path / "m.rrd"
    done = subprocess.run([sys.executable, "-m", "services.cli", "replay", str(path), "--out", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(out)], capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    printed = subprocess.run([str(RERUN), "rrd", "print", "--verbose", str(out)], capture_output=True, text=True,
                             timeout=120).stdout
    for entity in ("/world/pred/trunk", "/world/prey/trunk", "/world/trace/pred", "/match/distance_m", "/world/floor",
                   "/world/terrain", "/world/safe_zone"):
        assert entity in printed, entity


def _listening(pids):
    """(address, port) of every listening TCP socket owned by `pids`."""
    inodes = set()
    for pid in pids:
        try:
            for fd in pathlib.Path(f"/proc/{pid}/fd").iterdir():
                target = str(fd.readlink()) if fd.is_symlink() else ""
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
        except OSError:
            continue
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in pathlib.Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:
                addr, port = f[1].split(":")
                out.append((addr, int(port, 16)))
    return out


def _children(pid):
    kids = []
    for p in pathlib.Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if int((p / "stat").read_text().rsplit(") ", 1)[1].split()[1]) == pid:
                    kids.append(int(p.name))
            except (OSError, IndexError, ValueError):
                continue
    return kids


def test_the_dashboard_binds_nothing_but_loopback(tmp_path):
    grpc, web, hub = free_port(), free_port(), free_port()
    profile = tmp_path / "profile.toml"
    profile.write_text(f'[run]\nname = "t"\n[zenoh]\nconnect = ["tcp/127.0.0.1:{hub}"]\n'
                       f'[dashboard]\ngrpc_port = {grpc}\nweb_port = {web}\nrun_dir = "{tmp_path}/run"\n')
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "dashboard", "--config", str(profile)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            server_pids = _children(proc.pid)
            sockets = _listening([proc.pid, *server_pids])
            if {grpc, web} <= {port for _, port in sockets}:
                break
            assert proc.poll() is None, proc.stdout.read().decode()[-3000:]
            time.sleep(0.5)
        else:
            pytest.fail(f"the dashboard never listened on {grpc} and {web}: {sockets}")
        loopback = {"0100007F", "00000000000000000000000001000000"}
        assert all(addr in loopback for addr, _ in sockets), sockets
    finally:
        proc.terminate()
        assert proc.wait(timeout=60) == 0
    alive = [p for p in server_pids if pathlib.Path(f"/proc/{p}").exists()]
    assert not alive, "the Rerun server outlived the dashboard"


def test_the_dashboard_follows_the_run_folders_curves(tmp_path):
    from services.common.metrics_log import MetricsLog
    from services.dashboard.app import CurveFiles, curve_points

    files = CurveFiles(tmp_path)
    assert list(files.new_rows()) == []  # nothing written yet
    with MetricsLog(tmp_path / "learner_prey" / "metrics.jsonl") as log:
        log.write({"time": 1.0, "prey_win_rate": 0.4, "planar_speed/prey": 0.7, "prey/ppo/action_std": 1.1,
                   "policy_lag/median": 1, "locomotion_failure_rate": float("nan"),
                   "vs_league/prey_win_rate": 0.3, "vs_league/episodes/caught": 7.0}, step=1)
    with open(tmp_path / "learner_prey" / "metrics.jsonl", "a") as f:
        f.write('{"time": 2.0, "prey_win')  # a line still being written
    (evaluator := tmp_path / "evaluator").mkdir()
    (evaluator / "metrics.jsonl").write_text('{"time": 1.5, "nash_value": 0.55, "latest/prey/rating": 0.2}\n')
    rows = list(files.new_rows())
    assert [source for source, _ in rows] == ["learner_prey", "evaluator"]
    points = curve_points(*rows[0])
    assert points == {"curves/game/prey/prey_win_rate": 0.4, "curves/game/prey/planar_speed/prey": 0.7,
                      "curves/game/prey/vs_league/prey_win_rate": 0.3,
                      "curves/ppo/prey/ppo/action_std": 1.1, "curves/ppo/prey/policy_lag": 1.0}  # NaN left out
    assert curve_points(*rows[1]) == {"curves/league/nash_value": 0.55, "curves/league/latest/prey/rating": 0.2}
    with open(tmp_path / "learner_prey" / "metrics.jsonl", "a") as f:
        f.write('_rate": 0.5}\n')  # the line is complete now: read once, from where the last look stopped
    assert [row["prey_win_rate"] for _, row in files.new_rows()] == [0.5]
    assert list(files.new_rows()) == []


class FakeLeague:
    """What the dashboard asks league_db, answered from memory."""

    def standings(self):
        return [
            {"checkpoint_id": "t:predator:20", "role": "predator", "learner_step": 20, "rating": 0.61,
             "rating_se": 0.12, "elo": 1042.0, "games": 48, "win_rate": 0.625, "nash_weight": 0.8},
            {"checkpoint_id": "t:predator:10", "role": "predator", "learner_step": 10, "rating": -0.2,
             "rating_se": 0.15, "elo": 986.0, "games": 40, "win_rate": 0.45, "nash_weight": 0.2},
            {"checkpoint_id": "t:prey:10", "role": "prey", "learner_step": 10, "rating": None, "rating_se": None,
             "elo": None, "games": 0, "win_rate": None, "nash_weight": None},
        ]

    def matrix(self):
        return {"predators": ["t:predator:20"], "preys": ["t:prey:10"], "cells": [["t:predator:20", "t:prey:10",
                                                                                   3, 1, 0, 0, 0, 4]]}

    def matches(self, limit):
        return [{"result_id": "eval:t:r7:a:b", "predator_ckpt": "t:predator:20", "prey_ckpt": "t:prey:10",
                 "caught": 3, "safe_zone": 1, "timeout": 0, "pred_fell": 0, "prey_fell": 0, "episodes": 4,
                 "source": "evaluation", "recording": "r7.mcap"},
                {"result_id": "train:t:9", "predator_ckpt": "t:predator:20", "prey_ckpt": "t:prey:10",
                 "caught": 1, "safe_zone": 0, "timeout": 0, "pred_fell": 0, "prey_fell": 0, "episodes": 1,
                 "source": "training", "recording": None}][:limit]


def test_the_dashboard_shows_standings_and_the_latest_matches(tmp_path):
    import rerun as rr

    from services.dashboard.app import Dashboard, blueprint, standings_markdown
    from services.dashboard.config import load_dashboard_file

    text = standings_markdown(FakeLeague().standings(), "t")
    predator, prey = text.split("### prey")
    assert predator.index("| 20 |") < predator.index("| 10 |")  # best rating first
    assert "+0.61 ± 0.12" in predator and "| 1042 |" in predator and "0.800" in predator
    assert "| 10 | 10 | – |" in prey  # unrated yet

    out = tmp_path / "league.rrd"
    rec = rr.RecordingStream("pounce_test", recording_id="standings")
    rec.save(str(out), default_blueprint=blueprint())
    Dashboard(load_dashboard_file(None, {"run.name": "t"})).log_league(rec, FakeLeague())
    rec.flush()
    rec.disconnect()
    printed = subprocess.run([str(RERUN), "rrd", "print", "--verbose", str(out)], capture_output=True, text=True,
                             timeout=120).stdout
    for entity in ("/league/standings", "/league/matches", "/league/matrix", "/ratings/predator/20"):
        assert entity in printed, entity

    class Capture:  # the archetypes as logged, to read their text back
        def __init__(self):
            self.logged = {}

        def log(self, path, archetype):
            self.logged[path] = archetype

    capture = Capture()
    Dashboard(load_dashboard_file(None, {"run.name": "t"})).log_league(capture, FakeLeague())
    docs = {k: v.text.as_arrow_array().to_pylist()[0] for k, v in capture.logged.items()
            if isinstance(v, rr.TextDocument)}
    assert set(docs) == {"league/standings", "league/matches"}
    assert "+0.61 ± 0.12" in docs["league/standings"]
    assert "`pounce replay eval:t:r7:a:b`" in docs["league/matches"]  # a recorded match says how to replay it
    assert "pounce replay train:t:9" not in docs["league/matches"] and "| train:t:9 |" in docs["league/matches"]


def test_the_dashboard_finds_a_new_recording_through_its_result(match, monkeypatch):
    """The newest recorded result not shown yet is drawn, found by its `recording` field."""
    from services.dashboard import app
    from services.dashboard.config import load_dashboard_file

    drawn = []
    monkeypatch.setattr(app, "log_match", lambda rec, m, dt: drawn.append(m["metadata"]["result_id"]))
    monkeypatch.setattr(app, "log_terrain", lambda rec, layout: None)
    dash = app.Dashboard(load_dashboard_file(None, {"run.name": "t"}))
    path = str(match[3])
    results = [{"result_id": "eval:t:r9", "recording": "/nowhere/gone.mcap"},  # newest, file missing
               {"result_id": "eval:t:r8", "recording": path},
               {"result_id": "train:t:1", "recording": None}]
    dash.log_new_recordings(None, results, 0.02)
    assert drawn == ["eval:t:r0:a:b"]  # the fixture's match, through the second result's path
    dash.log_new_recordings(None, results, 0.02)
    assert len(drawn) == 1  # shown once
