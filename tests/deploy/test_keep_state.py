"""benchmarks/keep_state.sh: a returned state kept in the tree (so that a new checkout has it),
and taken out again before a device call, every part checked against its manifest both ways."""

import hashlib
import subprocess

from tests.league_db.conftest import ROOT

KEPT = "benchmarks/runs/kept"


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


def keep_state(cwd, *args):
    return subprocess.run(["bash", str(ROOT / "benchmarks/keep_state.sh"), *args], cwd=cwd, capture_output=True,
                          text=True)


def test_a_kept_state_replaces_the_last_and_is_taken_out_whole(tmp_path):
    first = returned_state(tmp_path / "returned1", [b"a" * 1000, b"b" * 10, b"c"])
    run = keep_state(tmp_path, "keep", "league", str(first))
    assert run.returncode == 0, run.stderr
    kept = tmp_path / KEPT / "league"
    assert sorted(p.name for p in kept.iterdir()) == sorted(
        ["league.sha256", "league.tar.part00", "league.tar.part01", "league.tar.part02", "chunk.json", "kept.txt"])
    assert "parts: 3" in (kept / "kept.txt").read_text() and "git add" in run.stdout

    second = returned_state(tmp_path / "returned2", [b"d" * 20])  # the next session's, fewer parts
    assert keep_state(tmp_path, "keep", "league", str(second)).returncode == 0
    assert sorted(p.name for p in kept.iterdir()) == ["chunk.json", "kept.txt", "league.sha256", "league.tar.part00"]
    assert (kept / "league.tar.part00").read_bytes() == b"d" * 20
    assert "league: kept" in keep_state(tmp_path, "list").stdout

    dest = tmp_path / ".gpu_runs" / "league"
    run = keep_state(tmp_path, "take", "league", str(dest))
    assert run.returncode == 0, run.stderr
    assert not kept.exists()  # out of the tree: it would travel with every device call
    assert (dest / "league.tar.part00").read_bytes() == b"d" * 20 and (dest / "league.sha256").is_file()
    run = keep_state(tmp_path, "take", "league", str(dest))
    assert run.returncode == 1 and "no kept state league" in run.stderr


def test_a_changed_part_is_never_kept_nor_taken_and_the_kept_one_stays(tmp_path):
    good = returned_state(tmp_path / "good", [b"x" * 100, b"y" * 100], prefix="ab_state")
    assert keep_state(tmp_path, "keep", "fused", str(good)).returncode == 0
    bad = returned_state(tmp_path / "bad", [b"z" * 100])
    (bad / "league.tar.part00").write_bytes(b"Z" * 100)
    run = keep_state(tmp_path, "keep", "fused", str(bad))
    assert run.returncode == 1 and "do not match league.sha256" in run.stderr
    kept = tmp_path / KEPT / "fused"
    assert (kept / "ab_state.tar.part01").read_bytes() == b"y" * 100  # the last good one, untouched

    (kept / "ab_state.tar.part00").write_bytes(b"broken")  # changed in the tree since
    run = keep_state(tmp_path, "take", "fused", str(tmp_path / "dest"))
    assert run.returncode == 1 and "do not match ab_state.sha256" in run.stderr and kept.is_dir()


def test_bad_names_and_folders_are_refused_clearly(tmp_path):
    ok = returned_state(tmp_path / "ok", [b"1"])
    run = keep_state(tmp_path, "keep", "../escape", str(ok))
    assert run.returncode == 1 and "NAME" in run.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    run = keep_state(tmp_path, "keep", "league", str(empty))
    assert run.returncode == 1 and "no *.sha256" in run.stderr
    (ok / "other.sha256").write_text("")
    run = keep_state(tmp_path, "keep", "league", str(ok))
    assert run.returncode == 1 and "2 manifests" in run.stderr
    assert keep_state(tmp_path, "nonsense").returncode == 2
    assert not (tmp_path / KEPT / "league").exists()


def test_taking_into_a_folder_that_would_travel_is_warned(tmp_path):
    (tmp_path / ".gitignore").write_text(".gpu_runs/\n")
    subprocess.run(["git", "init", "-q"], cwd=tmp_path, check=True)
    state = returned_state(tmp_path / ".gpu_runs" / "returned", [b"p" * 10])
    for dest, warned in (("plain", True), (".gpu_runs/league", False)):
        assert keep_state(tmp_path, "keep", "league", str(state)).returncode == 0
        run = keep_state(tmp_path, "take", "league", dest)
        assert run.returncode == 0 and ("is not git-ignored" in run.stderr) == warned, (dest, run.stderr)
