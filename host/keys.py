"""Sections of the line (README, Configuration): belt, encoder, geometry, nozzles, material and
the model's coefficients. The planner reads them; the HIL's plant keeps its own truth."""
from __future__ import annotations

from foundation.config import key, non_negative, positive, section
from host.compensation import parse_table


@section("belt")
class Belt:
    """[belt]"""

    speed_mps: float = key(1.4, "belt speed v0 (m/s)", positive)
    lanes: int = key(4, "number of lanes the feeder splits the flow into", positive)
    lane_width_m: float = key(0.30, "width of one lane across the belt (m); lane k spans [k·w, (k+1)·w) from the belt's left edge", positive)


@section("encoder")
class Encoder:
    """[encoder]"""

    pulses_per_m: float = key(10000.0, "belt encoder counts per metre of belt travel", positive)


@section("geometry")
class Geometry:
    """[geometry]"""

    camera_to_discharge_m: float = key(1.5, "belt travel from the camera's view line to the discharge edge (m)", positive)
    nozzle_axis_below_belt_m: float = key(0.40, "h_q: vertical distance from the belt's top surface down to the nozzle axis (m)", positive)
    nozzle_length_m: float = key(0.10, "r: length of the nozzle (m), enters the lever of eq. (8)", non_negative)
    fall_height_m: float = key(1.0, "h_p: total fall height from the belt's top to the landing level (m)", positive)
    target_m: float = key(0.85, "target horizontal distance x_r of a blown gangue from the discharge edge (m)", positive)
    nozzle_x_m: float = key(0.1008, "nozzle position downstream of the discharge edge, for eqs. (1)-(3) (m); the default reproduces Table 2's theoretical row")
    nozzle_y_m: float = key(0.2437, "nozzle position below the belt's top, for eqs. (1)-(3) (m)")


@section("nozzles")
class Nozzles:
    """[nozzles]"""

    angle_deg: float | None = key(None, "fixed blow angle θ above horizontal (deg); unset: eq. (4) from the belt speed")
    angle_base_deg: float = key(30.0, "eq. (4): θ at 1 m/s (deg)")
    angle_slope_deg_per_mps: float = key(35.0, "eq. (4): change of θ per m/s of belt speed (deg/(m/s))")
    bore_m: float = key(0.005, "nozzle bore diameter (m); bore area M_q = π·bore²/4", positive)
    pressure_pa: float = key(6.0e5, "supply pressure P (Pa, gauge)", positive)
    grid_rows: int = key(4, "rows (vertical direction) of one lane's nozzle grid", positive)
    grid_cols: int = key(6, "columns (across the belt) of one lane's nozzle grid", positive)
    max_ports: int = key(24, "most ports opened for one gangue (≤ grid_rows·grid_cols ≤ 32)", positive)
    min_blow_s: float = key(0.005, "shortest blow the valves can make (s)", positive)
    max_blow_s: float = key(0.100, "longest blow allowed (s)", positive)
    default_blow_s: float = key(0.020, "t_q used to solve the force F* (eq. 26) (s)", positive)
    open_latency_s: float = key(0.004, "valve opening latency (coil on → air on) the planner compensates in the fire pulse, to which it adds half of plc.scan_s (the PLC opens at the first scan at or past the pulse) (s)", non_negative)
    close_latency_s: float = key(0.003, "valve closing latency (coil off → air off) the planner compensates: it holds the coil for t_q + open_latency_s − close_latency_s − plc.scan_s/2, since the PLC closes at the first scan at or past that time (s)", non_negative)


@section("material")
class Material:
    """[material]"""

    gangue_density: float = key(1800.0, "ρ: gangue density (kg/m³)", positive)
    volume_factor: float = key(0.524, "k_v: volume / bounding-box volume (0.524 = ellipsoid)", positive)
    max_size_m: float = key(0.30, "largest plausible box side a, b or h (m); larger is a bad detection", positive)


@section("model")
class ModelCoefficients:
    """[model]"""

    k1: float = key(0.85, "eq. (28): coefficient of x0", positive)
    k2: float = key(0.764, "eq. (28): coefficient of x_q", positive)
    b1: float = key(0.00487, "eq. (28): constant (m)")
    x0_offset_m: float = key(0.0, "beyond the paper: the pre-blow throw's correction is k1·x0 + x0_offset_m (m), in eq. (28) and in the fire pulse; `flexsort calibrate` fits it with k1 by least squares from trials at one speed (the paper's eq. (29), k1 = mean of the ratios, leaves it 0: --pooled)")
    compensation: tuple[dict[str, float], ...] = key((), "eq. (28)'s k1, k2, b1 per belt speed: an array of tables [[model.compensation]] with speed_mps, k1, k2, b1 and optionally x0_offset_m (what `flexsort calibrate --write` writes from trials at several speeds), interpolated linearly in speed and held at the end rows; with rows it overrides model.k1, k2, b1, x0_offset_m", parse=parse_table)



import host.model  # noqa: E402,F401  (registers the geometry validator beside the keys it checks)
