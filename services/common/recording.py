"""MCAP recordings of evaluation matches: protobuf schemas that Foxglove and Rerun both read.

One file per match, `<dir>/<match>.mcap`:
- `/scene` — one `foxglove.SceneUpdate` at the match's start: every geom of both robots as a
  primitive (boxes, spheres, cylinders; a capsule is a cylinder and two spheres), in an entity
  per link that is frame-locked to that link's `/tf` frame, and the arena (floor, walls), the
  lane's terrain boxes and its safe zone in the `world` frame, so Foxglove and Rerun draw the
  match and not only axis triads;
- `/tf` — `foxglove.FrameTransforms`, one per policy step: the world pose of every link of both
  robots (`pred/trunk`, `prey/FL_calf`, ...), from the recorded qpos through MuJoCo's kinematics;
- `/match/step` — `pounce.MatchStep`, one per step: distance, both planar speeds, both rewards
  (a small message of our own, built from a descriptor at import: Foxglove's schemas have no
  plain scalar message, and every numeric field of it plots in both viewers);
- metadata `match`: checkpoint ids, seeds, sim version, outcome, episode length, and the
  lane's terrain layout as JSON (`terrain_layout`: live boxes and the safe zone).

Log times are wall-clock: the match's start (by default, the end of writing less its length)
plus sim time. Written to `<match>.mcap.tmp` and renamed when finished, so a stopped evaluator never leaves a
half-written file under the recording's name. No `rerun` import here: this runs in the evaluator.
"""

from __future__ import annotations

import json
import os
import pathlib
import time
from typing import Any

import mujoco
import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap_protobuf.writer import Writer

TF_TOPIC = "/tf"
SCENE_TOPIC = "/scene"
WORLD_FRAME = "world"
TERRAIN_RGBA = (0.62, 0.55, 0.45, 1.0)
SAFE_ZONE_RGBA = (0.2, 0.78, 0.31, 0.35)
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


def _set_pose(pose, pos, quat_wxyz) -> None:
    pose.position.x, pose.position.y, pose.position.z = map(float, pos)
    w, x, y, z = map(float, quat_wxyz)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = x, y, z, w


def _set_color(color, rgba) -> None:
    color.r, color.g, color.b, color.a = map(float, rgba)


def _add_geom(entity: SceneEntity, kind: int, size, pos, quat, rgba) -> bool:
    """One MuJoCo geom as Foxglove primitives in `entity`'s frame; False for a kind not drawn."""
    g = mujoco.mjtGeom
    if kind == g.mjGEOM_BOX:
        prims = [(entity.cubes.add(), pos, (2 * size[0], 2 * size[1], 2 * size[2]))]
    elif kind == g.mjGEOM_SPHERE:
        prims = [(entity.spheres.add(), pos, (2 * size[0],) * 3)]
    elif kind == g.mjGEOM_CYLINDER:
        prims = [(entity.cylinders.add(), pos, (2 * size[0], 2 * size[0], 2 * size[1]))]
    elif kind == g.mjGEOM_CAPSULE:  # a cylinder along the geom's z, capped by two spheres
        axis = np.zeros(3)
        mujoco.mju_rotVecQuat(axis, np.array([0.0, 0.0, size[1]]), np.asarray(quat, np.float64))
        prims = [(entity.cylinders.add(), pos, (2 * size[0], 2 * size[0], 2 * size[1])),
                 (entity.spheres.add(), np.asarray(pos) + axis, (2 * size[0],) * 3),
                 (entity.spheres.add(), np.asarray(pos) - axis, (2 * size[0],) * 3)]
    elif kind == g.mjGEOM_PLANE and size[0] > 0:  # a finite plane: a thin tile (the floor, a wall)
        prims = [(entity.cubes.add(), pos, (2 * size[0], 2 * size[1], 0.01))]
    else:
        return False
    for prim, p, extent in prims:
        _set_pose(prim.pose, p, quat)
        prim.size.x, prim.size.y, prim.size.z = map(float, extent)
        _set_color(prim.color, rgba)
    return True


def scene_update(model: mujoco.MjModel, layout_json_text: str | None, timestamp_ns: int) -> SceneUpdate:
    """The match's geometry: an entity per robot link (frame-locked to its /tf frame) and one
    `world` entity with the arena, the lane's terrain boxes (`layout_json`) and its safe zone."""
    update = SceneUpdate()
    entities: dict[str, SceneEntity] = {}

    def entity(frame: str) -> SceneEntity:
        if frame not in entities:
            e = update.entities.add()
            e.timestamp.FromNanoseconds(timestamp_ns)
            e.frame_id, e.id, e.frame_locked = frame, frame, True
            entities[frame] = e
        return entities[frame]

    robot = {b for b, _ in robot_bodies(model)}
    for gid in range(model.ngeom):
        body = int(model.geom_bodyid[gid])
        rgba = np.clip(model.geom_rgba[gid], 0, 1)
        if rgba[3] == 0 or (body != 0 and body not in robot):
            continue
        frame = WORLD_FRAME if body == 0 else model.body(body).name
        _add_geom(entity(frame), int(model.geom_type[gid]), model.geom_size[gid], model.geom_pos[gid],
                  model.geom_quat[gid], rgba)
    layout = json.loads(layout_json_text) if layout_json_text else {}
    world = entity(WORLD_FRAME)
    for box in layout.get("boxes", []):
        _add_geom(world, mujoco.mjtGeom.mjGEOM_BOX, box["half"], box["centre"], box["quat"], TERRAIN_RGBA)
    if "zone" in layout:
        x0, y0, x1, y1 = layout["zone"]
        _add_geom(world, mujoco.mjtGeom.mjGEOM_BOX, ((x1 - x0) / 2, (y1 - y0) / 2, 0.003),
                  ((x0 + x1) / 2, (y0 + y1) / 2, 0.003), (1.0, 0.0, 0.0, 0.0), SAFE_ZONE_RGBA)
    return update


def write_match(path: str | os.PathLike, model: mujoco.MjModel, qpos: np.ndarray, scalars: np.ndarray,
                dt_s: float, metadata: dict[str, Any], started_ns: int | None = None) -> pathlib.Path:
    """qpos [T, nq] and scalars [T, 5] (sim.rollout.RECORDED_SCALARS order) of one episode,
    logged at wall-clock times from `started_ns` (default: now less the episode's length)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    bodies = robot_bodies(model)
    xpos, xquat = link_poses(model, qpos)
    if started_ns is None:
        started_ns = time.time_ns() - int(round(len(qpos) * dt_s * 1e9))
    with open(tmp, "wb") as f:
        writer = Writer(f)
        writer.add_metadata("match", {k: str(v) for k, v in metadata.items()})
        scene = scene_update(model, metadata.get("terrain_layout"), started_ns)
        writer.write_message(SCENE_TOPIC, scene, log_time=started_ns, publish_time=started_ns)
        for t in range(len(qpos)):
            ns = started_ns + int(round(t * dt_s * 1e9))
            tf = FrameTransforms()
            for b, name in bodies:
                x = tf.transforms.add()
                x.timestamp.FromNanoseconds(ns)
                x.parent_frame_id, x.child_frame_id = WORLD_FRAME, name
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
    """-> {metadata, steps: [T] dicts, transforms: [T] {name: (xyz, xyzw)}, log_times: [T] ns,
    scene: the SceneUpdate} (tests, replay)."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out: dict[str, Any] = {"metadata": {}, "steps": [], "transforms": [], "log_times": [], "scene": None}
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
            elif channel.topic == SCENE_TOPIC:
                out["scene"] = decoded
            elif channel.topic == STEP_TOPIC:
                out["steps"].append({k: getattr(decoded, k) for k in STEP_FIELDS})
    return out
