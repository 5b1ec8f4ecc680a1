"""MCAP recordings of evaluation matches: protobuf schemas that Foxglove and Rerun both read.

One file per match, `<dir>/<match>.mcap`:
- `/tf` — `foxglove.FrameTransforms`, one per policy step: the world pose of every link of both
  robots (`pred/trunk`, `prey/FL_calf`, ...), from the recorded qpos through MuJoCo's kinematics;
- `/match/step` — `pounce.MatchStep`, one per step: distance, both planar speeds, both rewards
  (a small message of our own, built from a descriptor at import: Foxglove's schemas have no
  plain scalar message, and every numeric field of it plots in both viewers);
- metadata `match`: checkpoint ids, seeds, sim version, outcome, episode length, and the
  lane's terrain layout as JSON (`terrain_layout`: live boxes and the safe zone).

Written to `<match>.mcap.tmp` and renamed when finished, so a stopped evaluator never leaves a
half-written file under the recording's name. No `rerun` import here: this runs in the evaluator.
"""

from __future__ import annotations

import json
import os
import pathlib
from typing import Any

import mujoco
import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap_protobuf.writer import Writer

TF_TOPIC = "/tf"
STEP_TOPIC = "/match/step"
STEP_FIELDS = ("time_s", "distance_m", "predator_speed_mps", "prey_speed_mps", "predator_reward", "prey_reward")


def _match_step_class():
    fdp = descriptor_pb2.FileDescriptorProto(name="pounce/match_step.proto", package="pounce", syntax="proto3")
    msg = fdp.message_type.add(name="MatchStep")
    for number, name in enumerate(STEP_FIELDS, start=1):
        msg.field.add(name=name, number=number, type=descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
                      label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("pounce.MatchStep"))


MatchStep = _match_step_class()


def robot_bodies(model: mujoco.MjModel) -> list[tuple[int, str]]:
    """(body id, name) of every robot link (the arena's world body excluded)."""
    return [(b, model.body(b).name) for b in range(1, model.nbody) if model.body(b).name.startswith(("pred/", "prey/"))]


def link_poses(model: mujoco.MjModel, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """qpos [T, nq] -> (xpos [T, nbody, 3], xquat [T, nbody, 4] w-x-y-z) by forward kinematics."""
    data = mujoco.MjData(model)
    xpos = np.empty((len(qpos), model.nbody, 3))
    xquat = np.empty((len(qpos), model.nbody, 4))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        xpos[t], xquat[t] = data.xpos, data.xquat
    return xpos, xquat


def write_match(path: str | os.PathLike, model: mujoco.MjModel, qpos: np.ndarray, scalars: np.ndarray,
                dt_s: float, metadata: dict[str, Any]) -> pathlib.Path:
    """qpos [T, nq] and scalars [T, 5] (sim.rollout.RECORDED_SCALARS order) of one episode."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    bodies = robot_bodies(model)
    xpos, xquat = link_poses(model, qpos)
    with open(tmp, "wb") as f:
        writer = Writer(f)
        writer.add_metadata("match", {k: str(v) for k, v in metadata.items()})
        for t in range(len(qpos)):
            ns = int(round(t * dt_s * 1e9))
            tf = FrameTransforms()
            for b, name in bodies:
                x = tf.transforms.add()
                x.timestamp.FromNanoseconds(ns)
                x.parent_frame_id, x.child_frame_id = "world", name
                x.translation.x, x.translation.y, x.translation.z = map(float, xpos[t, b])
                w, qx, qy, qz = map(float, xquat[t, b])
                x.rotation.x, x.rotation.y, x.rotation.z, x.rotation.w = qx, qy, qz, w
            writer.write_message(TF_TOPIC, tf, log_time=ns, publish_time=ns)
            step = MatchStep(time_s=t * dt_s, **dict(zip(STEP_FIELDS[1:], map(float, scalars[t]))))
            writer.write_message(STEP_TOPIC, step, log_time=ns, publish_time=ns)
        writer.finish()
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def layout_json(layout: dict[str, Any]) -> str:
    """One env's terrain layout (sim/terrain) as JSON for the recording's metadata: the live
    boxes (centre, quat, half sizes) and the safe zone; "{}" for a terrain without geometry."""
    if "centre" not in layout:
        return "{}"
    live = np.asarray(layout["centre"])[:, 2] > -1.0  # parked slots sit 5 m under the floor
    return json.dumps({
        "level": int(layout["level"]),
        "boxes": [{"centre": np.round(c, 5).tolist(), "quat": np.round(q, 6).tolist(), "half": np.round(h, 5).tolist()}
                  for c, q, h, keep in zip(layout["centre"], layout["quat"], layout["half"], live) if keep],
        "zone": np.round(np.asarray(layout["zone"]), 5).tolist(),
    })


def read_match(path: str | os.PathLike) -> dict[str, Any]:
    """-> {metadata, steps: [T] dicts, transforms: [T] {name: (xyz, xyzw)}} (tests, replay)."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out: dict[str, Any] = {"metadata": {}, "steps": [], "transforms": [], "log_times": []}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for record in reader.iter_metadata():
            out["metadata"].update(record.metadata)
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            if channel.topic == TF_TOPIC:
                out["transforms"].append({x.child_frame_id: ((x.translation.x, x.translation.y, x.translation.z),
                                                             (x.rotation.x, x.rotation.y, x.rotation.z, x.rotation.w))
                                          for x in decoded.transforms})
                out["log_times"].append(message.log_time)
            elif channel.topic == STEP_TOPIC:
                out["steps"].append({k: getattr(decoded, k) for k in STEP_FIELDS})
    return out
