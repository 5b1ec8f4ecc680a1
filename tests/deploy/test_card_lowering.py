"""benchmarks/card_lowering.py: the card's programs lowered for CUDA on this CPU, so that what
would stop a device call while tracing or lowering is found here."""

import json

import jax
import jax.numpy as jnp
import pytest

from benchmarks import card_lowering
from sim import point_kernel
from tests.league_db.conftest import ROOT

AGENTS, POINTS, C1, C2 = 4, 200, 32, 64  # 200 points: two 128-point chunks, the second padded


def kernel_args():
    shapes = [(AGENTS, POINTS), (POINTS, C1), (POINTS, C1), (C1, C2), (C2,), (C2,), (C2,)]
    return [jax.ShapeDtypeStruct(s, jnp.float32) for s in shapes]


def pooled():
    # A fresh function each time: jit would otherwise reuse a trace made under another CHUNK.
    return jax.jit(lambda *a: point_kernel.pooled_points(*a, 1e-6))


def test_the_point_kernel_lowers_to_triton_for_cuda_and_to_the_interpreter_on_cpu():
    module, _ = card_lowering.export_for_cuda(pooled(), *kernel_args())
    assert card_lowering.custom_calls(module).get("__gpu$xla.gpu.triton") == 1
    on_cpu = jax.export.export(pooled(), platforms=["cpu"])(*kernel_args()).mlir_module()
    assert "xla.gpu.triton" not in on_cpu  # the same traced program runs in Pallas's interpreter here


def test_the_kernel_s_triton_ir_comes_out_of_the_lowered_module_once():
    def twice(rho_a, rho_b, *rest):  # two calls of one kernel, on different inputs
        return point_kernel.pooled_points(rho_a, *rest, 1e-6), point_kernel.pooled_points(rho_b, *rest, 1e-6)

    rho, *rest = kernel_args()
    module, _ = card_lowering.export_for_cuda(jax.jit(twice), rho, rho, *rest)
    assert card_lowering.custom_calls(module)["__gpu$xla.gpu.triton"] == 2
    [kernel] = card_lowering.triton_kernels(module)  # the same kernel twice is compiled once
    assert kernel["name"] == "kernel" and kernel["num_warps"] == 4 and kernel["num_stages"] == 3
    assert "tt.func public @kernel" in kernel["ttir"] and "tt.dot" in kernel["ttir"]
    assert "loc(" not in kernel["ttir"]  # Triton's parser is given no debug locations


def test_a_kernel_s_resources_are_read_and_checked_against_an_h100_s_sm():
    usage = " Function kernel:\n  REG:207 STACK:0 SHARED:1024 LOCAL:0 CONSTANT[0]:608 TEXTURE:0\n"
    fits = card_lowering.resources(usage, shared_bytes=75776, num_warps=4)
    assert fits == {"registers": 207, "spilled_bytes": 0, "stack_bytes": 0, "shared_bytes": 76800,
                    "blocks_per_sm": 2, "broken": []}  # 207 x 128 threads: two blocks fill the registers
    too_big = card_lowering.resources(usage, shared_bytes=240000, num_warps=8)
    assert len(too_big["broken"]) == 1 and "shared memory" in too_big["broken"][0]  # 207 x 256 still fits
    assert len(card_lowering.resources(usage, shared_bytes=0, num_warps=16)["broken"]) == 1  # 207 x 512 does not
    with pytest.raises(ValueError, match="no resource line"):
        card_lowering.resources("cuobjdump: fatal", 0, 4)


def test_a_kernel_that_triton_cannot_take_is_caught_on_this_cpu(monkeypatch):
    # Triton wants power-of-two blocks: a 96-point chunk is what the card would refuse.
    monkeypatch.setattr(point_kernel, "CHUNK", 96)
    with pytest.raises(Exception, match="power of 2"):
        card_lowering.export_for_cuda(pooled(), *kernel_args())


def test_the_trainer_and_the_match_runner_lower_for_cuda_and_a_bad_setting_is_a_failed_row(tmp_path, capsys):
    out = tmp_path / "lowering.json"
    rc = card_lowering.main(["--config", str(ROOT / "deploy/recipes/fused_cpu.toml"), "--num-envs", "8",
                             "--settings", "", "env.arena.half_size_m=-1", "--triton-arch", "none",
                             "--json", str(out)])
    assert rc == 1  # one setting failed
    rows = json.loads(out.read_text())["rows"]
    assert [(r["setting"], r["program"], r["ok"]) for r in rows] == [
        ("", "iteration", True), ("", "match", True),
        ("env.arena.half_size_m=-1", "iteration", False), ("env.arena.half_size_m=-1", "match", False)]
    assert all(r["module_chars"] > 0 and "custom_calls" in r for r in rows[:2])
    assert {r["stage"] for r in rows[2:]} == {"config"} and all("half_size_m" in r["error"] for r in rows[2:])
    printed = capsys.readouterr().out
    assert "FAILED at config" in printed and printed.count(" ok") >= 2


def test_a_setting_keeps_the_commas_of_its_toml_arrays_and_strings():
    from benchmarks.fused_iteration import parse_setting

    assert parse_setting('env.random_episode_start=true,env.actuators.torque_limit_nm=[23.5,23.5,23.5],'
                         'train.name="a,b"') == {"env.random_episode_start": True,
                                                 "env.actuators.torque_limit_nm": [23.5, 23.5, 23.5],
                                                 "train.name": "a,b"}
    assert parse_setting("") == {}
    with pytest.raises(SystemExit, match="expected key=value"):
        parse_setting("ppo.entropy_coef=0.001,23.5")


def test_the_kernel_sweep_agrees_with_the_xla_maths_at_every_tiling(tmp_path):
    from benchmarks import point_kernel_sweep

    out = tmp_path / "sweep.json"
    # 200 points: one whole and one padded chunk at 128, seven chunks at 32 (the last one padded).
    assert point_kernel_sweep.main(["--agents", "3", "--points", "200", "--chunks", "32", "128", "--warps", "4",
                                    "--repeats", "1", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["variant"] for r in rows] == ["xla", "pallas chunk 32 warps 4", "pallas chunk 128 warps 4"]
    assert all(r["max_abs_diff"] < 1e-4 and r["median_ms"] > 0 for r in rows)
    with pytest.raises(SystemExit):
        point_kernel_sweep.main(["--chunks", "96"])  # not a power of two: refused before anything runs
