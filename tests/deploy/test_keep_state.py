"""benchmarks/keep_state.sh and benchmarks/bank.sh: what a device call returned, committed at once
(so that a new checkout has it) without being put on disk, where it would travel with the next
call; a kept state taken out again before a call, every part checked against its manifest."""

import hashlib
import subprocess

from tests.league_db.conftest import ROOT

KEPT = "benchmarks/runs/kept"


def git(cwd, *args):
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True).stdout


def checkout(path):
    """A git checkout with one commit, as a session's repo."""
    path.mkdir(parents=True, exist_ok=True)
    git(path, "init", "-q", "-b", "main")
    git(path, "config", "user.name", "test")
    git(path, "config", "user.email", "test@example.invalid")
    (path / ".gitignore").write_text(".gpu_runs/\nreturned*/\n")
    (path / "README").write_text("repo\n")
    git(path, "add", ".")
    git(path, "commit", "-q", "-m", "start")
    return path


def returned_state(folder, parts, prefix="league"):
    folder.mkdir(parents=True)
    lines = []
    for i, data in enumerate(parts):
        name = f"{prefix}.tar.part{i:02d}"
        (folder / name).write_bytes(data)
        lines.append(f"{hashlib.sha256(data).hexdigest()}  {name}\n")
    (folder / f"{prefix}.sha256").write_text("".join(lines))
    (folder / "chunk.json").write_text('{"versions": {"predator": 3, "prey": 2}}')
    return folder


def script(name, cwd, *args):
    return subprocess.run(["bash", str(ROOT / "benchmarks" / name), *args], cwd=cwd, capture_output=True, text=True)


def keep_state(cwd, *args):
    return script("keep_state.sh", cwd, *args)


def committed(repo, path):
    return sorted(git(repo, "ls-tree", "-r", "--name-only", "HEAD", path).split())


def test_a_kept_state_is_committed_off_disk_replaces_the_last_and_is_taken_out_whole(tmp_path):
    repo = checkout(tmp_path / "repo")
    first = returned_state(repo / "returned1", [b"a" * 1000, b"b" * 10, b"c"])
    run = keep_state(repo, "keep", "league", "returned1")  # a folder relative to where it runs
    assert run.returncode == 0, run.stderr
    kept = f"{KEPT}/league"
    assert committed(repo, kept) == sorted(f"{kept}/{n}" for n in [
        "league.sha256", "league.tar.part00", "league.tar.part01", "league.tar.part02", "chunk.json", "kept.txt"])
    assert not (repo / kept).exists()  # not on disk: it would travel with the next device call
    assert "parts: 3" in git(repo, "show", f"HEAD:{kept}/kept.txt")
    assert git(repo, "diff", "--cached", "--name-only") == ""  # the index agrees with the commit
    assert "kept state league" in git(repo, "log", "-1", "--format=%s")

    git(repo, "checkout", "--", kept)  # an older copy on disk, as after a restore
    second = returned_state(repo / "returned2", [b"d" * 20])  # the next session's, fewer parts
    assert keep_state(repo, "keep", "league", str(second)).returncode == 0
    assert committed(repo, kept) == [f"{kept}/{n}" for n in
                                     ["chunk.json", "kept.txt", "league.sha256", "league.tar.part00"]]
    assert git(repo, "show", f"HEAD:{kept}/league.tar.part00") == "d" * 20
    assert not (repo / kept).exists(), "the older copy on disk must not be taken for the new one"
    assert "league: kept" in keep_state(repo, "list").stdout

    dest = repo / ".gpu_runs" / "league"
    for _ in range(2):  # taken twice: the branch still keeps it
        run = keep_state(repo, "take", "league", str(dest))
        assert run.returncode == 0, run.stderr
        assert not (repo / kept).exists()
        assert (dest / "league.tar.part00").read_bytes() == b"d" * 20 and (dest / "league.sha256").is_file()
    assert len(git(repo, "log", "--format=%H").split()) == 3 and first.is_dir()
    run = keep_state(repo, "take", "other", str(dest))
    assert run.returncode == 1 and "no kept state other" in run.stderr


def test_a_changed_part_is_never_kept_nor_taken_and_the_kept_one_stays(tmp_path):
    repo = checkout(tmp_path / "repo")
    good = returned_state(tmp_path / "good", [b"x" * 100, b"y" * 100], prefix="ab_state")
    assert keep_state(repo, "keep", "fused", str(good)).returncode == 0
    bad = returned_state(tmp_path / "bad", [b"z" * 100])
    (bad / "league.tar.part00").write_bytes(b"Z" * 100)
    head = git(repo, "rev-parse", "HEAD")
    run = keep_state(repo, "keep", "fused", str(bad))
    assert run.returncode == 1 and "do not match league.sha256" in run.stderr
    assert git(repo, "rev-parse", "HEAD") == head  # the last good one, untouched

    kept = repo / KEPT / "fused"
    git(repo, "checkout", "--", f"{KEPT}/fused")
    (kept / "ab_state.tar.part00").write_bytes(b"broken")  # changed on disk since
    run = keep_state(repo, "take", "fused", str(tmp_path / "dest"))
    assert run.returncode == 1 and "do not match ab_state.sha256" in run.stderr and kept.is_dir()


def test_bad_names_and_folders_are_refused_clearly(tmp_path):
    repo = checkout(tmp_path / "repo")
    ok = returned_state(tmp_path / "ok", [b"1"])
    run = keep_state(repo, "keep", "../escape", str(ok))
    assert run.returncode == 1 and "NAME" in run.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    run = keep_state(repo, "keep", "league", str(empty))
    assert run.returncode == 1 and "no *.sha256" in run.stderr
    (ok / "other.sha256").write_text("")
    run = keep_state(repo, "keep", "league", str(ok))
    assert run.returncode == 1 and "2 manifests" in run.stderr
    assert keep_state(repo, "nonsense").returncode == 2
    assert committed(repo, KEPT) == []
    run = keep_state(tmp_path, "keep", "league", str(returned_state(tmp_path / "fine", [b"2"])))
    assert run.returncode == 1 and "in a checkout" in run.stderr  # not a git checkout


def test_taking_into_a_folder_that_would_travel_is_warned(tmp_path):
    repo = checkout(tmp_path / "repo")
    state = returned_state(repo / ".gpu_runs" / "returned", [b"p" * 10])
    assert keep_state(repo, "keep", "league", str(state)).returncode == 0
    for dest, warned in (("plain", True), (".gpu_runs/league", False), (str(tmp_path / "outside"), False)):
        run = keep_state(repo, "take", "league", dest)
        assert run.returncode == 0 and ("is not git-ignored" in run.stderr) == warned, (dest, run.stderr)


def test_bank_commits_a_returned_folder_without_its_files_on_disk_nor_what_else_is_staged(tmp_path):
    repo = checkout(tmp_path / "repo")
    returned = repo / "returned"
    (returned / "a" / "b").mkdir(parents=True)
    (returned / "chunk.json").write_text("{}")
    (returned / "a" / "log.txt").write_text("log")
    (returned / "a" / "b" / "deep.txt").write_text("deep")  # two folders down, as a call returns
    (repo / "staged.txt").write_text("mine")
    git(repo, "add", "staged.txt")
    run = script("bank.sh", repo, "returned", "benchmarks/runs/incoming/chunk1/", "chunk 1 came back")
    assert run.returncode == 0, run.stderr
    where = "benchmarks/runs/incoming/chunk1"
    assert committed(repo, where) == [f"{where}/a/b/deep.txt", f"{where}/a/log.txt", f"{where}/chunk.json"]
    assert git(repo, "log", "-1", "--format=%s").strip() == "chunk 1 came back"
    assert committed(repo, "staged.txt") == []  # staged, not committed by the bank
    assert git(repo, "diff", "--cached", "--name-only").split() == ["staged.txt"]
    assert not (repo / "benchmarks").exists()

    (returned / "chunk.json").unlink()  # banked again: the folder is replaced, not merged
    (returned / "a" / "log.txt").write_text("log 2")
    assert script("bank.sh", repo, str(returned), where).returncode == 0
    assert committed(repo, where) == [f"{where}/a/b/deep.txt", f"{where}/a/log.txt"]
    git(repo, "checkout", "--", where)
    assert (repo / where / "a" / "log.txt").read_text() == "log 2"
    assert git(repo, "status", "--porcelain", where) == ""

    for bad in ("../out", "/abs", "a/../b", "sp ace"):
        run = script("bank.sh", repo, str(returned), bad)
        assert run.returncode == 1 and "REPO_PATH" in run.stderr, bad
    (returned / "odd name").write_text("x")
    run = script("bank.sh", repo, str(returned), where)
    assert run.returncode == 1 and "refused: file name" in run.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    run = script("bank.sh", repo, str(empty), where)
    assert run.returncode == 1 and "no files" in run.stderr
    assert len(git(repo, "log", "--format=%H").split()) == 3
