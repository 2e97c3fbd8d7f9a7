"""The blow angle the line sets: a machine setting (the planner's model and the HIL plant both
read it; the plant adds its own mounting error on top)."""
from __future__ import annotations

from foundation.errors import ConfigError
from foundation.config import Config


def blow_angle_deg(cfg: Config, v0: float | None = None) -> float:
    """θ: the fixed `nozzles.angle_deg`, else eq. (4) θ = base + slope·(v0 − 1), 1 ≤ v0 < 2.8."""
    n = cfg.nozzles
    v0 = cfg.belt.speed_mps if v0 is None else v0
    if n.angle_deg is not None:
        theta = n.angle_deg
    else:
        if not 1.0 <= v0 < 2.8:
            raise ConfigError(f"belt.speed_mps: eq. (4) holds for 1 <= v0 < 2.8 m/s (got {v0}); "
                              "set nozzles.angle_deg")
        theta = n.angle_base_deg + n.angle_slope_deg_per_mps * (v0 - 1.0)
    if not 0.0 < theta < 90.0:
        raise ConfigError(f"nozzles.angle_deg: blow angle must be within (0, 90) deg (got {theta:.3f})")
    return float(theta)
