"""Config keys of the HIL harness: [sim], [host], [feeder], [vision], [network], [valves],
[plant], [bins]. The planner never reads [plant], [valves] or [bins]: they are the truth."""
from __future__ import annotations


from foundation.errors import ConfigError
from foundation.config import Config, between, fraction, key, non_negative, one_of, positive, section, validator
from hil.fault_table import check_against, parse_faults

STRATEGIES = ("nir-fixed", "depth-fixed", "flexible")



def _below_one(v: float) -> str | None:
    return None if 0 <= v < 1 else "must be within [0, 1)"


@section("sim")
class Sim:
    """[sim]"""

    duration_s: float = key(60.0, "simulated time during which the feeder puts pieces on the belt (s); the run goes on until the last piece has landed", positive)
    seed: int = key(1, "seed of every random draw of the run (same seed, same run)", between(0, 2 ** 63 - 1))
    encoder_start: int = key(0, "encoder count at t = 0 (signed 32-bit; set near 2147483647 to exercise the wrap)", between(-2 ** 31, 2 ** 31 - 1))
    every_scan: bool = key(False, "call the function block at every scan instead of only at the scans where something can change (a brute-force reference for the fast mode)")
    scan_phase_s: float = key(0.0, "time of the PLC's first scan after t = 0 (s), within one scan", non_negative)
    faults: tuple = key((), "faults injected into the run: the top-level array of tables [[faults]], each with kind, at_s, for_s and its kind's keys (README, HIL, Faults)", parse=parse_faults, table="faults")


@section("host")
class HostSim:
    """[host]"""

    strategy: str = key("flexible", "blow strategy (rows of the paper's Table 5): nir-fixed (NIR only, fixed blow), depth-fixed (NIR + depth, fixed blow), flexible (NIR + depth + the flexible model)", one_of(*STRATEGIES))
    fixed_ports: int = key(4, "ports opened for every gangue by the fixed-blow strategies", positive)
    fixed_blow_s: float = key(0.012, "blow time of every gangue in the fixed-blow strategies (s)", positive)
    assumed_height_m: float = key(0.05, "height the nir-fixed strategy assumes for every gangue (NIR gives no height) (m)", positive)
    stall_at_s: float = key(0.0, "the host hangs at this time (s): no plans, no heartbeat (with host.stall_s > 0)", non_negative)
    stall_s: float = key(0.0, "how long the host hangs (s); 0: never", non_negative)
    compute_s: float = key(0.0005, "host time from a frame's detections in to its plans handed to the transport (s)", non_negative)


@section("feeder")
class Feeder:
    """[feeder]"""

    rate_per_lane_hz: float = key(2.0, "mean pieces per second per lane at the camera line", positive)
    gangue_fraction: float = key(0.3, "share of gangue among the pieces", fraction)
    size_min_m: float = key(0.05, "smallest piece (largest side of its box) after the screen (m)", positive)
    size_max_m: float = key(0.20, "largest piece (largest side of its box) after the screen (m)", positive)
    size_median_m: float = key(0.09, "median piece size (log-normal, cut to [size_min_m, size_max_m]) (m)", positive)
    size_log_sigma: float = key(0.35, "spread of ln(size) before the cut", non_negative)
    flat_fraction: float = key(0.5, "share of pieces lying flat (min(a,b)/h > 1.3)", fraction)
    oblate_fraction: float = key(0.35, "share of oblate pieces (0.6 <= min(a,b)/h <= 1.3); the rest stand vertical", fraction)
    min_gap_m: float = key(0.05, "least clear gap along the belt between neighbouring pieces of a lane (m)", non_negative)
    lateral_sigma_m: float = key(0.01, "spread of a piece's centre across its lane around the lane's centre line (m)", non_negative)
    burst_every_s: float = key(0.0, "a burst of feed starts this often (s); 0: no bursts", non_negative)
    burst_s: float = key(1.0, "length of one burst (s)", positive)
    burst_factor: float = key(3.0, "feed rate during a burst / the mean rate", positive)


@section("vision")
class Vision:
    """[vision]"""

    frame_s: float = key(0.02, "camera frame period: a piece is captured in the first frame after its centre crosses the view line (s)", positive)
    latency_s: float = key(0.03, "processing latency from a frame's capture to its detections at the host (s)", non_negative)
    latency_jitter_s: float = key(0.005, "the processing latency varies uniformly within ± this (s)", non_negative)
    nir_error_rate: float = key(0.003, "probability that the NIR camera calls a piece the other class", fraction)
    size_sigma: float = key(0.03, "depth-camera measurement noise of a, b and h, relative (1 sigma)", non_negative)
    nir_size_sigma: float = key(0.05, "NIR-camera noise of its 2-D box sides a and b, relative (1 sigma)", non_negative)
    position_sigma_m: float = key(0.002, "depth camera: noise of the centre position x_m along the belt (m, 1 sigma)", non_negative)
    nir_position_sigma_m: float = key(0.015, "NIR camera: noise of its 2-D box centre along the belt (m, 1 sigma; coarser pixels, no 3-D centroid)", non_negative)
    nir_lateral_sigma_m: float = key(0.004, "NIR camera: noise of its box centre across the belt (m, 1 sigma)", non_negative)
    depth_frames: bool = key(True, "the depth strategies run the real fusion path: depth frames rendered from the pieces, NIR lines, host.fusion's Fuser; false: the depth camera's measurement is emulated directly")
    depth_noise_m: float = key(0.001, "noise of a rendered depth pixel (m, 1 sigma)", non_negative)
    depth_latency_s: float = key(0.03, "processing latency from a depth frame's capture to the host (s; jitter vision.latency_jitter_s)", non_negative)


@section("network")
class Network:
    """[network]"""

    latency_s: float = key(0.0005, "one-way latency host → PLC of one write request (s)", non_negative)
    jitter_s: float = key(0.0002, "the latency varies uniformly within ± this (s)", non_negative)
    loss: float = key(0.0, "probability that a request's segment is lost and resent after network.retransmit_s (TCP keeps the order)", _below_one)
    retransmit_s: float = key(0.2, "delay of a resend after a loss (TCP retransmission timeout) (s)", positive)
    max_request_bytes: int = key(445, "largest write request (an S7 PDU of 480 bytes carries 445; Modbus 123 registers 246)", between(32, 65535))


@section("valves")
class Valves:
    """[valves]"""

    open_latency_s: float = key(0.004, "real valve: coil on → air on at the nozzle (s); the planner assumes nozzles.open_latency_s", non_negative)
    close_latency_s: float = key(0.003, "real valve: coil off → air off (s)", non_negative)
    jitter_s: float = key(0.0001, "each opening and closing latency varies uniformly within ± this (s)", non_negative)
    supply_pressure_pa: float | None = key(None, "real supply pressure at the valves (Pa); unset: nozzles.pressure_pa", positive)
    pressure_droop: float = key(0.10, "relative drop of the supply pressure with every port of a lane open (linear in the open ports)", _below_one)


@section("plant")
class Plant:
    """[plant]"""

    drag_coefficient: float = key(1.05, "drag coefficient of a piece in flight (air drag ½·ρ_air·C_d·A·v²)", non_negative)
    air_density: float = key(1.2, "air density (kg/m³)", positive)
    jet_efficiency: float = key(0.75, "share of a nozzle's thrust P·M_q that reaches a piece standing fully in its jet at the nozzle face", fraction)
    jet_decay_m: float = key(0.12, "distance from the nozzle face at which the jet's force halves (m)", positive)
    jet_half_angle_deg: float = key(12.0, "half-angle of a jet's spreading cone (deg)", non_negative)
    jet_standoff_m: float = key(0.08, "distance along the jet from the nozzle face to the aim point of the array (m)", non_negative)
    row_pitch_m: float = key(0.022, "spacing of the nozzle rows, across the jet axis (m)", positive)
    col_pitch_m: float = key(0.025, "spacing of the nozzle columns across the lane; column (grid_cols-1)//2, the first the planner fills, sits on the lane's centre line (m)", positive)
    array_offset_m: float = key(0.015, "the rows' centre sits this far above the aim point, across the jet (m)")
    nozzle_x_m: float = key(0.3463, "the real mounting: the nozzle array's aim point (on its jet axis, jet_standoff_m from the nozzle face), horizontal distance downstream of the discharge edge (m); the default is where the paper rig's geometry puts it at 1.4 m/s (a 50 mm piece's centre crossing the blow level); the planner's geometry keys are only its estimate")
    nozzle_z_m: float = key(-0.2750, "the real mounting: height of the aim point from the belt's top surface, negative below (m)")
    angle_error_deg: float = key(0.0, "the real jet angle minus the angle the line sets (eq. (4) or nozzles.angle_deg) (deg)")
    spin_sigma: float = key(0.4, "a push off a piece's centre spins it: relative spread (1 sigma) of the force at full eccentricity", non_negative)
    valve_rise_s: float = key(0.0015, "the jet's force rises linearly over this time from the moment the air is on at the nozzle (s)", non_negative)
    valve_fall_s: float = key(0.002, "the jet's force falls linearly over this time, ending when the air is off (within valves.close_latency_s: coil off → air off) (s)", non_negative)
    belt_speed_factor: float = key(1.0, "real belt speed / belt.speed_mps (drive and roller wear)", positive)
    belt_ripple: float = key(0.005, "amplitude of the belt's speed ripple, relative", _below_one)
    belt_ripple_hz: float = key(1.7, "frequency of the belt's speed ripple (Hz)", positive)
    edge_speed_factor: float = key(0.985, "a piece leaves the discharge edge at this share of the belt speed (slip over the drum)", positive)
    edge_speed_sigma: float = key(0.01, "piece-to-piece spread of edge_speed_factor (1 sigma)", non_negative)
    gangue_density: float = key(1850.0, "mean true density of gangue (kg/m³)", positive)
    coal_density: float = key(1350.0, "mean true density of coal (kg/m³)", positive)
    density_sigma: float = key(0.06, "piece-to-piece spread of the density, relative (1 sigma)", non_negative)
    volume_factor: float = key(0.52, "mean true volume / box volume of a piece", fraction)
    volume_factor_sigma: float = key(0.06, "piece-to-piece spread of the volume factor, relative (1 sigma)", non_negative)
    dt_s: float = key(0.0002, "step of the flight integration (s)", positive)
    model: str = key("native", "what flies the pieces: native (numpy, all pieces at once) or fmu (each piece's flight stepped through an FMI 2.0 co-simulation FMU, plant.fmu_path)", one_of("native", "fmu"))
    fmu_path: str | None = key(None, "with plant.model = fmu: the FMU (.fmu file or unzipped folder) with inputs Fx, Fz (N), parameters mass, drag_factor, g, x0, z0, vx0, vz0 (max_step optional), outputs x, z, vx, vz; unset: the bundled hil/fmu (PieceFlight), built on first use")


@section("bins")
class Bins:
    """[bins]"""

    gangue_min_m: float = key(0.70, "gangue bin starts this far from the discharge edge (landing distance, m)", positive)
    gangue_max_m: float = key(2.5, "the gangue chute's far wall, from the discharge edge (m); a piece flying further is an overshoot", positive)
    hit_min_dv_mps: float = key(0.25, "a piece counts as hit by the jet when the jet changed its speed by at least this (m/s)", positive)


@validator
def check_hil(cfg: Config) -> None:
    """Cross-key checks of the scenario keys."""
    f, b = cfg.feeder, cfg.bins
    if not f.size_min_m < f.size_max_m:
        raise ConfigError(f"feeder.size_max_m: must exceed feeder.size_min_m ({f.size_min_m} m) (got {f.size_max_m})")
    if f.size_max_m > cfg.material.max_size_m:
        raise ConfigError(f"feeder.size_max_m: must be <= material.max_size_m ({cfg.material.max_size_m} m) (got {f.size_max_m})")
    if f.flat_fraction + f.oblate_fraction > 1:
        raise ConfigError("feeder.oblate_fraction: feeder.flat_fraction + feeder.oblate_fraction must be <= 1 "
                          f"(got {f.flat_fraction} + {f.oblate_fraction})")
    if not b.gangue_min_m < b.gangue_max_m:
        raise ConfigError(f"bins.gangue_max_m: must exceed bins.gangue_min_m ({b.gangue_min_m} m) (got {b.gangue_max_m})")
    check_against(cfg.sim.faults, cfg.belt.lanes, cfg.nozzles.grid_rows * cfg.nozzles.grid_cols)
    if cfg.sim.scan_phase_s >= cfg.plc.scan_s:
        raise ConfigError(f"sim.scan_phase_s: must be below plc.scan_s ({cfg.plc.scan_s} s) (got {cfg.sim.scan_phase_s})")
    if cfg.plant.valve_fall_s > cfg.valves.close_latency_s:
        raise ConfigError(f"plant.valve_fall_s: the jet's fall ends when the air is off and must lie within the close "
                          f"(valves.close_latency_s = {cfg.valves.close_latency_s} s) (got {cfg.plant.valve_fall_s})")
    if cfg.host.fixed_ports > cfg.nozzles.max_ports:
        raise ConfigError(f"host.fixed_ports: must be <= nozzles.max_ports ({cfg.nozzles.max_ports}) (got {cfg.host.fixed_ports})")
