"""An independent reference of README "Planner": scalar, straightforward, one gangue at a time, with
scipy's brentq for the inverse. It reads numbers from a Config but uses nothing of host.model
or host.planner. The tests check the planner against it; benchmarks/bench_plan.py uses it as
the straightforward baseline.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache

from scipy.optimize import brentq

G = 9.80665


class Unplannable(ValueError):
    """The gangue cannot be planned (its target is reached without a blow)."""


@dataclass
class RefLine:
    """The line parameters the planner uses, copied out of a Config."""

    v0: float
    theta_deg: float
    r: float
    hq: float
    hp: float
    target: float
    rho: float
    kv: float
    bore: float
    pressure: float
    max_ports: int
    t_min: float
    t_max: float
    t_default: float
    latency: float
    camera_to_discharge: float
    ppm: float
    k1: float
    k2: float
    b1: float
    rows: int
    cols: int
    close_latency: float = 0.0
    scan: float = 0.0
    x0_offset: float = 0.0

    @classmethod
    def from_config(cls, cfg) -> "RefLine":
        n, geo = cfg.nozzles, cfg.geometry
        v0 = cfg.belt.speed_mps
        if n.angle_deg is not None:
            theta = n.angle_deg
        else:
            if not (1.0 <= v0 < 2.8):
                raise ValueError("eq. (4) needs 1 <= v0 < 2.8")
            theta = n.angle_base_deg + n.angle_slope_deg_per_mps * (v0 - 1.0)
        k1, k2, b1, b0 = cfg.model.k1, cfg.model.k2, cfg.model.b1, cfg.model.x0_offset_m
        table = sorted((r["speed_mps"], r["k1"], r["k2"], r["b1"], r.get("x0_offset_m", 0.0))
                       for r in cfg.model.compensation)
        if table:  # linear in speed between the rows around v0, the end rows beyond them
            if v0 <= table[0][0]:
                k1, k2, b1, b0 = table[0][1:]
            elif v0 >= table[-1][0]:
                k1, k2, b1, b0 = table[-1][1:]
            else:
                lo, hi = next((r0, r1) for r0, r1 in zip(table, table[1:]) if r0[0] <= v0 <= r1[0])
                w = (v0 - lo[0]) / (hi[0] - lo[0])
                k1, k2, b1, b0 = (lo[i] + w * (hi[i] - lo[i]) for i in (1, 2, 3, 4))
        return cls(v0, theta, geo.nozzle_length_m, geo.nozzle_axis_below_belt_m, geo.fall_height_m,
                   geo.target_m, cfg.material.gangue_density, cfg.material.volume_factor, n.bore_m,
                   n.pressure_pa, n.max_ports, n.min_blow_s, n.max_blow_s, n.default_blow_s,
                   n.open_latency_s, geo.camera_to_discharge_m, cfg.encoder.pulses_per_m,
                   k1, k2, b1, n.grid_rows, n.grid_cols, n.close_latency_s, cfg.plc.scan_s, b0)

    # -- forward, one gangue ---------------------------------------------------------------
    @property
    def theta(self) -> float:
        return math.radians(self.theta_deg)

    def port_force(self) -> float:
        return self.pressure * math.pi * self.bore * self.bore / 4.0

    def h0(self, h: float) -> float:
        lever = self.r / 2.0 + 0.150 * self.v0 - 0.080
        return self.hq + h / 2.0 - lever * math.sin(self.theta)

    def x0(self, h: float) -> float:
        t0 = math.sqrt(2.0 * self.h0(h) / G)
        return self.v0 * t0

    def xq(self, h: float, m: float, force: float, t: float) -> float:
        h0 = self.h0(h)
        vp = self.v0 + force * t * math.cos(self.theta) / m
        vq = -math.sqrt(2.0 * G * h0) + (force * math.sin(self.theta) - m * G) * t / m
        fall_time = (vq + math.sqrt(vq * vq + 2.0 * G * (self.hp - h0))) / G
        return vp * fall_time

    def xr(self, h: float, m: float, force: float, t: float) -> float:
        return self.k1 * self.x0(h) + self.x0_offset + self.k2 * self.xq(h, m, force, t) + self.b1

    # -- the plan of one gangue ------------------------------------------------------------
    def plan(self, a: float, b: float, h: float, x_m: float, encoder: int, steps: int = 400) -> dict:
        """The plan of one gangue. The blow time is the first that reaches the target, looked for
        on `steps` brackets up to the longest blow (steps=1: one brentq over the whole range)."""
        q = min(a, b) / h
        if q > 1.3:
            post, n = "flat", a / b
        elif q >= 0.6:
            post, n = "oblate", a / b
        else:
            post, n = "vertical", h / b
        m = self.rho * self.kv * a * b * h
        if self.xr(h, m, 0.0, 0.0) >= self.target:
            raise Unplannable("target reached without a blow")

        def miss_f(force: float) -> float:
            return self.xr(h, m, force, self.t_default) - self.target

        hi = 1.0
        while miss_f(hi) < 0:
            hi *= 2.0
        f_star = brentq(miss_f, 0.0, hi, xtol=1e-13, rtol=1e-14, maxiter=500)
        d_exact = f_star / self.port_force()
        d = min(max(math.ceil(d_exact), 1), self.max_ports)
        force = d * self.port_force()

        def miss_t(t: float) -> float:
            return self.xr(h, m, force, t) - self.target

        # the first blow time that reaches the target, looked for up to the longest blow
        t_star = None
        prev = 0.0
        for k in range(1, steps + 1):
            t = self.t_max * k / steps
            if miss_t(t) >= 0:
                t_star = brentq(miss_t, prev, t, xtol=1e-15, rtol=1e-14, maxiter=500)
                break
            prev = t
        if t_star is None:
            blow, saturated = self.t_max, True
        else:
            saturated = t_star < self.t_min or t_star > self.t_max
            blow = min(max(t_star, self.t_min), self.t_max)
        i = round(n / (n + 1.0) * d)
        x0 = self.k1 * self.x0(h) + self.x0_offset  # the air comes on where the corrected pre-blow throw ends
        # the PLC opens at the first scan at or past the pulse: half a scan late on average
        lead = self.camera_to_discharge - x_m + x0 - self.v0 * (self.latency + self.scan / 2)
        # ... and closes at the first scan at or past the coil time: the air lasts blow + open − close
        coil = max(blow + self.latency - self.close_latency - self.scan / 2, 1e-6)
        pulse = encoder + round(lead * self.ppm)
        pulse = (pulse + 2 ** 31) % 2 ** 32 - 2 ** 31
        mask = port_mask(self.rows, self.cols, i, d - i)
        return {"posture": post, "mass_kg": m, "theta_deg": self.theta_deg, "x0_m": x0,
                "force_n": f_star, "ports_exact": d_exact, "ports": d, "ports_vertical": i,
                "ports_horizontal": d - i, "blow_s": coil,
                "predicted_x_m": self.xr(h, m, force, blow), "saturated": saturated,
                "fire_pulse": pulse, "port_mask": mask}


@lru_cache(maxsize=None)
def port_mask(rows: int, cols: int, vertical: int, horizontal: int) -> int:
    """The grid mapping documented in host.planner.port_order, written out again: bit =
    row·cols + col, row 0 the lowest. Vertical ports: the centre column bottom-up, then the
    columns right, left, next right, ... of it. Horizontal ports: the middle row from its centre
    outward (right, left, ...), then the rows above, below, ... of it, skipping bits already
    taken by vertical ports."""
    def centre_out(n: int) -> list[int]:
        c = (n - 1) // 2
        order = [c]
        for k in range(1, n):
            order += [x for x in (c + k, c - k) if 0 <= x < n]
        return order

    bits = []
    for col in centre_out(cols):
        for row in range(rows):
            bits.append(row * cols + col)
    taken = bits[:vertical]
    rest = [row * cols + col for row in centre_out(rows) for col in centre_out(cols)]
    rest = [bit for bit in rest if bit not in taken][:horizontal]
    return sum(1 << bit for bit in taken + rest)


def plan_line(line: RefLine, raw: str, lanes: int, max_size: float, steps: int = 1) -> str:
    """One JSON detection line → one JSON out line, the straightforward way."""
    try:
        obj = json.loads(raw)
    except ValueError as e:
        return json.dumps({"line": 0, "error": f"not valid JSON: {e}"})
    try:
        if not isinstance(obj, dict):
            raise ValueError("not a JSON object")
        lane = obj["lane"]
        if not isinstance(lane, int) or not 0 <= lane < lanes:
            raise ValueError("bad lane")
        if obj["class"] == "coal":
            return json.dumps({"id": obj["id"], "lane": lane, "class": "coal"})
        a, b, h, x = (float(obj[k]) for k in ("a_m", "b_m", "h_m", "x_m"))
        if not all(0 < v <= max_size for v in (a, b, h)) or not math.isfinite(x):
            raise ValueError("bad size")
        out = {"id": obj["id"], "lane": lane}
        out.update(line.plan(a, b, h, x, int(obj["encoder"]), steps))
        return json.dumps(out)
    except (ValueError, KeyError, TypeError) as e:
        return json.dumps({"id": obj.get("id") if isinstance(obj, dict) else None, "line": 0,
                           "error": str(e)})
