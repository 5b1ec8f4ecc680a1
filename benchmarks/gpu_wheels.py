"""The Python 3.12 wheels a device call carries to the GPU machine, which has jax (CUDA), flax,
optax and orbax but installs nothing by itself (benchmarks/gpu_session.sh installs a folder of
these). Each set is what one kind of call imports, at the versions constraints.txt pins:

    python3 benchmarks/gpu_wheels.py train        # -> .whl_train/ (the fused trainer, the A/B, outcomes)
    python3 benchmarks/gpu_wheels.py sim          # -> .whl_sim/   (the env alone: sim_throughput, warp_gpu.sh)
    python3 benchmarks/gpu_wheels.py league       # -> .whl_league/ (the service stack: deploy_gpu.py, league_chunk.sh)

A folder that already holds exactly its set's files is left as it is. Prints the set's size
against what one call may carry (64 MiB, run folders to resume included), and exits non-zero
when the set alone would not fit.
"""

from __future__ import annotations

import argparse
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
CARRY_LIMIT_B = 64 * 2**20

SIM = ("mujoco", "mujoco-core", "mujoco-mjx", "brax", "glfw", "trimesh")
TRAIN = SIM + ("PyOpenGL", "tensorboardX")
# The services on the card (the dashboard stays on the CPU: Rerun cannot travel). Zenoh for
# transport; mcap with Foxglove's protobuf schemas (and the compressors mcap writes with) for
# the evaluator's recordings.
# No PyOpenGL: nothing in the stack renders, and mujoco imports without it (its GL context is
# a placeholder until used); its 3.2 MB let the league's hour-state travel beside the wheels in
# one call.
LEAGUE = SIM + ("tensorboardX", "eclipse-zenoh", "mcap", "mcap-protobuf-support", "foxglove-schemas-protobuf",
                "zstandard", "lz4")
SETS = {"sim": SIM, "train": TRAIN, "league": LEAGUE}

# The GPU machine: x86-64 Linux, CPython 3.12.
PLATFORM_ARGS = ("--python-version", "3.12", "--implementation", "cp", "--abi", "cp312", "--abi", "abi3",
                 "--abi", "none", "--only-binary=:all:",
                 "--platform", "manylinux_2_28_x86_64", "--platform", "manylinux_2_27_x86_64",
                 "--platform", "manylinux_2_17_x86_64", "--platform", "manylinux2014_x86_64", "--platform", "any")


def pins(constraints: pathlib.Path = ROOT / "constraints.txt") -> dict[str, str]:
    """constraints.txt's `name==version` lines, by normalised name."""
    out = {}
    for line in constraints.read_text().splitlines():
        m = re.match(r"^\s*([A-Za-z0-9_.-]+)\s*==\s*([^\s;#]+)", line)
        if m:
            out[normalise(m.group(1))] = m.group(2)
    return out


def normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def requirements(set_name: str, pinned: dict[str, str]) -> list[str]:
    missing = [n for n in SETS[set_name] if normalise(n) not in pinned]
    if missing:
        raise SystemExit(f"constraints.txt pins no version of {', '.join(missing)}")
    return [f"{n}=={pinned[normalise(n)]}" for n in SETS[set_name]]


def wheel_project(filename: str) -> str:
    """`mujoco_core-4.0.1-cp312-...whl` -> `mujoco-core`."""
    return normalise(filename.split("-")[0])


def is_complete(folder: pathlib.Path, reqs: list[str]) -> bool:
    if not folder.is_dir():
        return False
    have = {}
    for f in folder.glob("*.whl"):
        parts = f.name.split("-")
        have[wheel_project(f.name)] = parts[1] if len(parts) > 1 else ""
    want = {normalise(r.split("==")[0]): r.split("==")[1] for r in reqs}
    return have == want


def download(reqs: list[str], folder: pathlib.Path) -> None:
    """All or nothing: into a temp folder first, so a failed download leaves no half set."""
    with tempfile.TemporaryDirectory(prefix="gpu-wheels-") as tmp:
        cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--disable-pip-version-check",
               "-d", tmp, *PLATFORM_ARGS, *reqs]
        print("downloading", " ".join(reqs), flush=True)
        result = subprocess.run(cmd)
        if result.returncode != 0:
            raise SystemExit(f"pip download failed ({result.returncode}); nothing written to {folder}")
        folder.mkdir(parents=True, exist_ok=True)
        for old in folder.glob("*.whl"):
            old.unlink()
        for new in pathlib.Path(tmp).glob("*.whl"):
            shutil.move(new, folder / new.name)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("set", choices=sorted(SETS))
    parser.add_argument("--dir", type=pathlib.Path, help="the folder (default: .whl_<set> in the repo root)")
    args = parser.parse_args(argv)
    folder = (args.dir or ROOT / f".whl_{args.set}").resolve()
    reqs = requirements(args.set, pins())
    if is_complete(folder, reqs):
        print(f"{folder} already holds the {args.set} set")
    else:
        download(reqs, folder)
        if not is_complete(folder, reqs):
            raise SystemExit(f"{folder} does not hold exactly {', '.join(reqs)} after the download")
    size = sum(f.stat().st_size for f in folder.glob("*.whl"))
    print(f"{folder.name}: {len(reqs)} wheels, {size / 2**20:.1f} MiB of the {CARRY_LIMIT_B / 2**20:.0f} MiB "
          f"one call carries ({(CARRY_LIMIT_B - size) / 2**20:.1f} MiB left for run folders)")
    return 0 if size <= CARRY_LIMIT_B else 1


if __name__ == "__main__":
    sys.exit(main())
