"""JAX's persistent compilation cache, carried between device machines.

A cold device machine spends its first minutes compiling: the four A/B arms of set quick sharing
one card gave their first iteration at ~140 s, against ~45 s on the warm machine of the next call, whose
/tmp still held the cache (RESULTS.md, 2026-12-21). A fresh machine starts with an empty /tmp, so
the cache comes back with a call's results and travels with the next call instead:

    python3 benchmarks/jax_cache.py pack CACHE_DIR OUT_DIR [--parts 2] [--max-mib 15]
        -> OUT_DIR/jax_cache.partNN.tar: each part ≤ --max-mib (a returned file may be 16 MiB),
           each a tar of its own with a sha256 manifest inside, so a part that is lost or cut
           short costs only its own entries.
    python3 benchmarks/jax_cache.py unpack FROM_DIR CACHE_DIR
        every entry of FROM_DIR/jax_cache.part*.tar whose bytes match its manifest, written
        atomically; entries CACHE_DIR already holds are kept. No parts: nothing to do.

An entry is what JAX keeps for one compiled program (KEY-cache, and KEY-atime where eviction is
on); a directory at the cache's top level (XLA's own caches) is one entry too. Entries go in
largest first, the longest compiles, as many as fit; what is left out is named. JAX's cache key
hashes the program, jax and XLA versions, flags and the device kind, so an entry from another
card or version is never loaded, only carried. It also hashes the cache's own path (XLA's
autotune cache lives inside it and its path is a compile option), so unpack into the path the
cache was packed from; unpack warns when it is not. Standard library only: it runs before the
carried wheels are installed.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import pathlib
import sys
import tarfile
import tempfile

PART_GLOB = "jax_cache.part*.tar"
MANIFEST = "MANIFEST.json"
SKIP = {".lockfile"}


def entries(cache: pathlib.Path) -> dict[str, list[pathlib.Path]]:
    """Entry name -> its files (relative to `cache`), for everything worth carrying."""
    found: dict[str, list[pathlib.Path]] = {}
    for item in sorted(cache.iterdir()):
        if item.name in SKIP or item.is_symlink():
            continue
        if item.is_dir():
            files = [p for p in sorted(item.rglob("*")) if p.is_file() and not p.is_symlink()]
            if files:
                found[item.name + "/"] = [p.relative_to(cache) for p in files]
        elif item.is_file():
            name = item.name
            for suffix in ("-cache", "-atime"):
                if name.endswith(suffix):
                    name = name[: -len(suffix)]
            found.setdefault(name, []).append(item.relative_to(cache))
    return found


def _add(tar: tarfile.TarFile, name: str, data: bytes, mtime: float = 0) -> None:
    info = tarfile.TarInfo(name)
    info.size, info.mtime = len(data), int(mtime)
    tar.addfile(info, io.BytesIO(data))


def pack(cache: pathlib.Path, out: pathlib.Path, parts: int, max_bytes: int) -> dict:
    if not cache.is_dir():
        raise SystemExit(f"jax_cache pack: no cache folder {cache}")
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob(PART_GLOB):
        old.unlink()
    sized = sorted(((sum((cache / f).stat().st_size for f in files), name, files)
                    for name, files in entries(cache).items()), key=lambda e: (-e[0], e[1]))
    overhead = 64 * 1024  # tar headers and the manifest, generously
    bins: list[list[tuple[int, str, list[pathlib.Path]]]] = [[] for _ in range(parts)]
    used = [overhead] * parts
    left_out = []
    for size, name, files in sized:
        room = size + 1024 * (len(files) + 1)
        target = next((i for i in range(parts) if used[i] + room <= max_bytes), None)
        if target is None:
            left_out.append({"entry": name, "bytes": size})
            continue
        bins[target].append((size, name, files))
        used[target] += room
    written = []
    for i, chosen in enumerate(b for b in bins if b):
        path = out / f"jax_cache.part{i:02d}.tar"
        manifest = {}  # file -> sha256
        with tarfile.open(path, "w") as tar:
            for _, _, files in chosen:
                for rel in files:
                    data = (cache / rel).read_bytes()
                    manifest[rel.as_posix()] = hashlib.sha256(data).hexdigest()
                    _add(tar, rel.as_posix(), data, (cache / rel).stat().st_mtime)
            blob = json.dumps({"cache": str(cache.resolve()), "files": manifest}, indent=0, sort_keys=True).encode()
            _add(tar, MANIFEST, blob)
        written.append({"part": path.name, "bytes": path.stat().st_size, "entries": len(chosen)})
    return {"entries": len(sized), "packed": sum(w["entries"] for w in written),
            "parts": written, "left_out": left_out}


def _safe(name: str) -> bool:
    p = pathlib.PurePosixPath(name)
    return bool(name) and not p.is_absolute() and ".." not in p.parts


def unpack(source: pathlib.Path, cache: pathlib.Path) -> dict:
    parts = sorted(source.glob(PART_GLOB)) if source.is_dir() else []
    report = {"parts": len(parts), "added": 0, "kept": 0, "rejected": [], "packed_from": set()}
    if not parts:
        return report
    cache.mkdir(parents=True, exist_ok=True)
    for part in parts:
        try:
            with tarfile.open(part, "r") as tar:
                members = {m.name: m for m in tar.getmembers()}
                if MANIFEST not in members:
                    raise tarfile.TarError("no manifest")
                manifest = json.loads(tar.extractfile(members[MANIFEST]).read())
                report["packed_from"].add(manifest["cache"])
                for name, digest in manifest["files"].items():
                    member = members.get(name)
                    if member is None or not member.isfile() or not _safe(name):
                        report["rejected"].append(f"{part.name}:{name}")
                        continue
                    data = tar.extractfile(member).read()
                    if hashlib.sha256(data).hexdigest() != digest:
                        report["rejected"].append(f"{part.name}:{name}")
                        continue
                    target = cache / name
                    if target.exists():
                        report["kept"] += 1
                        continue
                    target.parent.mkdir(parents=True, exist_ok=True)
                    # Written beside its place, then renamed: a reader never sees half an entry.
                    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".unpack-")
                    with os.fdopen(fd, "wb") as f:
                        f.write(data)
                    os.replace(tmp, target)
                    os.utime(target, (member.mtime, member.mtime))
                    report["added"] += 1
        except (tarfile.TarError, OSError, ValueError, KeyError, TypeError, EOFError) as e:  # a cut or foreign part
            report["rejected"].append(f"{part.name}: {e!r}")
    report["packed_from"] = sorted(report["packed_from"])
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="mode", required=True)
    p = sub.add_parser("pack", help="CACHE_DIR -> OUT_DIR/jax_cache.partNN.tar")
    p.add_argument("cache", type=pathlib.Path)
    p.add_argument("out", type=pathlib.Path)
    p.add_argument("--parts", type=int, default=2, help="at most this many part files (default 2)")
    p.add_argument("--max-mib", type=float, default=15.0, help="each part at most this size (default 15)")
    u = sub.add_parser("unpack", help="FROM_DIR/jax_cache.part*.tar -> CACHE_DIR")
    u.add_argument("source", type=pathlib.Path)
    u.add_argument("cache", type=pathlib.Path)
    args = parser.parse_args(argv)
    if args.mode == "pack":
        if args.parts < 1 or args.max_mib <= 0:
            parser.error("--parts must be ≥ 1 and --max-mib positive")
        report = pack(args.cache, args.out, args.parts, int(args.max_mib * 1024 * 1024))
        print(f"jax cache: packed {report['packed']} of {report['entries']} entries into "
              f"{len(report['parts'])} part(s), {sum(w['bytes'] for w in report['parts'])} bytes; "
              f"left out {len(report['left_out'])} ({sum(e['bytes'] for e in report['left_out'])} bytes)")
    else:
        report = unpack(args.source, args.cache)
        print(f"jax cache: {report['parts']} part(s) from {args.source}: added {report['added']} file(s), "
              f"kept {report['kept']} already there, rejected {len(report['rejected'])}")
        for r in report["rejected"]:
            print(f"  rejected {r}", file=sys.stderr)
        here = str(args.cache.resolve())
        for there in report["packed_from"]:
            if there != here:
                print(f"jax cache: WARNING: packed from {there}, unpacked into {here}: JAX's key holds the "
                      f"cache's path, so these entries will not be hit; set JAX_COMPILATION_CACHE_DIR={there}",
                      file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
