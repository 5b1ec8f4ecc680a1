"""MuJoCo Warp onto the GPU machine (issue 30): warp-lang 1.19.0's wheel is 149 MB, one device
call carries at most 64 MiB, and that machine installs nothing by itself.

Here (with PyPI):
    python3 benchmarks/warp_carry.py pack [--wheel-dir DIR] [--part-mb 44]
        downloads warp-lang 1.19.0 and mujoco-warp 4.0.0 (py3.12, manylinux), drops what a
        CUDA-only run never loads (warp/bin/warp-clang.so: LLVM for CPU kernels, which warp loads
        only if the file exists; warp/examples and warp/tests), rewrites the wheel's RECORD,
        xz-compresses it (warp.so is 299 MB, 115 MB deflated, ~78 MB as xz) and splits the xz
        stream into .whl_warp_part1/, .whl_warp_part2/, ... each with a manifest of sha256s.
On the GPU machine, one call per part while the machine stays warm (~30 s between calls):
    python3 benchmarks/warp_carry.py receive .whl_warp_partK     (carry .whl_warp_partK)
        moves the part into .warp_parts/ (git-ignored, never carried, so it survives between
        calls on a warm machine) and, once every part is there, checks each sha256, joins and
        decompresses them and installs both wheels into /tmp/site. A part that finds an earlier
        one missing says the machine was not kept warm: start again from part 1.
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import io
import json
import lzma
import pathlib
import shutil
import subprocess
import sys
import tempfile
import zipfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
WARP = "warp-lang==1.19.0"
MUJOCO_WARP = "mujoco-warp==4.0.0"
DROPPED = ("warp/bin/warp-clang.so", "warp/examples/", "warp/tests/")
RECEIVED = ROOT / ".warp_parts"


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def trim_wheel(src: pathlib.Path) -> tuple[str, bytes, int]:
    """-> (wheel file name, the wheel without DROPPED, stored uncompressed so xz sees the bytes,
    bytes dropped). Its RECORD lists what is left, with fresh hashes."""
    out = io.BytesIO()
    dropped = 0
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as zout:
        record_name = next(n for n in zin.namelist() if n.endswith(".dist-info/RECORD"))
        rows = []
        for info in zin.infolist():
            if info.filename == record_name:
                continue
            if info.filename.startswith(DROPPED):
                dropped += info.file_size
                continue
            data = zin.read(info)
            zout.writestr(info.filename, data, zipfile.ZIP_STORED)
            digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
            rows.append(f"{info.filename},sha256={digest},{len(data)}")
        rows.append(f"{record_name},,")
        zout.writestr(record_name, "\n".join(rows) + "\n")
    return src.name, out.getvalue(), dropped


def _xz(data: bytes) -> bytes:
    """xz -9e on two threads where the xz command is (minutes faster), else Python's lzma."""
    if shutil.which("xz"):
        done = subprocess.run(["xz", "-9e", "-T2", "-c"], input=data, capture_output=True, check=True)
        return done.stdout
    return lzma.compress(data, preset=9 | lzma.PRESET_EXTREME)


def pack(args) -> int:
    wheels = pathlib.Path(args.wheel_dir)
    wheels.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:", "--python-version",
                    "3.12", "--platform", "manylinux_2_28_x86_64", "-d", str(wheels), WARP, MUJOCO_WARP], check=True)
    warp = next(wheels.glob("warp_lang-1.19.0-*.whl"))
    mujoco_warp = next(wheels.glob("mujoco_warp-4.0.0-*.whl"))
    name, trimmed, dropped = trim_wheel(warp)
    print(f"{warp.name}: {warp.stat().st_size / 1e6:.1f} MB; without {', '.join(DROPPED)} "
          f"({dropped / 1e6:.1f} MB unpacked): {len(trimmed) / 1e6:.1f} MB stored", flush=True)
    packed = _xz(trimmed)
    print(f"xz: {len(packed) / 1e6:.1f} MB", flush=True)
    size = int(args.part_mb * 1e6)
    chunks = [packed[i:i + size] for i in range(0, len(packed), size)]
    manifest = {"wheel": name, "wheel_sha256": _sha256(trimmed), "xz_sha256": _sha256(packed),
                "parts": [_sha256(c) for c in chunks], "extra_wheels": [mujoco_warp.name]}
    for k, chunk in enumerate(chunks, 1):
        folder = ROOT / f".whl_warp_part{k}"
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir()
        (folder / f"part{k}.xz").write_bytes(chunk)
        (folder / "manifest.json").write_text(json.dumps(manifest, indent=1))
        if k == len(chunks):  # the smallest part: the first leaves room for the sim's own wheels (.whl_sim)
            shutil.copy(mujoco_warp, folder / mujoco_warp.name)
        total = sum(p.stat().st_size for p in folder.iterdir())
        print(f"{folder.name}: {total / 1e6:.1f} MB (carry it with one call)")
    return 0


def receive(args) -> int:
    folder = pathlib.Path(args.part)
    manifest = json.loads((folder / "manifest.json").read_text())
    RECEIVED.mkdir(exist_ok=True)
    for item in folder.iterdir():
        shutil.copy(item, RECEIVED / item.name)
    have = []
    for k, digest in enumerate(manifest["parts"], 1):
        path = RECEIVED / f"part{k}.xz"
        if path.is_file() and _sha256(path.read_bytes()) == digest:
            have.append(k)
    mine = int(next(folder.glob("part*.xz")).stem[4:])
    earlier = [k for k in range(1, mine) if k not in have]
    if earlier:
        print(f"parts {earlier} are gone: the machine was not kept warm between calls; start again from part 1",
              file=sys.stderr)
        return 1
    if len(have) < len(manifest["parts"]):
        print(f"have parts {have} of {len(manifest['parts'])}: carry the next one within ~30 s")
        return 0
    packed = b"".join((RECEIVED / f"part{k}.xz").read_bytes() for k in range(1, len(have) + 1))
    if _sha256(packed) != manifest["xz_sha256"]:
        print("the joined parts do not match the manifest", file=sys.stderr)
        return 1
    wheel = lzma.decompress(packed)
    if _sha256(wheel) != manifest["wheel_sha256"]:
        print("the unpacked wheel does not match the manifest", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / manifest["wheel"]
        path.write_bytes(wheel)
        extra = [str(RECEIVED / w) for w in manifest["extra_wheels"]]
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-deps", "--no-compile",
                        "--upgrade", "--target", args.target, str(path), *extra], check=True)
    print(f"installed {manifest['wheel']} (trimmed) and {', '.join(manifest['extra_wheels'])} into {args.target}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("pack", help="here: download, trim, compress and split")
    p.add_argument("--wheel-dir", default="/tmp/warp_wheels")
    p.add_argument("--part-mb", type=float, default=44.0, help="each part's size (the carry limit is 64 MiB)")
    r = sub.add_parser("receive", help="on the GPU machine: take one part; install once all are there")
    r.add_argument("part", help="the carried .whl_warp_partK folder")
    r.add_argument("--target", default="/tmp/site")
    args = parser.parse_args(argv)
    return pack(args) if args.command == "pack" else receive(args)


if __name__ == "__main__":
    sys.exit(main())
