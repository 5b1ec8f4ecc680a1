"""Profiles: every shipped one validates, wrong keys and values are refused with their path,
several-host tables merge, the TOML writer round-trips, and card placement is checked."""

import subprocess
import sys
import tomllib

import pytest

from deploy.profile import dump_toml, load_deploy, read_profile, resolve
from deploy.supervisor import check_devices
from services.common.config import HUB_ENDPOINT, ConfigError
from tests.league_db.conftest import ROOT


def check(target, *extra):
    return subprocess.run([sys.executable, "-m", "deploy.profile", str(target), *extra], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("name", ["local", "gpu", "multigpu", "cluster", str(ROOT / "benchmarks/league_rehearsal_cpu.toml")])
def test_every_shipped_profile_validates(name):
    done = check(name)
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize("body, message", [
    ('[learner]\ncheckpoint_evry = 3\n', "learner.'checkpoint_evry'"),
    ('[actor_pool]\nnum_envs = "many"\n', "actor_pool.num_envs: expected an integer"),
    ('[deploy]\nservices = ["league_db", "bogus"]\n', "unknown service 'bogus'"),
    ('[evaluator]\ncell_choice = "random"\n', "cell_choice"),
    ('[zenoh]\ntls_root_ca = "ca.pem"\n', "go together"),
    ('[nonsense]\nx = 1\n', "unknown key 'nonsense'"),
    ('[curriculum]\nmin_episodes = 0\n', "min_episodes"),
    ('[estimator]\nminibatchez = 2\n', "estimator.'minibatchez'"),
    ('[deploy]\nmps = true\n', "deploy.mps needs deploy.platform = gpu"),
    ('[deploy]\nplatform = "gpu"\n[deploy.mps_thread_percentage]\nactor_pool = 80\n', "needs deploy.mps = true"),
    ('[deploy]\nplatform = "gpu"\nmps = true\n[deploy.mps_thread_percentage]\nactor_pool = 120\n',
     "mps_thread_percentage.actor_pool must be in 0..100"),
    ('[env.actuators]\nkp = -25.0\n', "actuators.kp must be a positive number"),
    ('[env.reward.prey]\ncatch = 50.0\n', "env.reward.prey.'catch'"),
    ('[env]\nspawn_max_separation_m = 1.0\n', "spawn_max_separation_m 1.0 must be at least"),
    ('[env.arena]\nhalf_size_m = 0.5\n', "leaves no room"),
    ('[deploy]\nengine = "swarm"\n', "deploy.engine must be one of embedded, ray"),
    ('[deploy]\nengine = "ray"\n', "needs ray.address"),
    ('[deploy]\nengine = "ray"\nservices = ["league_db", "dashboard"]\n[ray]\naddress = "10.0.0.1:6379"\ncredentials = "c"\n', "does not run on the Ray engine"),
    ('[deploy]\nengine = "ray"\n[ray]\naddress = "10.0.0.1:6379"\ncredentials = "c"\n[zenoh]\nmode = "client"\n', "remove [zenoh]"),
    ('[deploy]\nengine = "ray"\n[ray]\naddress = "10.0.0.1:6379"\ncredentials = "c"\n[league_db]\nendpoint = "tls/10.0.0.1:7447"\n', "remove league_db.endpoint"),
    ('[ray]\nhub_port = 0\n', "ray.hub_port must be a TCP port"),
    ('[ray.num_gpus]\nlearner = -1.0\n', "ray.num_gpus.learner must be in"),
    ('[env]\nimpl = "cuda"\n', "impl must be one of jax, warp"),
    ('[env.warp]\nconstraint_rows_per_env = 0\n', "constraint_rows_per_env must be >= 1"),
    ('[learner]\ntrajectories_per_update = 2\n[actor_pool]\nworkers = 2\nmax_rollouts_per_version = 1\n',
     "only supplier"),
    ('[learner]\ntrajectories_per_update = 3\n[actor_pool]\nworkers = 1\nmatchmaking = false\n'
     'max_rollouts_per_version = 2\n', "sends fewer trajectories per version"),
    ('[evaluator]\nmax_episodes_per_cell = -1\n', "max_episodes_per_cell must be >= 0"),
])
def test_a_wrong_key_or_value_is_refused_with_its_path(tmp_path, body, message):
    path = tmp_path / "p.toml"
    path.write_text('[run]\nname = "x"\n' + body)
    done = check(path)
    assert done.returncode == 2 and message in done.stderr, done.stderr


def test_retired_host_tables_point_to_the_ray_cluster_and_the_toml_writer_round_trips(tmp_path):
    path = tmp_path / "old.toml"
    path.write_text('[run]\nname = "x"\n[hosts.hub.deploy]\nservices = ["league_db"]\n')
    with pytest.raises(ConfigError, match="retired: several machines run the league on a Ray cluster"):
        read_profile(path)
    done = check(path)
    assert done.returncode == 2 and "deploy/profiles/cluster.toml" in done.stderr, done.stderr
    cluster = read_profile(resolve("cluster"))
    assert tomllib.loads(dump_toml(cluster)) == cluster


def test_card_placement_is_checked_against_the_host():
    path = resolve("multigpu")
    sections = load_deploy(read_profile(path))
    assert check_devices(sections, cards=4) is None
    assert "this host has 2 card(s)" in check_devices(sections, cards=2)
    assert "no GPU" in check_devices(sections, cards=None)
    local = resolve("local")
    assert check_devices(load_deploy(read_profile(local)), cards=None) is None


def test_the_supervisor_reads_other_sections_through_the_typed_loader(tmp_path):
    """Its views of [league_db], [actor_pool] and [zenoh]: only the keys it needs, with the
    loader's types and errors (deploy.profile check validates the rest of those sections)."""
    sections = load_deploy(read_profile(resolve("multigpu")))
    assert sections.actor_pool.devices and all(isinstance(d, str) for d in sections.actor_pool.devices)
    local = load_deploy(read_profile(resolve("local")))
    assert local.league_db.endpoint == HUB_ENDPOINT and local.zenoh.connect == (HUB_ENDPOINT,)
    mapping = read_profile(resolve("local"))
    custom = load_deploy({**mapping, "league_db": {**mapping.get("league_db", {}), "endpoint": "tcp/127.0.0.1:7999"},
                          "zenoh": {"connect": ["tcp/127.0.0.1:7999"]}})
    assert custom.league_db.endpoint == "tcp/127.0.0.1:7999" and custom.zenoh.connect == ("tcp/127.0.0.1:7999",)
    with pytest.raises(ConfigError, match="actor_pool.devices"):
        load_deploy({**mapping, "actor_pool": {"devices": "0"}})  # a string, not a list of cards
    with pytest.raises(ConfigError, match="zenoh"):
        load_deploy({**mapping, "zenoh": {"mode": "hub"}})


def test_the_placement_spreads_every_card_alike_and_the_deploy_script_uses_per_role_cards():
    from deploy.placement import spread
    from deploy.profile import Devices

    one = spread(1)
    assert (one.learner_predator, one.learner_prey, one.actor_devices) == ("0", "0", ("0", "0"))
    assert not one.data_parallel and one.learner_fraction * 2 + one.worker_fraction * 2 <= 1.0
    four = spread(4, workers_per_card=2)
    assert (four.learner_predator, four.learner_prey) == ("0,1", "2,3") and four.data_parallel
    assert sorted(four.actor_devices) == ["0", "0", "1", "1", "2", "2", "3", "3"]
    assert four.learner_fraction + 2 * four.worker_fraction <= 1.0  # what one card carries
    three = spread(3)
    assert three.learner_prey == "1,2" and three.data_parallel
    text = tomllib.loads(four.toml())
    assert text["actor_pool"]["devices"] == list(four.actor_devices) and text["learner"]["data_parallel"] is True
    with pytest.raises(ValueError, match="at least one card"):
        spread(0)
    devices = Devices(learner="0", learner_prey="2,3")
    assert devices.of("learner_prey") == "2,3" and devices.of("learner_predator") == "0"
    assert devices.of("actor_pool") == ""


def test_the_supervisor_says_the_dashboard_url_once_its_viewer_listens(tmp_path, capsys):
    import socket

    from deploy.supervisor import Supervisor

    with socket.socket() as probe:  # a free port
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    path = tmp_path / "p.toml"
    path.write_text(f'[deploy]\nrun_dir = "{tmp_path}/run"\n[dashboard]\nweb_port = {port}\ngrpc_port = 9999\n')
    supervisor = Supervisor(path, load_deploy(read_profile(path)), ("dashboard",))
    url = f"http://127.0.0.1:{port}/?url=rerun%2Bhttp://127.0.0.1:9999/proxy"
    assert supervisor.dashboard_url == url
    fake = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        supervisor.managed["dashboard"].proc = fake
        supervisor._announce_dashboard()
        assert "dashboard up" not in capsys.readouterr().out  # nothing listens yet
        with socket.socket() as viewer:
            viewer.bind(("127.0.0.1", port))
            viewer.listen()
            supervisor._announce_dashboard()
            supervisor._announce_dashboard()
            out = capsys.readouterr().out
        assert out.count(f"dashboard up: open {url}") == 1, out
    finally:
        fake.kill()
        fake.wait()
    assert Supervisor(path, load_deploy(read_profile(path)), ("league_db",)).dashboard_url is None


def test_a_growing_service_log_rotates_and_the_writer_keeps_appending(tmp_path):
    from deploy.supervisor import rotate_log

    log = tmp_path / "actor_pool.log"
    writer = open(log, "ab")  # as the supervisor opens a child's log
    try:
        assert not rotate_log(log, 0.001, 2)  # nothing yet
        for generation in range(4):
            writer.write(f"generation {generation}\n".encode() * 200)
            writer.flush()
            assert rotate_log(log, 0.001, 2)  # 1 kB cap
            assert log.stat().st_size == 0
        writer.write(b"after\n")
        writer.flush()
    finally:
        writer.close()
    assert log.read_bytes() == b"after\n"  # appended at the start of the emptied file, no hole
    assert log.with_name("actor_pool.log.1").read_text().startswith("generation 3")
    assert log.with_name("actor_pool.log.2").read_text().startswith("generation 2")
    assert not log.with_name("actor_pool.log.3").exists()  # two backups kept
    assert not rotate_log(log, 0, 2)  # 0: never


def test_the_supervisor_reads_milestones_from_the_logs_as_they_grow(tmp_path):
    from deploy.supervisor import LogTail
    from services.common.progress import milestones

    log = tmp_path / "evaluator.log"
    log.write_text("2026 evaluator INFO progress: an old run's milestone\n")
    tail = LogTail(log)  # starts at the end: the old line is not news
    assert tail.read_new() == ""
    with open(log, "a") as f:
        f.write("2026 evaluator INFO progress: evaluator compiled for 4 envs in 3.0 s\nnoise\n2026 INFO progr")
    assert milestones(tail.read_new()) == ["evaluator compiled for 4 envs in 3.0 s"]
    with open(log, "a") as f:
        f.write("ess: round 1: done\n")  # the rest of a line that was half written
    assert milestones(tail.read_new()) == ["round 1: done"]
    log.write_text("progress: after rotation\n")  # emptied and written again: read from its start
    assert milestones(tail.read_new()) == ["after rotation"]


def test_pounce_up_status_down_are_the_deploy_commands(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text(f'[run]\nname = "nothing"\n[deploy]\nrun_dir = "{tmp_path}/run"\n')
    # from another directory, the profile named relative to it
    status = subprocess.run([sys.executable, "-m", "services.cli", "status", "--profile", "p.toml", "--no-query"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=60,
                            env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    assert status.returncode == 1 and "no run 'nothing'" in status.stderr, (status.returncode, status.stderr)
    helped = subprocess.run([sys.executable, "-m", "services.cli", "up", "--help"], cwd=ROOT, capture_output=True,
                            text=True, timeout=60)
    assert helped.returncode == 0 and "--detach" in helped.stdout
    listed = subprocess.run([sys.executable, "-m", "services.cli", "--help"], cwd=ROOT, capture_output=True, text=True,
                            timeout=60)
    assert all(name in listed.stdout for name in ("up", "status", "down", "export"))


def test_scale_is_the_ray_engine_s(tmp_path):
    done = subprocess.run([sys.executable, "-m", "deploy.supervisor", "scale", "--profile", "local", "--workers", "2"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "scale is the Ray engine's" in done.stderr, done.stderr


def test_warp_is_checked_against_what_is_installed_here(tmp_path, monkeypatch):
    import importlib.util

    import deploy.profile

    path = tmp_path / "warp.toml"
    path.write_text('[run]\nname = "x"\n[env]\nimpl = "warp"\n')
    site = tmp_path / "site" / "warp"
    (site / "bin").mkdir(parents=True)
    (site / "__init__.py").write_text("")
    found = {"warp": None}
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: (
        found[name] if name in found else real(name, *a)))
    with pytest.raises(ConfigError, match=r'needs warp-lang, which is not installed here.*or set impl = "jax"'):
        deploy.profile.check(path)
    # installed, but trimmed for CUDA (benchmarks/warp_carry.py): no CPU compiler for platform cpu
    found["warp"] = importlib.util.spec_from_file_location("warp", site / "__init__.py")
    with pytest.raises(ConfigError, match="CPU compiler"):
        deploy.profile.check(path)
    (site / "bin" / "warp-clang.so").write_bytes(b"")
    deploy.profile.check(path)
    path.write_text('[run]\nname = "x"\n[deploy]\nplatform = "gpu"\n[env]\nimpl = "warp"\n')
    (site / "bin" / "warp-clang.so").unlink()
    deploy.profile.check(path)  # CUDA needs no CPU compiler


def test_deploy_gives_each_learner_the_actors_batch_shape_unless_the_profile_sets_it(tmp_path):
    from deploy.supervisor import service_command
    from services.common.config import parse_set
    from services.learner.service import load_learner_file

    profile = tmp_path / "p.toml"
    profile.write_text("[actor_pool]\nnum_envs = 6\nhorizon = 5\n")
    command = service_command("learner_prey", profile, "r")
    assert command[-2:] == ["--set", "learner.compile_ahead_for=[5, 6]"]
    assert load_learner_file(profile, parse_set(command[-1:])).learner.compile_ahead_for == (5, 6)
    assert "--set" not in service_command("actor_pool", profile, "r")
    profile.write_text("[actor_pool]\nnum_envs = 6\n[learner]\ncompile_ahead_for = []\n")  # the profile's own
    assert "--set" not in service_command("learner_predator", profile, "r")
