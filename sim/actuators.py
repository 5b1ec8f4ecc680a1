"""The Go2's joint drives: PD position control computed each physics substep (Appendix A).

`ActuatorConfig` (sim/game_config.py, `[env.actuators]`) gives the gains, the torque limits and
the optional DC motor torque-speed line; unset values come from assets/go2/go2.xml. The scene's
actuators are plain torque motors (sim/scene.py), so this module is the whole drive model. With
the defaults it is exactly what MuJoCo's position servos computed (kp (q* - q) - kd qdot, clipped
to the force range, evaluated at the start of every substep).

MuJoCo 4 has a `dcmotor` actuator, but MJX 3.17 does not run it; the torque-speed clip here is
IsaacLab's `DCMotor._clip_effort`, the model behind the paper's Go2.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from sim.game_config import ActuatorConfig
from sim.scene import DEFAULT_JOINT_POS, NUM_JOINTS, mjcf_joint_drives


class JointDrive:
    """One robot's 12 joint drives (identical for both robots), built once per env."""

    def __init__(self, cfg: ActuatorConfig, joint_low, joint_high):
        mjcf = mjcf_joint_drives()
        self.cfg = cfg
        self.kp = jnp.asarray(np.full(NUM_JOINTS, cfg.kp, np.float32) if cfg.kp is not None else mjcf.kp)
        self.kd = jnp.asarray(np.full(NUM_JOINTS, cfg.kd, np.float32) if cfg.kd is not None else mjcf.kd)
        limit = mjcf.torque_limit if cfg.torque_limit_nm is None else np.tile(
            np.asarray(cfg.torque_limit_nm, np.float32), NUM_JOINTS // 3)
        self.torque_limit = jnp.asarray(limit)
        self.saturation = jnp.asarray(
            limit if cfg.saturation_torque_nm is None else np.full(NUM_JOINTS, cfg.saturation_torque_nm, np.float32))
        self.joint_low = jnp.asarray(joint_low)
        self.joint_high = jnp.asarray(joint_high)

    def clip_action(self, action):
        return jnp.clip(action, -self.cfg.action_clip, self.cfg.action_clip)

    def target(self, action):
        """Joint position targets [12] of a clipped action [12], inside the joint ranges."""
        return jnp.clip(DEFAULT_JOINT_POS + self.cfg.action_scale_rad * action, self.joint_low, self.joint_high)

    def torque(self, target, joint_pos, joint_vel):
        """The torque [12] each joint's drive applies at this state."""
        tau = self.kp * (target - joint_pos) - self.kd * joint_vel
        high, low = self.torque_limit, -self.torque_limit
        if self.cfg.velocity_limit_rad_s is not None:
            w = joint_vel / self.cfg.velocity_limit_rad_s
            high = jnp.clip(self.saturation * (1.0 - w), 0.0, self.torque_limit)
            low = jnp.clip(self.saturation * (-1.0 - w), -self.torque_limit, 0.0)
        return jnp.clip(tau, low, high)
