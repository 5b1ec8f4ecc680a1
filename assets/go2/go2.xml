<!--
  Unitree Go2, written for pounce from published Go2 facts. Primitive collision geoms only
  (no meshes), so MJX stays on its fast sphere / capsule / box / plane collision paths.

  Facts and their sources:
    - Masses (kg): base 6.921, hip 0.678, thigh 1.152, calf 0.241 (total 15.205). Inertial frames
      (CoM position, principal axes, principal moments) as published in Unitree's go2_description
      URDF (github.com/unitreerobotics/unitree_ros, robots/go2_description) and reproduced in
      MuJoCo Menagerie's unitree_go2 (BSD-3-Clause).
    - Trunk collision box half-sizes 0.1881 x 0.04675 x 0.057 m (URDF base collision box
      0.3762 x 0.0935 x 0.114 m).
    - Hip (abduction) joints at (+-0.1934, +-0.0465, 0) in the trunk frame; thigh frame offset
      +-0.0955 m in y from the hip; thigh and calf lengths 0.213 m; foot sphere radius 0.022 m
      (URDF and Menagerie).
    - Joint ranges (rad): abduction +-1.0472; front hip -1.5708..3.4907; rear hip -0.5236..4.5379;
      knee -2.7227..-0.8378 (URDF limits).
    - Torque limits: +-23.7 Nm abduction and hip, +-45.43 Nm knee (URDF effort limits; the knee has
      the 1.92x gear stage).
    - Standing pose: joints (0, 0.9, -1.8) per leg, trunk at ~0.27-0.28 m (Menagerie "home" key).

  PD gains: kp = 50 Nm/rad, kd = 0.5 Nms/rad (Menagerie's MJX Go2). Why not IsaacLab's kp 25:
  standing needs ~7 Nm at each knee; at kp 25 that is a 0.28 rad tracking error (a visibly
  crouched robot and a trunk well below 0.27 m), at kp 50 it is 0.14 rad. kd 0.5 with the
  0.01 kg m^2 armature keeps kd*dt/I << 2 at the 5 ms step (explicit Euler is stable), and
  omega*dt = sqrt(50/0.013)*0.005 = 0.31 for the stiffest (calf) joint.

  Solver: 200 Hz (timestep 5 ms), pyramidal cone, 4 CG/Newton iterations and 8 line-search
  iterations: the MJX-friendly settings that ran 1.6e5 env-steps/s on an H100.

  Collision bits (contype / conaffinity) are set by the scene (sim/scene.py), not here: every
  geom in this file starts with contype = conaffinity = 0 so nothing collides by accident.
-->
<mujoco model="go2">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.005" iterations="4" ls_iterations="8" cone="pyramidal" impratio="100">
    <flag eulerdamp="disable"/>
  </option>

  <default>
    <default class="go2">
      <geom contype="0" conaffinity="0" condim="1" friction="0.6" material="go2_body"/>
      <joint axis="0 1 0" armature="0.01" damping="0"/>
      <position kp="50" kv="0.5" forcerange="-23.7 23.7"/>
      <default class="abduction">
        <joint axis="1 0 0" range="-1.0472 1.0472"/>
        <position ctrlrange="-1.0472 1.0472"/>
      </default>
      <default class="front_hip">
        <joint range="-1.5708 3.4907"/>
        <position ctrlrange="-1.5708 3.4907"/>
      </default>
      <default class="rear_hip">
        <joint range="-0.5236 4.5379"/>
        <position ctrlrange="-0.5236 4.5379"/>
      </default>
      <default class="knee">
        <joint range="-2.7227 -0.8378"/>
        <position ctrlrange="-2.7227 -0.8378" forcerange="-45.43 45.43"/>
      </default>
      <default class="trunk_collision">
        <geom type="box" size="0.1881 0.04675 0.057"/>
      </default>
      <default class="hip_visual">
        <geom type="cylinder" size="0.046 0.02" material="go2_joint"/>
      </default>
      <default class="thigh_visual">
        <geom type="capsule" size="0.02" fromto="0 0 0 0 0 -0.213"/>
      </default>
      <default class="calf_collision">
        <geom type="capsule" size="0.013" fromto="0 0 0 0 0 -0.19"/>
      </default>
      <default class="foot_collision">
        <geom type="sphere" size="0.022" pos="0 0 -0.213" condim="3" friction="0.8 0.02 0.01"
              material="go2_foot"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="go2_body" rgba="0.2 0.2 0.22 1"/>
    <material name="go2_joint" rgba="0.67 0.69 0.77 1"/>
    <material name="go2_foot" rgba="0.05 0.05 0.05 1"/>
  </asset>

  <worldbody>
    <body name="trunk" pos="0 0 0.29" childclass="go2">
      <freejoint name="root"/>
      <inertial pos="0.021112 0 -0.005366" quat="-0.000543471 0.713435 -0.00173769 0.700719"
                mass="6.921" diaginertia="0.107027 0.0980771 0.0244531"/>
      <geom name="trunk" class="trunk_collision"/>
      <site name="imu" pos="-0.02557 0 0.04232"/>

      <body name="FL_hip" pos="0.1934 0.0465 0">
        <inertial pos="-0.0054 0.00194 -0.000105" quat="0.497014 0.499245 0.505462 0.498237"
                  mass="0.678" diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="FL_hip_joint" class="abduction"/>
        <geom class="hip_visual" pos="0 0.08 0" quat="1 1 0 0"/>
        <body name="FL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" quat="0.829533 0.0847635 -0.0200632 0.551623"
                    mass="1.152" diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="FL_thigh_joint" class="front_hip"/>
          <geom class="thigh_visual"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 -0.000622121 -0.141417" quat="0.710672 0.00154099 -0.00450087 0.703508"
                      mass="0.241" diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="FL_calf_joint" class="knee"/>
            <geom name="FL_calf" class="calf_collision"/>
            <geom name="FL_foot" class="foot_collision"/>
          </body>
        </body>
      </body>

      <body name="FR_hip" pos="0.1934 -0.0465 0">
        <inertial pos="-0.0054 -0.00194 -0.000105" quat="0.498237 0.505462 0.499245 0.497014"
                  mass="0.678" diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="FR_hip_joint" class="abduction"/>
        <geom class="hip_visual" pos="0 -0.08 0" quat="1 1 0 0"/>
        <body name="FR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" quat="0.551623 -0.0200632 0.0847635 0.829533"
                    mass="1.152" diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="FR_thigh_joint" class="front_hip"/>
          <geom class="thigh_visual"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 0.000622121 -0.141417" quat="0.703508 -0.00450087 0.00154099 0.710672"
                      mass="0.241" diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="FR_calf_joint" class="knee"/>
            <geom name="FR_calf" class="calf_collision"/>
            <geom name="FR_foot" class="foot_collision"/>
          </body>
        </body>
      </body>

      <body name="RL_hip" pos="-0.1934 0.0465 0">
        <inertial pos="0.0054 0.00194 -0.000105" quat="0.505462 0.498237 0.497014 0.499245"
                  mass="0.678" diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="RL_hip_joint" class="abduction"/>
        <geom class="hip_visual" pos="0 0.08 0" quat="1 1 0 0"/>
        <body name="RL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" quat="0.829533 0.0847635 -0.0200632 0.551623"
                    mass="1.152" diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="RL_thigh_joint" class="rear_hip"/>
          <geom class="thigh_visual"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 -0.000622121 -0.141417" quat="0.710672 0.00154099 -0.00450087 0.703508"
                      mass="0.241" diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="RL_calf_joint" class="knee"/>
            <geom name="RL_calf" class="calf_collision"/>
            <geom name="RL_foot" class="foot_collision"/>
          </body>
        </body>
      </body>

      <body name="RR_hip" pos="-0.1934 -0.0465 0">
        <inertial pos="0.0054 -0.00194 -0.000105" quat="0.499245 0.497014 0.498237 0.505462"
                  mass="0.678" diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="RR_hip_joint" class="abduction"/>
        <geom class="hip_visual" pos="0 -0.08 0" quat="1 1 0 0"/>
        <body name="RR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" quat="0.551623 -0.0200632 0.0847635 0.829533"
                    mass="1.152" diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="RR_thigh_joint" class="rear_hip"/>
          <geom class="thigh_visual"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 0.000622121 -0.141417" quat="0.703508 -0.00450087 0.00154099 0.710672"
                      mass="0.241" diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="RR_calf_joint" class="knee"/>
            <geom name="RR_calf" class="calf_collision"/>
            <geom name="RR_foot" class="foot_collision"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="FL_hip" joint="FL_hip_joint" class="abduction"/>
    <position name="FL_thigh" joint="FL_thigh_joint" class="front_hip"/>
    <position name="FL_calf" joint="FL_calf_joint" class="knee"/>
    <position name="FR_hip" joint="FR_hip_joint" class="abduction"/>
    <position name="FR_thigh" joint="FR_thigh_joint" class="front_hip"/>
    <position name="FR_calf" joint="FR_calf_joint" class="knee"/>
    <position name="RL_hip" joint="RL_hip_joint" class="abduction"/>
    <position name="RL_thigh" joint="RL_thigh_joint" class="rear_hip"/>
    <position name="RL_calf" joint="RL_calf_joint" class="knee"/>
    <position name="RR_hip" joint="RR_hip_joint" class="abduction"/>
    <position name="RR_thigh" joint="RR_thigh_joint" class="rear_hip"/>
    <position name="RR_calf" joint="RR_calf_joint" class="knee"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0 0.29 1 0 0 0  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8"
         ctrl="0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8"/>
  </keyframe>
</mujoco>
