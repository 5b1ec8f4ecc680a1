"""Lowers, on this CPU, the programs a device call compiles, for CUDA: the fused trainer's
iteration and the match runner. It finds before a call what would stop it on the card while
tracing or lowering: an API the card's jax has removed (the first card call of the point kernel
lost 117 s to `pl.dot`), or a Pallas kernel that Triton's lowering does not take.

    bash benchmarks/card_preflight.sh --config deploy/recipes/fused_gpu_full_vision.toml \
        --settings "" env.estimator.point_kernel=pallas

`card_preflight.sh` runs this in `.venv_card`: Python 3.12 with the GPU machine's jax, flax,
optax and numpy (`benchmarks/card_image.txt`) and the wheels a call carries (`.whl_train`,
installed as the card installs them), so the programs are traced by the card's versions. Under
the repo's own `.venv` (jax 0.9.2) it checks them against this machine's jax.

Each setting is a comma-separated list of profile overrides, as in `fused_iteration.py`. Nothing
is computed: the arguments come from `jax.eval_shape`, and `jax.export` lowers each jitted
program for `cuda`, on an abstract H100 (`--device-kind`, which Pallas's Triton lowering reads
for the compute capability). Prints a row per setting and program: ok or the stage and error,
seconds, and the custom calls in the lowered module (`__gpu$xla.gpu.triton` is a Pallas kernel
on Triton). Exits 1 if any row failed.

Where Triton is installed (`.venv_card` has the image's triton 3.6.0), each Pallas kernel's
Triton IR is also compiled for sm_90 (`--triton-arch`), and its registers, spills and shared
memory are checked against an H100's SM: a kernel that would not launch fails its row.

What it cannot see: XLA's own compile on the card (XLA builds its own Triton, not the package),
autotuning, memory at the card's batch sizes, and anything at run time. Those still need the card.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import hashlib
import importlib.util
import json
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import time
import traceback

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.fused_iteration import parse_setting  # noqa: E402

DEFAULT_SETTINGS = ("", "env.obs=full_vision", "env.obs=full_vision,env.estimator.point_kernel=pallas")
# Pallas's GPU kernels are custom calls that jax.export does not allow by default.
TRITON_TARGETS = ("__gpu$xla.gpu.triton", "triton_kernel_call")


def abstract_gpu(device_kind: str):
    """-> (a context in which lowering sees `device_kind` as the GPU, whether it does). It does
    not where this jax's AbstractMesh takes no abstract device (jax 0.9.2's Triton lowering then
    assumes its own fallback compute capability, 8.0)."""
    from jax.sharding import AbstractDevice, AbstractMesh, use_abstract_mesh

    try:
        device = AbstractDevice(device_kind=device_kind, num_cores=None, platform="gpu")
        return use_abstract_mesh(AbstractMesh((1,), ("x",), abstract_device=device)), True
    except TypeError:
        return contextlib.nullcontext(), False


def export_for_cuda(fn, *args, device_kind: str = "NVIDIA H100 80GB HBM3") -> tuple[str, bool]:
    """`jax.export` the jitted `fn` at `args` (arrays or ShapeDtypeStructs) for cuda ->
    (the lowered module's text, whether lowering saw `device_kind`). Raises what lowering raises."""
    from jax import export

    gpu, saw_device = abstract_gpu(device_kind)
    with gpu:
        exported = export.export(
            fn, platforms=["cuda"],
            disabled_checks=[export.DisabledSafetyCheck.custom_call(t) for t in TRITON_TARGETS])(*args)
    return exported.mlir_module(), saw_device


def custom_calls(module: str) -> dict[str, int]:
    """How often each custom-call target appears in a lowered module's text."""
    return dict(collections.Counter(re.findall(r"custom_call @([\w$.]+)", module)))


def triton_kernels(module: str) -> list[dict]:
    """The Pallas kernels of a lowered module, once each: name, Triton IR as text, and the warps
    and pipeline stages that XLA would compile it with."""
    from jax._src.interpreters import mlir
    from jax._src.lib.mlir import ir
    from jax._src.lib.triton import dialect

    found = {}
    with mlir.make_ir_context():
        def visit(op):
            if (op.name == "stablehlo.custom_call"
                    and ir.StringAttr(op.attributes["call_target_name"]).value == TRITON_TARGETS[0]):
                config = ir.DictAttr(op.attributes["mhlo.backend_config"])
                found.setdefault(ir.StringAttr(config["ir"]).value_bytes, (
                    ir.StringAttr(config["name"]).value, ir.IntegerAttr(config["num_warps"]).value,
                    ir.IntegerAttr(config["num_stages"]).value))
            return ir.WalkResult.ADVANCE

        ir.Module.parse(module).operation.walk(visit)
    kernels = []
    for bytecode, (name, warps, stages) in found.items():
        context = ir.Context()
        dialect.register_dialect(context)
        context.allow_unregistered_dialects = True
        text = ir.Module.parse(bytecode, context).operation.get_asm(enable_debug_info=False)
        kernels.append({"name": name, "num_warps": warps, "num_stages": stages, "ttir": text})
    return kernels


# Run apart from JAX (Triton brings its own LLVM): the IR file -> a cubin for the arch, whose
# resources the cuobjdump inside Triton's package reads.
_COMPILE = r"""
import json, pathlib, re, subprocess, sys
import triton
from triton.backends.compiler import GPUTarget
path, arch, warps, stages = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
kernel = triton.compile(path, target=GPUTarget("cuda", arch, 32), options={"num_warps": warps, "num_stages": stages})
cubin = pathlib.Path(path).with_suffix(".cubin")
cubin.write_bytes(kernel.asm["cubin"])
tool = pathlib.Path(triton.__file__).parent / "backends" / "nvidia" / "bin" / "cuobjdump"
usage = subprocess.run([str(tool), "-res-usage", str(cubin)], capture_output=True, text=True, check=True).stdout
print(json.dumps({"triton": triton.__version__, "shared_bytes": kernel.metadata.shared, "res_usage": usage}))
"""
# One H100 or H200 SM: 64 Ki registers, at most 255 a thread, 227 KiB of shared memory a block.
SM90_LIMITS = {"registers_per_sm": 65536, "registers_per_thread": 255, "shared_bytes_per_block": 232448}


def resources(res_usage: str, shared_bytes: int, num_warps: int) -> dict:
    """cuobjdump -res-usage's line for the kernel and Triton's shared memory -> the figures, and
    what breaks the card's limits (none: it fits)."""
    m = re.search(r"REG:(\d+) STACK:(\d+) SHARED:(\d+) LOCAL:(\d+)", res_usage)
    if not m:
        raise ValueError(f"no resource line in cuobjdump's output: {res_usage!r}")
    registers, stack, static_shared, local = map(int, m.groups())
    shared = shared_bytes + static_shared
    threads = 32 * num_warps
    broken = [what for what, bad in (
        (f"{registers} registers a thread > {SM90_LIMITS['registers_per_thread']}",
         registers > SM90_LIMITS["registers_per_thread"]),
        (f"{registers * threads} registers a block > {SM90_LIMITS['registers_per_sm']}",
         registers * threads > SM90_LIMITS["registers_per_sm"]),
        (f"{shared} bytes of shared memory > {SM90_LIMITS['shared_bytes_per_block']}",
         shared > SM90_LIMITS["shared_bytes_per_block"])) if bad]
    blocks_per_sm = min(SM90_LIMITS["registers_per_sm"] // max(registers * threads, 1),
                        SM90_LIMITS["shared_bytes_per_block"] // max(shared, 1))
    return {"registers": registers, "spilled_bytes": local, "stack_bytes": stack, "shared_bytes": shared,
            "blocks_per_sm": blocks_per_sm, "broken": broken}


def compile_triton(kernel: dict, arch: int, workdir: pathlib.Path) -> dict:
    """Compile one kernel's Triton IR with this environment's Triton -> resources(), or raises."""
    path = workdir / f"{kernel['name']}-{hashlib.sha256(kernel['ttir'].encode()).hexdigest()[:12]}.ttir"
    path.write_text(kernel["ttir"])
    run = subprocess.run([sys.executable, "-c", _COMPILE, str(path), str(arch), str(kernel["num_warps"]),
                          str(kernel["num_stages"])], capture_output=True, text=True, timeout=600)
    if run.returncode:
        last = (run.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"Triton could not compile {kernel['name']}: {last}")
    out = json.loads(run.stdout.strip().splitlines()[-1])
    return {"name": kernel["name"], "triton": out["triton"], "num_warps": kernel["num_warps"],
            "num_stages": kernel["num_stages"], **resources(out["res_usage"], out["shared_bytes"], kernel["num_warps"])}


PROGRAMS = ("iteration", "match")
"""iteration: the fused trainer's jitted iteration (rollout, both roles' PPO and estimator
updates). match: the match runner that `checkpoint_outcomes.py` and the evaluator play whole
episodes with (one param pair, deterministic)."""


def _program(name: str, trainer, key):
    """(the jitted function, its abstract arguments) for one of PROGRAMS."""
    import jax

    if name == "iteration":
        learners = jax.eval_shape(trainer.init_learners, key)
        opt = jax.eval_shape(trainer.init_estimator_optimizers, learners)
        state = jax.eval_shape(lambda k: trainer.env.reset(k), key)
        return trainer.iteration_fn, (learners, opt, state, key)
    from sim.networks import networks_for, policy_params
    from sim.rollout import make_match_runner
    from sim.scene import ROLES

    env = trainer.env
    networks = networks_for(env)
    one = jax.eval_shape(lambda k: policy_params(networks.init(k)), key)
    grouped = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct((1, *x.shape), x.dtype), one)
    state = jax.eval_shape(lambda k: env.reset(k, random_start=False), key)
    run = jax.jit(make_match_runner(env, networks, groups=1, deterministic=True))
    return run, ({role: grouped for role in ROLES}, state, key)


def lower_setting(config: str | None, overrides: dict, programs, device_kind: str,
                  num_envs: int | None, arch: int | None = None) -> list[dict]:
    """Export one setting's programs for cuda -> a row each. The programs' own errors are what
    this reports, so none is raised: a row says at which stage it failed, and why."""
    import jax

    from services.common.config import load_toml
    from services.learner import fused

    t0 = time.perf_counter()
    try:
        extra = {"train.num_envs": num_envs} if num_envs else {}
        trainer = fused.FusedTrainer(load_toml(fused.FusedConfig, config, {**extra, **overrides}))
    except Exception as error:  # noqa: BLE001 - a bad setting fails every program the same way
        failed = _failure("config", error, t0)
        return [{"program": name, **failed} for name in programs]
    key = jax.ShapeDtypeStruct((2,), jax.numpy.uint32)
    rows = []
    for name in programs:
        t0, stage = time.perf_counter(), "trace"
        try:
            fn, args = _program(name, trainer, key)
            stage = "lower"
            module, saw_device = export_for_cuda(fn, *args, device_kind=device_kind)
            row = {"program": name, "ok": True, "custom_calls": custom_calls(module), "module_chars": len(module),
                   "abstract_device": device_kind if saw_device else None}
            if arch is not None:
                stage = "triton"
                with tempfile.TemporaryDirectory() as workdir:
                    row["triton_kernels"] = [compile_triton(k, arch, pathlib.Path(workdir))
                                             for k in triton_kernels(module)]
                broken = [b for k in row["triton_kernels"] for b in k["broken"]]
                if broken:
                    row.update(ok=False, stage=stage, error="; ".join(broken))
            rows.append({**row, "seconds": round(time.perf_counter() - t0, 2)})
        except Exception as error:  # noqa: BLE001
            rows.append({"program": name, **_failure(stage, error, t0)})
    return rows


def _failure(stage: str, error: BaseException, t0: float) -> dict:
    return {"ok": False, "stage": stage, "error": f"{type(error).__name__}: {error}".splitlines()[0][:500],
            "where": _last_repo_frame(error), "seconds": round(time.perf_counter() - t0, 2)}


def _last_repo_frame(error: BaseException) -> str | None:
    """The innermost frame in this repo's code: where a fix would go."""
    frames = [f for f in traceback.extract_tb(error.__traceback__)
              if f.filename.startswith(str(ROOT)) and "site-packages" not in f.filename and f.filename != __file__]
    if not frames:
        return None
    f = frames[-1]
    return f"{pathlib.Path(f.filename).relative_to(ROOT)}:{f.lineno} ({f.name})"


def versions() -> dict:
    import importlib.metadata as md

    out = {"python": sys.version.split()[0]}
    for name in ("jax", "jaxlib", "flax", "optax", "mujoco", "mujoco-mjx", "brax"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="a fused profile (default: the built-in defaults)")
    parser.add_argument("--settings", nargs="*", default=list(DEFAULT_SETTINGS),
                        help='comma-separated overrides per setting; "" is the profile as it is')
    parser.add_argument("--programs", nargs="+", default=list(PROGRAMS), choices=PROGRAMS)
    parser.add_argument("--num-envs", type=int, help="train.num_envs (default: the profile's)")
    parser.add_argument("--device-kind", default="NVIDIA H100 80GB HBM3",
                        help="the GPU that Pallas's Triton lowering targets")
    parser.add_argument("--triton-arch", default="auto",
                        help="compile each Pallas kernel's Triton IR for this compute capability (90: H100 "
                             "and H200) with the installed Triton, and check the SM's limits; 'auto': 90 "
                             "where Triton is installed, else not; 'none': do not")
    parser.add_argument("--json", type=pathlib.Path, help="also write the rows here")
    args = parser.parse_args(argv)
    if args.config and not pathlib.Path(args.config).is_file():
        parser.error(f"--config {args.config}: no such file")
    settings = [(text, parse_setting(text)) for text in args.settings]  # exits on a malformed one
    has_triton = importlib.util.find_spec("triton") is not None
    if args.triton_arch == "auto":
        arch = 90 if has_triton else None
    elif args.triton_arch == "none":
        arch = None
    elif not args.triton_arch.isdigit():
        parser.error(f"--triton-arch {args.triton_arch!r}: a compute capability like 90, auto or none")
    elif not has_triton:
        parser.error("--triton-arch: Triton is not installed here (card_preflight.sh's .venv_card has it)")
    else:
        arch = int(args.triton_arch)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")  # lowering only: nothing here needs a device
    report = {"versions": versions(), "config": args.config, "triton_arch": arch, "rows": []}
    print(f"lowering for cuda with {', '.join(f'{k} {v}' for k, v in report['versions'].items() if v)}; "
          + (f"Pallas kernels compiled by Triton for sm_{arch}" if arch else "Pallas kernels not compiled"),
          flush=True)
    for text, overrides in settings:
        for row in lower_setting(args.config, overrides, args.programs, args.device_kind, args.num_envs, arch):
            row = {"setting": text, "overrides": overrides, **row}
            report["rows"].append(row)
            status = "ok" if row["ok"] else f"FAILED at {row['stage']}: {row['error']}" + (
                f" [{row['where']}]" if row.get("where") else "")
            calls = ", ".join(f"{k} x{v}" for k, v in sorted(row.get("custom_calls", {}).items()))
            print(f"{text or '(profile)':<56} {row['program']:<9} {row['seconds']:6.1f} s  {status}"
                  + (f"  custom calls: {calls}" if calls else ""), flush=True)
            for k in row.get("triton_kernels", []):
                print(f"    {k['name']}: Triton {k['triton']}, {k['num_warps']} warps, {k['registers']} registers, "
                      f"{k['spilled_bytes']} B spilled, {k['shared_bytes']} B shared, {k['blocks_per_sm']} blocks/SM",
                      flush=True)
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0 if all(r["ok"] for r in report["rows"]) else 1


if __name__ == "__main__":
    sys.exit(main())
