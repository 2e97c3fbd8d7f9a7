"""The paper's flexible sorting model (README "Planner"), in SI, on numpy arrays.

Forward: posture, mass, blow angle, entry height h0, pre-blow throw x0 (eqs. 5-8), the blown
flight x_q (eqs. 9-20) and the compensated distance x_r (eq. 28). Inverse (eqs. 26, 27): with
p = v0 + c·u, w = s·u - e (u the impulse per mass, c = cos θ, s = sin θ, e = √(2gh0) + g·t_q)
the landing condition  x_q = p·(w + √(w² + 2gH))/g  squares to a quadratic in u (or, for a
fixed force, in t_q); its positive root is the solution, so a batch is solved in closed form.
"""
from __future__ import annotations

import math

import numpy as np

from foundation.errors import ConfigError
from foundation.config import Config, validator
from host.blow_angle import blow_angle_deg  # re-exported: the line's angle, eq. (4)
from host.compensation import coefficients_at

G = 9.80665  # m/s²

FLAT, OBLATE, VERTICAL = 0, 1, 2
POSTURES = ("flat", "oblate", "vertical")


def posture(a: np.ndarray, b: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Table 1: posture code (FLAT/OBLATE/VERTICAL) and aspect n (a/b; h/b when vertical)."""
    q = np.minimum(a, b) / h
    code = np.where(q > 1.3, FLAT, np.where(q >= 0.6, OBLATE, VERTICAL))
    n = np.where(code == VERTICAL, h / b, a / b)
    return code, n


def mass(cfg: Config, a: np.ndarray, b: np.ndarray, h: np.ndarray) -> np.ndarray:
    """m = ρ·k_v·a·b·h (kg)."""
    return cfg.material.gangue_density * cfg.material.volume_factor * a * b * h


def port_force(cfg: Config) -> float:
    """Force of one open port, P·M_q (N)."""
    return cfg.nozzles.pressure_pa * math.pi * cfg.nozzles.bore_m ** 2 / 4.0


class Model:
    """The model at one belt speed and geometry; every method takes arrays of gangue."""

    def __init__(self, cfg: Config, v0: float | None = None):
        self.cfg = cfg
        self.v0 = cfg.belt.speed_mps if v0 is None else v0
        self.theta_deg = blow_angle_deg(cfg, self.v0)
        th = math.radians(self.theta_deg)
        self.c, self.s = math.cos(th), math.sin(th)
        geo = cfg.geometry
        lever = geo.nozzle_length_m / 2.0 + 0.150 * self.v0 - 0.080  # eq. (8)
        self.h0_base = geo.nozzle_axis_below_belt_m - lever * self.s  # h0 at h_g = 0, eq. (7)
        self.hp = geo.fall_height_m
        self.k1, self.k2, self.b1, self.x0_offset = coefficients_at(cfg.model, self.v0)  # eq. (28) at this speed
        self.port_force = port_force(cfg)

    # -- forward ---------------------------------------------------------------------------
    def h0(self, h: np.ndarray) -> np.ndarray:
        """Height fallen before entering the airflow, h0 = h_q + h_g/2 − l·sin θ (m)."""
        return self.h0_base + 0.5 * h

    def x0(self, h: np.ndarray) -> np.ndarray:
        """Pre-blow throw x0 = v0·√(2·h0/g) (eqs. 5, 6)."""
        return self.v0 * np.sqrt(2.0 * self.h0(h) / G)

    def x0_corrected(self, h: np.ndarray) -> np.ndarray:
        """The pre-blow throw as calibrated, k1·x0 + x0_offset_m: where the air should come on."""
        return self.k1 * self.x0(h) + self.x0_offset

    def xq(self, h: np.ndarray, m: np.ndarray, force: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Post-blow throw x_q (eqs. 9-20) for force F (N) acting for t (s)."""
        h0 = self.h0(h)
        u = force * t / m
        vp = self.v0 + u * self.c
        vq = -np.sqrt(2.0 * G * h0) + u * self.s - G * t
        fall = vq + np.sqrt(vq * vq + 2.0 * G * (self.hp - h0))
        return vp * fall / G

    def xr(self, h: np.ndarray, m: np.ndarray, force: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Compensated landing distance x_r = k1·x0 + x0_offset + k2·x_q + b1 (eq. 28)."""
        return self.x0_corrected(h) + self.k2 * self.xq(h, m, force, t) + self.b1

    def xr_unblown(self, h: np.ndarray) -> np.ndarray:
        """x_r with no blow (F·t = 0, t = 0)."""
        z = np.zeros_like(np.asarray(h, dtype=float))
        return self.xr(h, np.ones_like(z), z, z)

    # -- inverse ---------------------------------------------------------------------------
    def _xq_target(self, h: np.ndarray, target: float) -> np.ndarray:
        return (target - self.b1 - self.x0_corrected(h)) / self.k2

    def force_for(self, h: np.ndarray, m: np.ndarray, t: float, target: float) -> np.ndarray:
        """F* such that x_r = target with the blow lasting t (eq. 26); NaN where unreachable."""
        h0 = self.h0(h)
        X = self._xq_target(h, target)
        H = self.hp - h0
        e = np.sqrt(2.0 * G * h0) + G * t
        v0, c, s = self.v0, self.c, self.s
        # g X² − 2X·p·w − 2H·p² = 0 with p = v0 + c·u, w = s·u − e  →  A u² + B u + C = 0
        A = 2.0 * c * (X * s + H * c)
        B = 2.0 * X * (v0 * s - c * e) + 4.0 * H * v0 * c
        C = 2.0 * H * v0 * v0 - 2.0 * X * v0 * e - G * X * X
        u = _positive_root(A, B, C)
        return u * m / t

    def blow_time_for(self, h: np.ndarray, m: np.ndarray, force: np.ndarray, target: float) -> np.ndarray:
        """t_q such that x_r = target with force F (Fig. 14); NaN where no t reaches it."""
        h0 = self.h0(h)
        X = self._xq_target(h, target)
        H = self.hp - h0
        vn = np.sqrt(2.0 * G * h0)
        v0 = self.v0
        alpha = force * self.c / m
        beta = force * self.s / m - G
        # p = v0 + α t, w = β t − vn  →  A t² + B t + C = 0
        A = 2.0 * alpha * (X * beta + H * alpha)
        B = 2.0 * X * (v0 * beta - alpha * vn) + 4.0 * H * v0 * alpha
        C = 2.0 * H * v0 * v0 - 2.0 * X * v0 * vn - G * X * X
        return _positive_root(A, B, C)


def _positive_root(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Smallest positive root of A x² + B x + C = 0 (C < 0 when the target lies beyond the
    unblown throw), computed without cancellation; NaN where there is none."""
    A, B, C = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (A, B, C)))
    disc = B * B - 4.0 * A * C
    with np.errstate(invalid="ignore", divide="ignore"):
        sq = np.sqrt(disc)
        # the two roots, each in its cancellation-free form
        q = -0.5 * (B + np.copysign(sq, B))
        r1 = q / A
        r2 = C / q
        r1 = np.where(r1 > 0, r1, np.inf)
        r2 = np.where(r2 > 0, r2, np.inf)
        root = np.minimum(r1, r2)
    return np.where((disc >= 0) & np.isfinite(root), root, np.nan)


def optimum_angle_deg(v0: float, nozzle_x_m: float, nozzle_y_m: float) -> float:
    """Eqs. (1)-(3): the angle (above horizontal) of the shortest line from a nozzle at
    (x1 downstream of the discharge edge, y1 below the belt top) to the free-flight parabola
    y = g·x²/(2·v0²). ValueError unless the nozzle lies below that trajectory (x1 > 0)."""
    x1, y1 = nozzle_x_m, nozzle_y_m
    if not (x1 > 0 and y1 > G * x1 * x1 / (2.0 * v0 * v0)):
        raise ValueError(f"the nozzle at x = {x1} m, y = {y1} m is not below the free-flight "
                         f"trajectory at v0 = {v0} m/s: no blow angle within (0, 90) deg")
    # d/dt |(v0 t − x1, g t²/2 − y1)|² = 0  →  (g²/2) t³ + (v0² − g y1) t − v0 x1 = 0
    roots = np.roots([G * G / 2.0, 0.0, v0 * v0 - G * y1, -v0 * x1])
    ts = [r.real for r in roots if abs(r.imag) < 1e-9 and r.real > 0]
    if not ts:
        raise ValueError("no point of the trajectory faces the nozzle")
    t = min(ts, key=lambda t: (v0 * t - x1) ** 2 + (G * t * t / 2 - y1) ** 2)
    return math.degrees(math.atan2(2.0 * y1 - G * t * t, 2.0 * v0 * t - 2.0 * x1))  # eq. (3)


@validator
def check_geometry(cfg: Config) -> None:
    """Load-time checks: the angle is defined, h0 > 0 at h_g = 0, the piece falls below the
    nozzle, the target lies beyond the unblown throw, the grid holds the ports."""
    model = Model(cfg)
    if model.h0_base <= 0:
        raise ConfigError(
            f"geometry.nozzle_axis_below_belt_m: h0 = {model.h0_base:.4f} m <= 0 at h_g = 0 "
            f"(θ = {model.theta_deg:.1f}°): the nozzle axis is above the trajectory")
    h0_largest = float(model.h0(np.array(cfg.material.max_size_m)))
    if h0_largest >= model.hp:
        raise ConfigError("geometry.fall_height_m: must exceed h0 of the largest gangue "
                          f"({h0_largest:.4f} m)")
    unblown = float(model.xr_unblown(np.array(0.0)))
    if cfg.geometry.target_m <= unblown:
        raise ConfigError(f"geometry.target_m: {cfg.geometry.target_m} m is reached without a blow "
                          f"(unblown throw x_r = {unblown:.4f} m)")
    n = cfg.nozzles
    if n.grid_rows * n.grid_cols > 32:
        raise ConfigError("nozzles.grid_cols: grid_rows·grid_cols must be <= 32 (one DWORD port mask)")
    if n.max_ports > n.grid_rows * n.grid_cols:
        raise ConfigError(f"nozzles.max_ports: must be <= grid_rows·grid_cols = {n.grid_rows * n.grid_cols}")
    if not n.min_blow_s <= n.max_blow_s:
        raise ConfigError("nozzles.max_blow_s: must be >= nozzles.min_blow_s")
