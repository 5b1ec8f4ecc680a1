"""benchmarks/jax_cache.py: JAX's compilation cache packed into returnable parts and unpacked on
the next machine, where a fresh process loads the program instead of compiling it."""

import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import tarfile

from tests.league_db.conftest import ROOT

SCRIPT = ROOT / "benchmarks" / "jax_cache.py"

# A fresh process compiles one small program with the persistent cache on and prints how many
# times the cache was hit and missed (JAX's own monitoring events).
PROGRAM = """
import jax, jax.numpy as jnp
from jax._src import monitoring
counts = {"hits": 0, "misses": 0}
def on_event(name, **kwargs):
    if name == "/jax/compilation_cache/cache_hits": counts["hits"] += 1
    if name == "/jax/compilation_cache/cache_misses": counts["misses"] += 1
monitoring.register_event_listener(on_event)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
f = jax.jit(lambda x: jnp.sin(x) @ jnp.cos(x).T + 3.0)
print(float(f(jnp.ones((8, 8))).sum()))
print("COUNTS", counts["hits"], counts["misses"])
"""


def compile_once(cache):
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(cache))
    run = subprocess.run([sys.executable, "-c", PROGRAM], env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    line = next(x for x in run.stdout.splitlines() if x.startswith("COUNTS"))
    hits, misses = map(int, line.split()[1:])
    return hits, misses


def tool(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True, timeout=120)


def test_a_packed_cache_unpacked_on_another_machine_is_hit_instead_of_compiled(tmp_path):
    # The next machine has the same path (/tmp/jaxcache on every device machine) but nothing in it.
    cache, parts = tmp_path / "jaxcache", tmp_path / "returned"
    hits, programs = compile_once(cache)
    assert hits == 0 and programs >= 1  # cold: each program compiled, and written to the cache
    packed = tool("pack", cache, parts)
    assert packed.returncode == 0, packed.stderr
    assert "left out 0" in packed.stdout
    files = sorted(p.name for p in parts.iterdir())
    assert files == ["jax_cache.part00.tar"]
    shutil.rmtree(cache)
    unpacked = tool("unpack", parts, cache)
    assert unpacked.returncode == 0 and "rejected 0" in unpacked.stdout, unpacked.stdout + unpacked.stderr
    assert "WARNING" not in unpacked.stderr
    assert compile_once(cache) == (programs, 0)  # every carried entry is loaded, none compiled
    # Unpacking again keeps what is there.
    again = tool("unpack", parts, cache)
    assert "added 0 file(s)" in again.stdout and "rejected 0" in again.stdout
    # Elsewhere the entries land but would not be hit (the key holds the path): said so.
    elsewhere = tool("unpack", parts, tmp_path / "other")
    assert "added" in elsewhere.stdout and f"JAX_COMPILATION_CACHE_DIR={cache}" in elsewhere.stderr
    assert compile_once(tmp_path / "other")[0] == 0


def test_largest_entries_fill_the_parts_and_the_rest_is_named(tmp_path):
    cache, out = tmp_path / "cache", tmp_path / "out"
    cache.mkdir()
    sizes = {"jit_big": 700_000, "jit_mid": 400_000, "jit_small": 100_000, "jit_tiny": 10_000}
    for name, size in sizes.items():
        (cache / f"{name}-abc-cache").write_bytes(os.urandom(size))
    (cache / "jit_big-abc-atime").write_bytes(b"\0" * 8)  # one entry with its sibling
    (cache / ".lockfile").write_bytes(b"")
    (cache / "xla_gpu_per_fusion_autotune_cache_dir").mkdir()
    (cache / "xla_gpu_per_fusion_autotune_cache_dir" / "fusion.textproto").write_bytes(b"a" * 5000)
    (out).mkdir()
    (out / "jax_cache.part05.tar").write_bytes(b"stale")  # an earlier pack's part is replaced
    # Two parts of 0.8 MiB: big goes first into one, mid and small into the other, and the
    # tiny entry and the directory fill what room is left.
    packed = tool("pack", cache, out, "--parts", 2, "--max-mib", 0.8)
    assert packed.returncode == 0, packed.stderr
    names = {}
    for part in sorted(out.glob("jax_cache.part*.tar")):
        with tarfile.open(part) as tar:
            names[part.name] = sorted(m.name for m in tar.getmembers())
            assert part.stat().st_size <= 0.8 * 1024 * 1024
    assert list(names) == ["jax_cache.part00.tar", "jax_cache.part01.tar"]
    packed_files = {n for members in names.values() for n in members if n != "MANIFEST.json"}
    assert "jit_big-abc-cache" in packed_files and "jit_big-abc-atime" in packed_files
    assert ".lockfile" not in packed_files
    assert "xla_gpu_per_fusion_autotune_cache_dir/fusion.textproto" in packed_files
    assert {"jit_mid-abc-cache", "jit_small-abc-cache", "jit_tiny-abc-cache"} <= packed_files

    # One part of 0.5 MiB: big does not fit and is named; mid goes in; what still fits follows.
    packed = tool("pack", cache, out, "--parts", 1, "--max-mib", 0.5)
    assert "left out 2" in packed.stdout, packed.stdout  # big, and small (mid took the room)
    with tarfile.open(out / "jax_cache.part00.tar") as tar:
        members = sorted(m.name for m in tar.getmembers())
    assert not (out / "jax_cache.part01.tar").exists()
    assert "jit_mid-abc-cache" in members and "jit_big-abc-cache" not in members
    assert "jit_tiny-abc-cache" in members


def test_a_corrupt_entry_or_part_is_rejected_and_the_rest_still_lands(tmp_path):
    cache, out, target = tmp_path / "cache", tmp_path / "out", tmp_path / "target"
    cache.mkdir()
    (cache / "jit_a-1-cache").write_bytes(b"a" * 1000)
    (cache / "jit_b-2-cache").write_bytes(b"b" * 1000)
    assert tool("pack", cache, out).returncode == 0
    part = out / "jax_cache.part00.tar"
    # Rewrite the part with one entry's bytes changed under the same manifest.
    with tarfile.open(part) as tar:
        members = {m.name: tar.extractfile(m).read() for m in tar.getmembers()}
    manifest = json.loads(members["MANIFEST.json"])
    assert manifest["cache"] == str(cache.resolve())
    assert manifest["files"]["jit_a-1-cache"] == hashlib.sha256(b"a" * 1000).hexdigest()
    members["jit_a-1-cache"] = b"x" * 1000
    manifest["files"]["../escape"] = hashlib.sha256(b"e").hexdigest()
    members["../escape"] = b"e"
    members["MANIFEST.json"] = json.dumps(manifest).encode()
    part.unlink()
    with tarfile.open(part, "w") as tar:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    (out / "jax_cache.part01.tar").write_bytes(b"not a tar at all")
    run = tool("unpack", out, target)
    assert run.returncode == 0
    assert "added 1 file(s)" in run.stdout and "rejected 3" in run.stdout, run.stdout + run.stderr
    assert (target / "jit_b-2-cache").read_bytes() == b"b" * 1000
    assert not (target / "jit_a-1-cache").exists() and not (tmp_path / "escape").exists()
    assert not list(target.glob(".unpack-*"))


def test_no_parts_is_nothing_to_do_and_a_missing_cache_is_a_clear_error(tmp_path):
    run = tool("unpack", tmp_path / "absent", tmp_path / "cache")
    assert run.returncode == 0 and "0 part(s)" in run.stdout
    run = tool("pack", tmp_path / "absent", tmp_path / "out")
    assert run.returncode != 0 and "no cache folder" in run.stderr
    run = tool("pack", tmp_path, tmp_path / "out", "--parts", 0)
    assert run.returncode != 0 and "--parts" in run.stderr
