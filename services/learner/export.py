"""`pounce export`: a trained policy as an ONNX file a robot stack can load, with a JSON sidecar.

    pounce export runs/fused/checkpoints/iter-00001000.prey.ckpt --format onnx --out exported/

The ONNX graph is the actor's mean action with the observation normaliser folded in: it takes
the raw observation `obs` [batch, N] (float32, the slot table in the sidecar) and returns
`action_mean` [batch, 12]. The graph is traced by jax2onnx from the same `PolicyNetworks.distribution`
the actors run, so there is one definition of the policy. The sidecar (`<name>.json`) says
everything the graph does not: the observation slots and the history stack, how an action
becomes joint targets (scale, clip, standing pose, the PD gains and limits it was trained
with), the control rate, and which checkpoint this is (id, sha256, iteration, sim_version).

Any checkpoint file the project writes for one role exports: a fused trainer's
`iter-*.<role>.ckpt`, a learner's `step-*.ckpt` or a league blob. The vision variants are
refused: their actor also needs the estimator (LiDAR encoder and GRU memory), which this export
does not write yet.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pathlib
from typing import Any

from services.common import checkpoint
from services.common import config as config_lib
from services.common.files import write_atomic

FORMAT = "pounce-policy-onnx-v1"
INPUT_NAME = "obs"
OUTPUT_NAME = "action_mean"
FORMATS = ("onnx",)


class ExportError(ValueError):
    """A checkpoint that cannot be exported, said in one line."""


@dataclasses.dataclass(frozen=True)
class _EnvFile:
    """A profile read for its [env] only (`--config`: export under another game's settings)."""

    env: config_lib.EnvSection = config_lib.EnvSection()


def load_policy(path: pathlib.Path, env_config: str | None = None):
    """-> (env, networks, policy params, metadata, sha256) of one role's checkpoint file."""
    import jax

    from sim.networks import networks_for, policy_params

    if not path.is_file():
        raise ExportError(f"{path}: no such file")
    data = path.read_bytes()
    try:
        metadata = checkpoint.metadata_of_bytes(data)
    except checkpoint.CheckpointError as err:
        raise ExportError(f"{path}: {err}") from None
    if metadata.get("role") not in ("predator", "prey"):
        raise ExportError(f"{path}: the metadata names no role (predator or prey)")
    try:
        if env_config is not None:
            section = config_lib.load_sections(_EnvFile, env_config).env
        else:
            section = config_lib.EnvSection.of_checkpoint(metadata)
    except config_lib.ConfigError as err:
        raise ExportError(f"{path}: {err}") from None
    from sim.observations import VISION_VARIANTS

    if section.obs in VISION_VARIANTS:
        raise ExportError(f"{path}: a {section.obs} policy also needs its estimator (LiDAR encoder and GRU), "
                          "which export does not write; privileged policies export")
    env = section.make(1)
    networks = networks_for(env)
    template = policy_params(networks.init(jax.random.PRNGKey(0)))
    try:
        params = checkpoint.policy_params_from_blob(template, data)
    except checkpoint.CheckpointError as err:
        raise ExportError(f"{path}: {err}") from None
    return env, networks, params, metadata, hashlib.sha256(data).hexdigest()




def sidecar(env, networks, params, metadata: dict[str, Any], digest: str, source: pathlib.Path,
            onnx_name: str, onnx_sha256: str) -> dict[str, Any]:
    """The contract around the graph: what goes in, what comes out, and where it came from."""
    import numpy as np

    from sim.observations import PROPRIO_WIDTH, slot_offsets, variant_slots
    from sim.scene import DEFAULT_JOINT_POS, JOINTS_PER_LEG, LEGS

    cfg = env.config
    slots = variant_slots(cfg.observation, cfg.obs)
    offsets = slot_offsets(slots)
    frame = [s for s in slots if s.kind == "deployable"][:5]  # the proprio frame x_t (eq. 2)
    assert sum(s.width for s in frame) == PROPRIO_WIDTH
    drive = env.drive
    role = metadata["role"]
    log_std = np.asarray(params["actor"]["params"]["log_std"], np.float64)
    return {
        "format": FORMAT,
        "onnx": {"file": onnx_name, "sha256": onnx_sha256, "input": INPUT_NAME, "output": OUTPUT_NAME},
        "checkpoint": {
            "file": source.name, "sha256": digest, "checkpoint_id": metadata.get("checkpoint_id"),
            "role": role, "kind": metadata.get("kind"), "iteration": metadata.get("iteration"),
            "update_step": metadata.get("update_step"), "env_steps": metadata.get("env_steps"),
            "sim_version": metadata.get("sim_version", cfg.sim_version),
        },
        "game": {"terrain": cfg.terrain, "obs": cfg.obs, "sim_version": cfg.sim_version,
                 "episode_steps": cfg.episode_steps},
        "observation": {
            "name": INPUT_NAME, "shape": ["batch", env.obs_size["actor"]], "dtype": "float32",
            "normalizer": "folded into the graph ((obs - mean) / std, clipped to +-10): feed raw values",
            "slots": [{"name": s.name, "start": offsets[s.name].start, "stop": offsets[s.name].stop,
                       "kind": s.kind, "doc": s.doc} for s in slots],
            "role_one_hot": [1.0, 0.0] if role == "predator" else [0.0, 1.0],
            "time_to_go": f"(T - t) / T with T = {cfg.episode_steps} policy steps and t the steps since the "
                          "episode began; a deployed policy that runs without an episode can hold it at 1",
            "history": {
                "frames": cfg.observation.history_len, "frame_width": PROPRIO_WIDTH,
                "frame": [{"name": s.name, "width": s.width} for s in frame],
                "order": "oldest first, the current frame (the first five slots of this observation) last",
                "at_reset": "every frame is the first observation's proprio frame",
                "update": "each step, drop the oldest frame and append the new current frame",
            },
        },
        "action": {
            "name": OUTPUT_NAME, "shape": ["batch", env.action_size],
            "joints": [f"{leg}_{j}" for leg in LEGS for j in JOINTS_PER_LEG],
            "clip": cfg.actuators.action_clip, "scale_rad": cfg.actuators.action_scale_rad,
            "default_joint_pos_rad": [float(x) for x in DEFAULT_JOINT_POS],
            "joint_target": "default_joint_pos_rad + scale_rad * clip(action_mean, -clip, clip), "
                            "then clipped to the joint ranges",
            "training_std": [float(x) for x in np.exp(log_std)],
            "pd": {"kp": [float(x) for x in np.asarray(drive.kp)], "kd": [float(x) for x in np.asarray(drive.kd)],
                   "torque_limit_nm": [float(x) for x in np.asarray(drive.torque_limit)],
                   "velocity_limit_rad_s": cfg.actuators.velocity_limit_rad_s,
                   "saturation_torque_nm": [float(x) for x in np.asarray(drive.saturation)],
                   "law": "tau = kp (target - q) - kd qdot, clipped to the limits, every physics step"},
        },
        "control": {"rate_hz": round(1.0 / env.ctrl_dt_s, 6), "dt_s": env.ctrl_dt_s,
                    "physics_dt_s": float(env.mj_model.opt.timestep), "substeps": cfg.substeps},
    }


def export_onnx(path: str | pathlib.Path, out_dir: str | pathlib.Path | None = None,
                env_config: str | None = None) -> tuple[pathlib.Path, pathlib.Path]:
    """Writes <out_dir>/<checkpoint name>.onnx and its .json sidecar; returns both paths."""
    try:
        import onnx
        from jax2onnx import to_onnx
    except ImportError as err:
        raise ExportError(f"export needs jax2onnx and onnx ({err}); install the project's [export] extra") from None
    source = pathlib.Path(path)
    env, networks, params, metadata, digest = load_policy(source, env_config)
    out = pathlib.Path(out_dir) if out_dir is not None else source.parent
    out.mkdir(parents=True, exist_ok=True)
    stem = source.name.removesuffix(".ckpt")

    def action_mean(obs):  # the params are constants of the graph
        return networks.distribution(params, obs)[0]

    model = to_onnx(action_mean, [("batch", env.obs_size["actor"])], model_name=f"pounce_{metadata['role']}",
                    input_names=[INPUT_NAME], output_names=[OUTPUT_NAME])
    model.doc_string = f"pounce {metadata['role']} policy from {source.name} (sha256 {digest})"
    data = model.SerializeToString()
    onnx.checker.check_model(model)
    onnx_path, json_path = out / f"{stem}.onnx", out / f"{stem}.json"
    write_atomic(onnx_path, data)
    card = sidecar(env, networks, params, metadata, digest, source, onnx_path.name, hashlib.sha256(data).hexdigest())
    write_atomic(json_path, (json.dumps(card, indent=1) + "\n").encode())
    return onnx_path, json_path


def main(args) -> int:
    if args.format not in FORMATS:
        raise ExportError(f"--format {args.format!r}: known formats are {', '.join(FORMATS)}")
    onnx_path, json_path = export_onnx(args.checkpoint, args.out, args.config)
    print(f"wrote {onnx_path} and {json_path}")
    return 0
