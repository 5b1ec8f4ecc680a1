"""The Go2 model's facts (assets/go2/go2.xml) and the composed scene."""

import mujoco
import numpy as np
import pytest

from sim.scene import GO2_XML, LEGS, build_model

PUBLISHED_MASS_KG = {"trunk": 6.921, "hip": 0.678, "thigh": 1.152, "calf": 0.241}


@pytest.fixture(scope="module")
def go2():
    return mujoco.MjModel.from_xml_path(str(GO2_XML))


def test_total_mass_within_2_percent(go2):
    # 6.921 + 4 * (0.678 + 1.152 + 0.241) = 15.205 kg
    assert abs(go2.body_subtreemass[go2.body("trunk").id] - 15.205) / 15.205 < 0.02


def test_link_masses(go2):
    assert go2.body("trunk").mass[0] == pytest.approx(PUBLISHED_MASS_KG["trunk"], rel=0.02)
    for leg in LEGS:
        for link in ("hip", "thigh", "calf"):
            assert go2.body(f"{leg}_{link}").mass[0] == pytest.approx(PUBLISHED_MASS_KG[link], rel=0.02)


def test_link_geometry(go2):
    for leg in LEGS:
        sx = 1 if leg[0] == "F" else -1
        sy = 1 if leg[1] == "L" else -1
        np.testing.assert_allclose(go2.body(f"{leg}_hip").pos, [sx * 0.1934, sy * 0.0465, 0], atol=1e-6)
        np.testing.assert_allclose(go2.body(f"{leg}_thigh").pos, [0, sy * 0.0955, 0], atol=1e-6)
        np.testing.assert_allclose(go2.body(f"{leg}_calf").pos, [0, 0, -0.213], atol=1e-6)  # thigh length
        foot = go2.geom(f"{leg}_foot")
        np.testing.assert_allclose(foot.pos, [0, 0, -0.213], atol=1e-6)  # calf length
        assert foot.size[0] == pytest.approx(0.022)
        assert foot.type[0] == mujoco.mjtGeom.mjGEOM_SPHERE
    np.testing.assert_allclose(go2.geom("trunk").size, [0.1881, 0.04675, 0.057])


def test_only_primitive_geoms_and_a_material(go2):
    assert go2.nmesh == 0
    primitives = {mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_BOX,
                  mujoco.mjtGeom.mjGEOM_CYLINDER}
    assert set(go2.geom_type.tolist()) <= {int(p) for p in primitives}
    assert go2.nmat >= 1  # mjx.ray crashes on a model without a material


def test_twelve_pd_actuators_with_ranges_and_torque_limits(go2):
    assert go2.nu == 12
    assert go2.opt.timestep == pytest.approx(0.005)
    assert go2.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    for leg in LEGS:
        hip, thigh, knee = (go2.joint(f"{leg}_{j}_joint") for j in ("hip", "thigh", "calf"))
        np.testing.assert_allclose(hip.range, [-1.0472, 1.0472])
        np.testing.assert_allclose(thigh.range, [-1.5708, 3.4907] if leg[0] == "F" else [-0.5236, 4.5379])
        np.testing.assert_allclose(knee.range, [-2.7227, -0.8378])
        for j, limit in (("hip", 23.7), ("thigh", 23.7), ("calf", 45.43)):
            act = go2.actuator(f"{leg}_{j}")
            np.testing.assert_allclose(act.forcerange, [-limit, limit])
            assert act.gainprm[0] == pytest.approx(50.0)  # kp
            assert act.biasprm[1] == pytest.approx(-50.0) and act.biasprm[2] == pytest.approx(-0.5)  # -kp, -kd
        assert hip.armature[0] == pytest.approx(0.01)


def test_scene_has_two_prefixed_robots_and_collision_masks():
    model, ids = build_model()
    assert model.nu == 24 and model.nq == 38
    for role, prefix in (("predator", "pred/"), ("prey", "prey/")):
        r = ids.robot(role)
        assert model.body(r.trunk_body).name == prefix + "trunk"
        assert len(r.actuators) == 12
        assert all(model.actuator(a).name.startswith(prefix) for a in r.actuators)
    # Trunks collide with the floor, the walls and each other; feet with the floor only.
    pt, yt = ids.predator.trunk_geom, ids.prey.trunk_geom
    collide = lambda a, b: bool(  # noqa: E731
        (model.geom_contype[a] & model.geom_conaffinity[b]) | (model.geom_contype[b] & model.geom_conaffinity[a])
    )
    assert collide(pt, yt) and collide(pt, ids.floor_geom) and collide(pt, ids.wall_geoms[0])
    assert collide(ids.predator.foot_geoms[0], ids.floor_geom)
    assert not collide(ids.predator.foot_geoms[0], ids.wall_geoms[0])
    assert collide(ids.predator.calf_geoms[0], ids.wall_geoms[0])
    # No self-collision: no geom of a robot collides with another geom of the same robot.
    for r in (ids.predator, ids.prey):
        geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] in set(r.body_ids.tolist())]
        assert not any(collide(a, b) for a in geoms for b in geoms if a < b)
