"""Issue 26's A/B runs continued over device calls, without a card: benchmarks/ab_state.sh packs
each run's newest checkpoint pair (and its curves) into parts and unpacks them only whole, and
benchmarks/game_ab_issue26.sh passes --resume, keeps the named arms and packs the state when asked."""

import dataclasses
import os
import subprocess
import sys

from tests.league_db.conftest import ROOT

STATE = ROOT / "benchmarks" / "ab_state.sh"


def fake_ab_folder(root):
    ab = root / "ab_d_s0"
    for run, iterations in (("std_cap_1.2_s0", (10, 20, 192)), ("entropy_0.001_s0", (10, 20)), ("early_s0", ())):
        d = ab / run
        (d / "checkpoints").mkdir(parents=True)
        (d / "command.json").write_text(f'{{"arm": "{run}"}}')
        (d / "metrics.jsonl").write_text('{"iteration": 1}\n')
        (d / "train.log").write_text("log\n")
        for it in iterations:
            for role in ("predator", "prey"):
                path = d / "checkpoints" / f"iter-{it:08d}.{role}.ckpt"
                path.write_bytes(os.urandom(64) + bytes(it))
                path.with_name(path.name + ".sha256").write_text("digest\n")
    return ab


def bash(*args, cwd, env=None):
    return subprocess.run(["bash", *map(str, args)], cwd=cwd, capture_output=True, text=True, env=env)


def test_state_holds_each_runs_newest_pair_and_unpacks_only_whole_and_under_its_own_name(tmp_path):
    ab = fake_ab_folder(tmp_path / "machine1")
    parts = tmp_path / "returned"
    run = bash(STATE, "pack", ab, parts, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "packed 2 run(s)" in run.stdout
    assert (parts / "ab_state.sha256").is_file() and (parts / "ab_state.tar.part00").is_file()

    target = tmp_path / "machine2" / "ab_d_s0"
    run = bash(STATE, "unpack", parts, target, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    got = sorted(str(p.relative_to(target)) for p in target.rglob("*") if p.is_file())
    want = sorted(
        [f"{run}/{f}" for run in ("std_cap_1.2_s0", "entropy_0.001_s0") for f in ("command.json", "metrics.jsonl", "train.log")]
        + [f"std_cap_1.2_s0/checkpoints/iter-00000192.{r}.ckpt{x}" for r in ("predator", "prey") for x in ("", ".sha256")]
        + [f"entropy_0.001_s0/checkpoints/iter-00000020.{r}.ckpt{x}" for r in ("predator", "prey") for x in ("", ".sha256")])
    assert got == want
    for rel in want:
        assert (target / rel).read_bytes() == (ab / rel).read_bytes()

    run = bash(STATE, "unpack", parts, tmp_path / "machine3" / "ab_c_s0", cwd=tmp_path)
    assert run.returncode == 1 and "not ab_c_s0" in run.stderr
    with open(parts / "ab_state.tar.part00", "r+b") as f:
        f.write(b"\xff")
    run = bash(STATE, "unpack", parts, tmp_path / "machine4" / "ab_d_s0", cwd=tmp_path)
    assert run.returncode == 1 and "do not match" in run.stderr
    assert not (tmp_path / "machine4").exists()

    # Named runs only; a name the folder lacks is an error.
    run = bash(STATE, "pack", ab, tmp_path / "one", "entropy_0.001_s0", cwd=tmp_path)
    assert run.returncode == 0 and "packed 1 run(s)" in run.stdout, run.stderr
    run = bash(STATE, "unpack", tmp_path / "one", tmp_path / "machine5" / "ab_d_s0", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert [p.name for p in (tmp_path / "machine5" / "ab_d_s0").iterdir()] == ["entropy_0.001_s0"]
    run = bash(STATE, "pack", ab, tmp_path / "two", "nonesuch_s0", cwd=tmp_path)
    assert run.returncode == 1 and "has no run nonesuch_s0" in run.stderr

    empty = tmp_path / "empty" / "ab_x"
    (empty / "run_s0").mkdir(parents=True)
    run = bash(STATE, "pack", empty, tmp_path / "nothing", cwd=tmp_path)
    assert run.returncode == 1 and "no run with a checkpoint pair" in run.stderr


def wrapper_copy(tmp_path, ab_root):
    """benchmarks/game_ab_issue26.sh, which writes to /tmp/ab_<tag>, copied to write under ab_root."""
    script = tmp_path / "wrapper.sh"
    script.write_text((ROOT / "benchmarks" / "game_ab_issue26.sh").read_text().replace("/tmp/ab_", f"{ab_root}/ab_"))
    return script


def test_the_issue26_wrapper_keeps_the_named_arms_resumes_and_packs_the_state(tmp_path):
    # A stand-in python3 records game_ab.py's arguments and leaves a checkpoint pair of one of
    # the two runs it was given behind, beside an earlier call's run that is not this call's.
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    record = tmp_path / "argv.txt"
    (bin_dir / "python3").write_text(
        "#!/usr/bin/env bash\n"
        f'[[ $1 == benchmarks/jax_cache.py ]] && exec {sys.executable} "$@"\n'  # the real packer
        f'printf "%s\\n" "$@" > {record}\n'
        'out=$(printf "%s\\n" "$@" | grep -A1 -x -- --out | tail -1)\n'
        'mkdir -p "$out/std_cap_1.2_s0/checkpoints" "$out/no_action_clip_s0" "$out/isaaclab_like_s0/checkpoints"\n'
        'for run in std_cap_1.2_s0 isaaclab_like_s0; do for role in predator prey; do\n'
        '  echo x > "$out/$run/checkpoints/iter-00000010.$role.ckpt"; done; done\n')
    (bin_dir / "python3").chmod(0o755)
    out = tmp_path / "out"
    out.mkdir()
    tmp = tmp_path / "tmp"
    env = dict(os.environ, PATH=f"{bin_dir}:{os.environ['PATH']}", ONLY="std_cap_1.2 no_action_clip",
               RESUME="1", KEEP_STATE="1", SEEDS="0")
    script = wrapper_copy(tmp_path, tmp)
    run = bash(script, "d", out, 300, 190, cwd=ROOT, env=env)
    assert run.returncode == 0, run.stderr + run.stdout
    argv = record.read_text().split("\n")
    arms = [argv[i + 1] for i, a in enumerate(argv) if a == "--arm"]
    assert arms == ["std_cap_1.2", "no_action_clip"]
    assert argv[argv.index("std_cap_1.2") + 1] == "ppo.max_action_std=1.2"
    assert argv[argv.index("no_action_clip") + 1] == "env.actuators.action_clip=100.0"
    assert "--resume" in argv and argv[argv.index("--max-iterations") + 1] == "190"
    common = argv[argv.index("--common") + 1:argv.index("--arm")]
    assert common == ["env.random_episode_start=true", "ppo.max_action_std=inf"]  # set d's uncapped default
    assert argv[argv.index("--out") + 1] == f"{tmp}/ab_d_s0"
    assert (out / "ab_state.sha256").is_file() and (out / "ab_state.tar.part00").is_file()
    listing = subprocess.run(f"cat {out}/ab_state.tar.part* | tar -tf -", shell=True, capture_output=True, text=True)
    runs = {name.split("/")[1] for name in listing.stdout.split()}
    assert runs == {"std_cap_1.2_s0"}, listing.stdout  # not the earlier call's isaaclab_like_s0
    assert not list(out.glob("jax_cache.part*"))  # KEEP_STATE's parts take the returned files

    # Without KEEP_STATE the compilation cache comes back instead (benchmarks/jax_cache.py).
    cache = tmp_path / "jaxcache"
    cache.mkdir()
    (cache / "jit_train_step-0123-cache").write_bytes(b"compiled" * 100)
    run = bash(script, "d", out, 300, 190, cwd=ROOT,
               env={k: v for k, v in dict(env, JAX_COMPILATION_CACHE_DIR=str(cache)).items() if k != "KEEP_STATE"})
    assert run.returncode == 0, run.stderr + run.stdout
    assert "packed 1 of 1 entries" in run.stdout
    listing = subprocess.run(["tar", "-tf", out / "jax_cache.part00.tar"], capture_output=True, text=True)
    assert "jit_train_step-0123-cache" in listing.stdout.split()

    # Set f is against the capped default: only its own arm lifts the cap.
    run = bash(script, "f", out, 300, cwd=ROOT, env={k: v for k, v in dict(env, ONLY="uncapped std_cap_1.0").items()
                                                     if k not in ("KEEP_STATE", "RESUME")})
    assert run.returncode == 0, run.stderr + run.stdout
    argv = record.read_text().split("\n")
    assert argv[argv.index("--common") + 1:argv.index("--arm")] == ["env.random_episode_start=true"]
    assert [argv[i + 1:i + 3] for i, a in enumerate(argv) if a == "--arm"] == [
        ["uncapped", "ppo.max_action_std=inf"], ["std_cap_1.0", "ppo.max_action_std=1.0"]]
    # The league's same-era baseline: one run in the league's game (the capped default) and batch.
    run = bash(script, "league_baseline", out, 300, 1500, cwd=ROOT,
               env={k: v for k, v in dict(env, NUM_ENVS="8192").items() if k not in ("KEEP_STATE", "RESUME", "ONLY")})
    assert run.returncode == 0, run.stderr + run.stdout
    argv = record.read_text().split("\n")
    assert argv[argv.index("--common") + 1:argv.index("--arm")] == ["env.random_episode_start=true"]  # capped
    assert argv[argv.index("--arm") + 1] == "same_era" and argv[argv.index("--num-envs") + 1] == "8192"
    assert argv[argv.index("--max-iterations") + 1] == "1500" and argv[argv.index("--seeds") + 1] == "0"
    assert argv[argv.index("same_era") + 1] == "--pack"  # no league overrides: the profile's game
    # ... and in the game of a league started with LEAGUE_SET (its state's league_set.txt).
    league_set = "env.reward.predator.catch=500.0 ppo.learning_rate_schedule=adaptive"
    base_env = {k: v for k, v in env.items() if k not in ("KEEP_STATE", "RESUME", "ONLY")}
    run = bash(script, "league_baseline", out, 300, 460, cwd=ROOT, env=dict(base_env, LEAGUE_SET=league_set))
    assert run.returncode == 0, run.stderr + run.stdout
    argv = record.read_text().split("\n")
    assert argv[argv.index("same_era") + 1:argv.index("--pack")] == league_set.split()
    run = bash(script, "league_baseline", out, 300, cwd=ROOT,
               env=dict(base_env, LEAGUE_SET=f"{league_set} evaluator.episodes_per_pair=64"))
    assert run.returncode == 2 and "env.* and ppo.* overrides only" in run.stderr
    run = bash(script, "d", out, 300, cwd=ROOT, env=dict(env, ONLY="nonesuch"))
    assert run.returncode == 2 and "names no arm" in run.stderr


def test_every_arm_of_every_set_loads_as_the_fused_trainers_config(tmp_path):
    # A misspelt key fails only when the fused trainer loads its profile, on the card, at the
    # price of a call: load each arm here, with the wrapper's common overrides, as game_ab.py's
    # runs would (`services.cli train-fused --config deploy/recipes/fused_gpu.toml --set ...`).
    from services.common import config as config_lib
    from services.learner.fused import FusedConfig

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    record = tmp_path / "argv.txt"
    (bin_dir / "python3").write_text(f'#!/usr/bin/env bash\nprintf "%s\\n" "$@" > {record}\n')
    (bin_dir / "python3").chmod(0o755)
    env = dict(os.environ, PATH=f"{bin_dir}:{os.environ['PATH']}", JAX_COMPILATION_CACHE_DIR=str(tmp_path / "none"))
    script = wrapper_copy(tmp_path, tmp_path)
    asked = bash(script, "i", tmp_path / "out", 300, cwd=ROOT,
                 env={**env, "CATCH_INCENTIVE_ENVS": "128", "EVAL_RESERVE_S": "200"})
    assert asked.returncode == 0, asked.stderr
    argv = record.read_text().split("\n")[:-1]
    assert argv[argv.index("--catch-incentive-envs") + 1] == "128" and argv[argv.index("--eval-reserve-s") + 1] == "200"
    loaded = {}
    league_set = {"LEAGUE_SET": "env.reward.predator.catch=500.0 ppo.learning_rate_schedule=adaptive"}
    for set_name in ("quick", "pair", "c", "d", "e", "f", "g", "h", "i", "j", "k", "l", "m", "n", "o", "p",
                     "league_baseline", "a", "b", "league_baseline+"):
        run = bash(script, set_name.rstrip("+"), tmp_path / "out", 300, cwd=ROOT,
                   env={**env, **league_set} if set_name.endswith("+") else env)
        assert run.returncode == 0, run.stderr
        argv = record.read_text().split("\n")[:-1]
        reads_the_critic = argv[argv.index("--catch-incentive-envs") + 1]
        reserve = argv[argv.index("--eval-reserve-s") + 1]
        assert (reads_the_critic, reserve) == ("0", "130"), set_name  # off unless asked
        common = argv[argv.index("--common") + 1:argv.index("--arm")]
        end = argv.index("--pack")
        starts = [i for i, a in enumerate(argv) if a == "--arm"]
        for i, j in zip(starts, [*starts[1:], end]):
            name, overrides = argv[i + 1], argv[i + 2:j]
            cfg = config_lib.load_sections(FusedConfig, ROOT / "deploy/recipes/fused_gpu.toml",
                                           config_lib.parse_set([*common, *overrides]))
            loaded[f"{set_name}/{name}"] = cfg
    g = {k.split("/")[1]: v for k, v in loaded.items() if k.startswith("g/")}
    assert sorted(g) == ["capped", "capped_lambda_0.5", "catch_150", "predator_no_baseline"]
    assert g["predator_no_baseline"].env.reward.predator.instinct_baseline == 0.0
    assert g["predator_no_baseline"].env.reward.prey.instinct_baseline == 1.0
    assert g["catch_150"].env.reward.predator.catch == 150.0
    assert g["capped_lambda_0.5"].env.reward.prey.instinct_lambda_s_per_m == 0.5
    assert all(cfg.ppo.max_action_std == 1.2 for cfg in g.values())  # against the capped default
    m = {k.split("/")[1]: v for k, v in loaded.items() if k.startswith("m/")}
    assert sorted(m) == ["catch_500_adaptive", "gain_gate"]
    assert [cfg.env.reward.head_first_gates for cfg in m.values()] == ["gain_and_loss", "gain"]
    assert all(cfg.env.reward.predator.catch == 500.0 and cfg.ppo.learning_rate_schedule == "adaptive"
               for cfg in m.values())
    n = {k.split("/")[1]: v for k, v in loaded.items() if k.startswith("n/")}
    assert sorted(n) == ["catch_500_adaptive", "finish_only", "gain_gate"]
    assert (n["gain_gate"], n["catch_500_adaptive"]) == (m["gain_gate"], m["catch_500_adaptive"])
    finish = n["finish_only"].env.reward
    assert (finish.head_first_gates, finish.instinct_progress, finish.only_positive_rewards) == ("gain", "linear", False)
    assert (finish.predator.instinct_baseline, finish.prey.instinct_baseline, finish.predator.catch) == (0.0, 1.0, 500.0)
    assert n["finish_only"].ppo.learning_rate_schedule == "adaptive"
    o = {k.split("/")[1]: v for k, v in loaded.items() if k.startswith("o/")}
    assert sorted(o) == ["finish_alive", "finish_fall"]
    for cfg in o.values():  # finish_only's game but for the predator's baseline and fall
        assert dataclasses.replace(cfg.env.reward, predator=finish.predator) == finish
        assert cfg.ppo == n["finish_only"].ppo
    assert (o["finish_fall"].env.reward.predator.fall, o["finish_fall"].env.reward.predator.instinct_baseline) == (-500.0, 0.0)
    assert (o["finish_alive"].env.reward.predator.fall, o["finish_alive"].env.reward.predator.instinct_baseline) == (-10.0, 1.0)
    p = {k.split("/")[1]: v for k, v in loaded.items() if k.startswith("p/")}
    assert p == {"catch_500_adaptive": m["catch_500_adaptive"], "finish_alive": o["finish_alive"]}  # set o with a control
    i = {k.split("/")[1]: v for k, v in loaded.items() if k.startswith("i/")}
    assert sorted(i) == ["capped", "catch_2500_no_baseline", "catch_5000", "sparse_per_event"]
    assert i["catch_5000"].env.reward.predator.catch == 5000.0
    assert i["catch_5000"].env.reward.predator.instinct_baseline == 1.0
    assert i["catch_2500_no_baseline"].env.reward.predator.instinct_baseline == 0.0
    per_event = i["sparse_per_event"].env.reward
    assert (per_event.predator.catch, per_event.predator.fall) == (2500.0, -500.0)  # 50 x Appendix B (and our fall)
    assert (per_event.prey.caught, per_event.prey.survival, per_event.prey.safe_zone, per_event.prey.fall) == (
        -500.0, 2500.0, 50000.0, -500.0)
    assert all(cfg.ppo.max_action_std == 1.2 for cfg in i.values())
    assert loaded["j/catch_1500"].env.reward.predator.catch == 1500.0
    k = {k.split("/")[1]: v for k, v in loaded.items() if k.startswith("k/")}
    assert sorted(k) == ["catch_500", "catch_5000_sparse_cap"]
    assert k["catch_500"].ppo.advantage_std_caps is None
    assert k["catch_5000_sparse_cap"].ppo.advantage_std_caps == (1.0, float("inf"))
    assert k["catch_5000_sparse_cap"].env.reward.predator.catch == 5000.0
    assert loaded["l/catch_500"].ppo.learning_rate_schedule == "fixed"
    assert loaded["l/catch_500_adaptive"].ppo.learning_rate_schedule == "adaptive"
    assert loaded["l/catch_500_adaptive"].env.reward.predator.catch == 500.0
    assert loaded["h/bounds_0.01"].ppo.bounds_loss_coef == 0.01
    baseline, in_the_league_s_game = loaded["league_baseline/same_era"], loaded["league_baseline+/same_era"]
    assert (baseline.env.reward.predator.catch, baseline.ppo.learning_rate_schedule) == (50.0, "fixed")
    assert (in_the_league_s_game.env.reward.predator.catch, in_the_league_s_game.ppo.learning_rate_schedule) == (
        500.0, "adaptive")
    assert loaded["d/std_cap_1.2"].ppo.max_action_std == 1.2 and loaded["d/no_action_clip"].ppo.max_action_std is None
