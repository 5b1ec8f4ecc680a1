"""The vision variants' settings as plain dataclasses (no JAX, no MuJoCo: profiles read them).
The code is in sim/lidar.py and sim/estimator.py."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class LidarConfig:
    beams: int = 10
    azimuths: int = 360
    min_elevation_rad: float = -0.2618  # -15 deg
    max_elevation_rad: float = 0.0524  # +3 deg
    range_m: float = 10.0
    sensor_offset_m: tuple[float, float, float] = (0.28, 0.0, 0.08)
    """Sensor position from the base in the yaw frame (the Go2's head LiDAR)."""

    @property
    def rays(self) -> int:
        return self.beams * self.azimuths


@dataclasses.dataclass(frozen=True)
class EstimatorConfig:
    point_hidden: tuple[int, ...] = (32, 64)
    token: int = 64
    tcn_channels: int = 64
    attention_heads: int = 4
    gru: int = 128
    latent: int = 32
    point_dtype: str = "float32"
    """Compute dtype of the PointNet's per-point layers ("float32" or "bfloat16"). Its
    [agents, 3600, 64] activations are the estimator's memory traffic; params stay float32."""
    point_kernel: str = "xla"
    """How the env's factored scan goes through the PointNet's per-point layers: "xla" (jnp ops)
    or "pallas", one fused kernel that keeps each point's activations on chip (sim/point_kernel.py;
    forward only, its gradient is the jnp path's). "pallas" needs two per-point layers, each a
    power of two wide, and float32.
    Same params, same function to float rounding. On an H100 at B = 4096 the full-vision env
    step runs at 0.79x privileged with it (RESULTS.md, issue 30), so the GPU full-vision recipe
    uses it; the default stays "xla", which every platform runs at speed."""

    def __post_init__(self):
        if self.point_dtype not in ("float32", "bfloat16"):
            raise ValueError(f"estimator point_dtype must be 'float32' or 'bfloat16', not {self.point_dtype!r}")
        if self.point_kernel not in ("xla", "pallas"):
            raise ValueError(f"estimator point_kernel must be 'xla' or 'pallas', not {self.point_kernel!r}")
        if self.point_kernel == "pallas" and (
                len(self.point_hidden) != 2 or self.point_dtype != "float32"
                or any(w < 16 or w & (w - 1) for w in self.point_hidden)):
            raise ValueError("estimator point_kernel = 'pallas' needs two point_hidden layers, each a power of "
                             f"two >= 16 (Triton's blocks), and point_dtype = 'float32', not {self.point_hidden} "
                             f"and {self.point_dtype!r}")

    @property
    def actor_extra(self) -> int:
        """What the estimator adds to the actor's input: the latent and the visibility."""
        return self.latent + 1
