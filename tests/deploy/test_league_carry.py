"""The league hour's state between device calls (issue 26, item 4), without a card or a stack:
benchmarks/league_carry.sh lays a chunk's parts out into carry folders within one call's 64 MiB,
and benchmarks/league_chunk.sh receive gathers them again, refusing an incomplete set before
anything starts."""

import hashlib
import json
import os
import subprocess
import sys
import tarfile

from tests.league_db.conftest import ROOT

MIB = 1024 * 1024
CARRY = 64 * MIB


def manifest(folder, names):
    lines = [f"{hashlib.sha256((folder / n).read_bytes()).hexdigest()}  {n}\n" for n in names]
    (folder / "league.sha256").write_text("".join(lines))


def returned_parts(tmp_path):
    """30 MiB of wheels and a returned state of four 15 MiB parts -> (returned, wheels, names)."""
    returned, wheels = tmp_path / "returned", tmp_path / ".whl_league"
    returned.mkdir(), wheels.mkdir()
    with open(wheels / "fake-1.0-py3-none-any.whl", "wb") as f:
        f.truncate(30 * MIB)
    names = [f"league.tar.part{i:02d}" for i in range(4)]
    for i, name in enumerate(names):
        with open(returned / name, "wb") as f:  # distinct heads, sparse 15 MiB bodies
            f.write(bytes([i]) * 4096)
            f.truncate(15 * MIB)
    manifest(returned, names)
    return returned, wheels, names


def tracked_tree(tmp_path, name, mib):
    """A git checkout in tmp_path tracking one file of `mib` MiB (the carry folders ignored)."""
    with open(tmp_path / name, "wb") as f:
        f.truncate(mib * MIB)
    (tmp_path / ".gitignore").write_text(".whl_league/\n.league_carry_*/\nreturned/\n")
    for cmd in (["git", "init", "-q"], ["git", "add", name, ".gitignore"]):
        subprocess.run(cmd, cwd=tmp_path, check=True)
    return tmp_path / name


def laid_out(tmp_path, returned, wheels):
    """league_carry.sh run in tmp_path -> {carry folder: the files it holds}."""
    run = subprocess.run(["bash", str(ROOT / "benchmarks/league_carry.sh"), str(returned), str(wheels)],
                         cwd=tmp_path, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    return {p.name: sorted(q.name for q in p.iterdir()) for p in tmp_path.iterdir() if p.name.startswith(".league_carry_")}


def test_parts_are_laid_out_within_each_calls_carry_and_a_changed_part_is_refused(tmp_path):
    returned, wheels, names = returned_parts(tmp_path)

    run = subprocess.run(["bash", str(ROOT / "benchmarks/league_carry.sh"), str(returned), str(wheels)],
                         cwd=tmp_path, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    folders = sorted(p for p in tmp_path.iterdir() if p.name.startswith(".league_carry_"))
    assert [p.name for p in folders] == [".league_carry_1", ".league_carry_2"]
    assert "2 call(s)" in run.stdout and "receive .league_carry_2" in run.stdout
    laid = {}
    for k, folder in enumerate(folders):
        size = sum(p.stat().st_size for p in folder.iterdir()) + (30 * MIB if k == 0 else 0)
        assert size <= CARRY, (folder.name, size)
        laid.update({p.name: folder.name for p in folder.iterdir()})
    assert sorted(laid) == sorted([*names, "league.sha256"]) and laid["league.sha256"] == ".league_carry_1"

    with open(returned / names[2], "r+b") as f:
        f.write(b"\xff")
    run = subprocess.run(["bash", str(ROOT / "benchmarks/league_carry.sh"), str(returned), str(wheels)],
                         cwd=tmp_path, capture_output=True, text=True)
    assert run.returncode == 1 and "do not match league.sha256" in run.stderr


def test_the_working_tree_counts_against_each_calls_carry(tmp_path):
    # Every call sends the checkout's tree too: 12 MiB of it leave the first call room for one
    # 15 MiB part beside 30 MiB of wheels, where an empty tree leaves room for two.
    returned, wheels, names = returned_parts(tmp_path)
    tracked_tree(tmp_path, "tracked.bin", 12)
    laid = laid_out(tmp_path, returned, wheels)
    assert laid == {".league_carry_1": ["league.sha256", names[0]], ".league_carry_2": names[1:]}, laid
    for folder in laid:
        size = sum(q.stat().st_size for q in (tmp_path / folder).iterdir()) + 12 * MIB
        assert size + (30 * MIB if folder.endswith("_1") else 0) <= CARRY, (folder, size)


def test_received_parts_resume_only_when_every_part_arrived(tmp_path):
    # A small real state, split as league_chunk.sh splits it.
    state_src = tmp_path / "state_src" / "run"
    state_src.mkdir(parents=True)
    (state_src / "marker.txt").write_text("league state")
    tar_path = tmp_path / "league.tar"
    with tarfile.open(tar_path, "w") as tar:
        tar.add(state_src.parent, arcname=".")
    data = tar_path.read_bytes()
    carried = [tmp_path / ".league_carry_1", tmp_path / ".league_carry_2"]
    for c in carried:
        c.mkdir()
    half = len(data) // 2
    (carried[0] / "league.tar.part00").write_bytes(data[:half])
    (carried[1] / "league.tar.part01").write_bytes(data[half:])
    manifest_dir = tmp_path / "all"
    manifest_dir.mkdir()
    for c in carried:
        for p in c.iterdir():
            (manifest_dir / p.name).write_bytes(p.read_bytes())
    manifest(manifest_dir, ["league.tar.part00", "league.tar.part01"])
    (carried[0] / "league.sha256").write_bytes((manifest_dir / "league.sha256").read_bytes())

    env = {**os.environ, "LEAGUE_STATE": str(tmp_path / "league_state"), "LEAGUE_INBOX": str(tmp_path / "league_in"),
           "PATH": os.environ["PATH"]}
    chunk = ["bash", str(ROOT / "benchmarks/league_chunk.sh")]
    out = tmp_path / "out"
    out.mkdir()
    got = subprocess.run([*chunk, "receive", str(carried[0])], env=env, capture_output=True, text=True)
    assert got.returncode == 0 and "1 part(s) of 2" in got.stdout, got.stdout + got.stderr
    # Only the first folder arrived (the machine went cold between the calls): nothing starts.
    started = subprocess.run([*chunk, str(out), "1"], env=env, capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert started.returncode == 1 and "the received parts are incomplete" in started.stderr
    assert not (tmp_path / "league_state").exists() and not (out / "chunk.json").exists()

    got = subprocess.run([*chunk, "receive", str(carried[1])], env=env, capture_output=True, text=True)
    assert got.returncode == 0 and "2 part(s) of 2" in got.stdout
    inbox = tmp_path / "league_in"
    check = subprocess.run(["sha256sum", "--quiet", "-c", "league.sha256"], cwd=inbox, capture_output=True)
    assert check.returncode == 0
    assert (inbox / "league.tar.part00").read_bytes() + (inbox / "league.tar.part01").read_bytes() == data

    empty = tmp_path / "empty"
    empty.mkdir()
    got = subprocess.run([*chunk, "receive", str(empty)], env=env, capture_output=True, text=True)
    assert got.returncode == 1 and "no league.tar.part*" in got.stderr


def test_a_failed_chunk_packs_what_it_left_and_exits_with_its_status(tmp_path):
    # A stand-in python3 for deploy_gpu.py that fails: the chunk used to end with `tail`'s 0, so a
    # card call whose stack never came up read as a success. It still packs the state.
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "python3").write_text('#!/usr/bin/env bash\necho "{}"\nexit 3\n')
    (bin_dir / "python3").chmod(0o755)
    env = {**os.environ, "LEAGUE_STATE": str(tmp_path / "league_state"), "LEAGUE_INBOX": str(tmp_path / "league_in"),
           "PATH": f"{bin_dir}:{os.environ['PATH']}"}
    out = tmp_path / "out"
    out.mkdir()
    got = subprocess.run(["bash", str(ROOT / "benchmarks/league_chunk.sh"), str(out), "5"], env=env,
                         capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert got.returncode == 3 and "deploy_gpu exit 3" in got.stdout, got.stdout + got.stderr
    assert (out / "league.sha256").is_file() and (out / "league.tar.part00").is_file()


def test_the_league_runs_with_its_overrides_and_refuses_other_ones_in_a_later_chunk(tmp_path):
    # A stand-in python3 records deploy_gpu.py's arguments; the chunk then packs what it left.
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    record = tmp_path / "argv.txt"
    (bin_dir / "python3").write_text(f'#!/usr/bin/env bash\nprintf "%s\\n" "$@" > {record}\necho "{{}}"\n')
    (bin_dir / "python3").chmod(0o755)
    state = tmp_path / "league_state"
    env = {**os.environ, "LEAGUE_STATE": str(state), "LEAGUE_INBOX": str(tmp_path / "league_in"),
           "PATH": f"{bin_dir}:{os.environ['PATH']}",
           "LEAGUE_SET": "ppo.max_action_std=1.2 env.actuators.action_clip=100.0"}
    chunk = ["bash", str(ROOT / "benchmarks/league_chunk.sh")]
    out = tmp_path / "out"
    out.mkdir()
    first = subprocess.run([*chunk, str(out), "5"], env=env, capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert first.returncode == 0, first.stderr
    argv = record.read_text().split("\n")
    sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
    assert sets == ["learner.checkpoint_every=250", "ppo.max_action_std=1.2", "env.actuators.action_clip=100.0"]
    assert (out / "league.sha256").is_file()  # the state (with its overrides) is packed to travel
    with tarfile.open(fileobj=open(out / "league.tar.part00", "rb")) as tar:
        assert "./league_set.txt" in tar.getnames()

    record.unlink()
    again = subprocess.run([*chunk, str(out), "5"], env={**env, "LEAGUE_SET": "ppo.max_action_std=1.0"},
                           capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert again.returncode == 1 and "was started with LEAGUE_SET" in again.stderr
    assert not record.exists()  # nothing started
    same = subprocess.run([*chunk, str(out), "5"], env={**env, "END_BY": "1797950000"}, capture_output=True,
                          text=True, cwd=ROOT, timeout=60)
    assert same.returncode == 0 and record.exists(), same.stderr
    argv = record.read_text().split("\n")
    assert argv[argv.index("--end-by") + 1] == "1797950000"  # the call's limit bounds the chunk


def test_a_returned_state_forgets_its_evaluation_games_and_packs_again(tmp_path):
    from services.league_db.store import LeagueStore

    state = tmp_path / "state"
    (state / "run" / "evaluator").mkdir(parents=True)
    store = LeagueStore(f"sqlite:///{state / 'league.sqlite'}", str(state / "blobs"))
    ids = [store.register_checkpoint("deploy-gpu", {"role": r, "learner_step": 1, "env_steps": 1,
                                                    "blob": r.encode() * 50})["id"] for r in ("predator", "prey")]
    row = {"predator_ckpt": ids[0], "prey_ckpt": ids[1], "caught": 1, "safe_zone": 0, "timeout": 0, "pred_fell": 0,
           "prey_fell": 0, "episodes": 1, "sim_version": "t", "seeds": [0]}
    store.report_results("deploy-gpu", {"results": [dict(row, result_id="t", source="training"),
                                                    dict(row, result_id="e", source="evaluation")]})
    store.close()
    (state / "run" / "evaluator" / "state.json").write_text(json.dumps({"round": 7, "elo": {ids[0]: 1200.0}}))
    returned = tmp_path / "returned"
    returned.mkdir()
    with tarfile.open(returned / "league.tar", "w") as tar:
        tar.add(state, arcname=".")
    (returned / "league.tar").rename(returned / "league.tar.part00")
    manifest(returned, ["league.tar.part00"])

    out = tmp_path / "out"
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks/league_forget.py"), str(returned), str(out)],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["deleted"]["deploy-gpu"]["results"] == 1
    check = subprocess.run(["sha256sum", "--quiet", "-c", "league.sha256"], cwd=out, capture_output=True)
    assert check.returncode == 0
    again = tmp_path / "again"
    with tarfile.open(out / "league.tar.part00") as tar:
        tar.extractall(again, filter="tar")
    store = LeagueStore(f"sqlite:///{again / 'league.sqlite'}", str(again / "blobs"), read_only=True)
    assert [c["result_id"] for c in store.matches("deploy-gpu")] == ["t"]
    store.close()
    assert json.loads((again / "run" / "evaluator" / "state.json").read_text()) == {"round": 7, "elo": {}}
    refused = subprocess.run([sys.executable, str(ROOT / "benchmarks/league_forget.py"), str(returned), str(out)],
                             capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert refused.returncode == 2 and "is not empty" in refused.stderr


def test_the_state_travels_gzipped_and_a_plain_tar_from_before_still_unpacks(tmp_path):
    state = tmp_path / "state"
    (state / "run" / "learner_prey").mkdir(parents=True)
    metrics = "".join(json.dumps({"update_step": i, "prey_win_rate": 0.5}) + "\n" for i in range(4000))
    (state / "run" / "learner_prey" / "metrics.jsonl").write_text(metrics)
    (state / "league.sqlite").write_bytes(os.urandom(4096))
    chunk = ["bash", str(ROOT / "benchmarks/league_chunk.sh")]
    packed = tmp_path / "packed"
    assert subprocess.run([*chunk, "pack", str(state), str(packed)], capture_output=True).returncode == 0
    part = packed / "league.tar.part00"
    assert part.read_bytes()[:2] == b"\x1f\x8b"  # gzip
    assert part.stat().st_size < len(metrics) / 4  # the metrics, which grow with every update, shrink

    back = tmp_path / "back"
    got = subprocess.run([*chunk, "unpack", str(packed), str(back)], capture_output=True, text=True)
    assert got.returncode == 0, got.stderr
    assert (back / "run" / "learner_prey" / "metrics.jsonl").read_text() == metrics
    assert (back / "league.sqlite").read_bytes() == (state / "league.sqlite").read_bytes()

    plain = tmp_path / "plain"  # as league_chunk.sh packed before 2026-12-23: a plain tar, split
    plain.mkdir()
    with tarfile.open(tmp_path / "plain.tar", "w") as tar:
        tar.add(state, arcname=".")
    data = (tmp_path / "plain.tar").read_bytes()
    (plain / "league.tar.part00").write_bytes(data[: len(data) // 2])
    (plain / "league.tar.part01").write_bytes(data[len(data) // 2:])
    manifest(plain, ["league.tar.part00", "league.tar.part01"])
    old = tmp_path / "old"
    got = subprocess.run([*chunk, "unpack", str(plain), str(old)], capture_output=True, text=True)
    assert got.returncode == 0, got.stderr
    assert (old / "run" / "learner_prey" / "metrics.jsonl").read_text() == metrics

    with open(part, "r+b") as f:  # a changed part: refused, nothing written
        f.seek(100)
        f.write(b"\x00\x01\x02")
    refused = tmp_path / "refused"
    got = subprocess.run([*chunk, "unpack", str(packed), str(refused)], capture_output=True, text=True)
    assert got.returncode == 1 and "incomplete" in got.stderr and not refused.exists()


def test_a_tracked_file_taken_out_of_the_tree_is_not_counted(tmp_path):
    # keep_state.sh take deletes the kept parts from the tree, where git still tracks them: the
    # tree a call sends is what is on disk, and the lay-out must not fail on the missing files.
    returned, wheels, names = returned_parts(tmp_path)
    tracked_tree(tmp_path, "kept.bin", 40).unlink()
    laid = laid_out(tmp_path, returned, wheels)
    assert laid[".league_carry_1"] == ["league.sha256", names[0], names[1]], laid  # as with an empty tree
