"""Synthetic truth for the vision: depth frames and NIR detections of known pieces.

Each piece is an ellipsoid lying in its posture on the belt: axes `a_m` (along the belt
before yaw), `b_m` (across) and `h_m` (vertical), turned by `yaw_rad` about the vertical.
Its box as the planner sees it is the axis-aligned box in belt coordinates (`box_a_m`,
`box_b_m`, `h_m`). Positions are belt-fixed: `x0_m` is the centre's x (downstream of the
NIR view line) when the encoder reads 0, so at count E the centre is at x0 + E/pulses_per_m.

Used by the tests (known truth), the benchmark and the HIL's vision emulation:

    cam = DepthRenderer(cfg, noise_m=0.001, seed=1)
    frame = cam.render(pieces, encoder)          # raw layout and units of the camera
    nir = nir_detection(piece, cfg, rng)          # one NIR JSON object
    scene = make_scene(cfg, n=500, touching=0.5)  # pieces + NIR lines + frame encoders
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterator, Protocol, Sequence

import numpy as np

from foundation.config import Config
from host.fusion.camera import DepthCamera
from host.fusion.keys import view_camera

if TYPE_CHECKING:
    from host.fusion.fuser import Fuser

POSTURES = ("flat", "oblate", "vertical")


@dataclass(frozen=True)
class TruthPiece:
    """A piece on the belt as it really is."""

    id: str
    cls: str  # "gangue" | "coal"
    x0_m: float  # centre along the belt when the encoder reads 0 (m, downstream of the NIR line)
    y_m: float  # centre across the belt from its left edge (m)
    a_m: float  # ellipsoid axis along the belt before yaw (m)
    b_m: float  # ellipsoid axis across the belt before yaw (m)
    h_m: float  # height (m)
    yaw_rad: float = 0.0

    @property
    def box_a_m(self) -> float:
        """Side of the axis-aligned box along the belt (m)."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return 2 * math.hypot(self.a_m / 2 * c, self.b_m / 2 * s)

    @property
    def box_b_m(self) -> float:
        """Side of the axis-aligned box across the belt (m)."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return 2 * math.hypot(self.a_m / 2 * s, self.b_m / 2 * c)

    def x_at(self, encoder: int, pulses_per_m: float) -> float:
        return self.x0_m + encoder / pulses_per_m

    def lane(self, lane_width_m: float, lanes: int) -> int:
        return min(max(int(self.y_m // lane_width_m), 0), lanes - 1)


class Renderer(Protocol):
    """A depth camera's renderer (height map or pinhole): `cam` is the view the host measures."""

    cam: DepthCamera

    def render(self, pieces: Sequence[TruthPiece], encoder: int, reuse: bool = False) -> np.ndarray: ...


NOISE_BANK_FRAMES = 4  # frames' worth of pixel noise drawn once; each frame takes a window of it


class DepthRenderer:
    """Renders height maps of TruthPieces as the configured depth camera delivers them.

    A frame is the bare belt (the belt plane in the camera's counts, with Gaussian pixel
    noise of `noise_m`, 1 sigma, on every pixel) with the pieces drawn over it in their own
    windows. The noise comes from a bank of `NOISE_BANK_FRAMES` frames' worth of independent
    draws made once: each frame takes a window of it at a random offset (a window of an
    i.i.d. sequence is i.i.d.; drawing 300 000 fresh normals a frame would cost more than
    segmenting it). Where the belt plane reads one count everywhere, the noisy bare belt is
    kept as delivered (dtype, rounding) in a bank of its own: a frame starts as a copy."""

    def __init__(self, cfg: Config, noise_m: float = 0.001, dropout: float = 0.0, seed: int = 0,
                 dtype: type = np.float32) -> None:
        self.cam = DepthCamera.from_config(cfg)
        self.noise_m = noise_m
        self.dropout = dropout  # share of pixels returned as NaN (float) or 0 (integer)
        self.rng = np.random.default_rng(seed)
        self.dtype: np.dtype[Any] = np.dtype(dtype)
        cam = self.cam
        self._xf = cam.row_x().astype(np.float32)
        self._yf = cam.col_y().astype(np.float32)
        self._plane = cam.plane_m()
        unit = np.float32(cam.unit_m)
        plane = np.broadcast_to(np.float32(self._plane), (cam.rows, cam.cols))
        self._plane_counts = np.ascontiguousarray(plane / unit, dtype=np.float32)  # bare belt, counts
        self._level = float(self._plane_counts.flat[0]) if np.ptp(self._plane_counts) == 0 else None
        self._bank: np.ndarray | None = None  # noise (+ the level, when there is one), counts
        self._bare_bank: np.ndarray | None = None  # level + noise as delivered
        self._bare: np.ndarray | None = None  # the noise-free bare belt as delivered
        self._drawn: list[tuple[np.ndarray, np.ndarray]] = []  # (window, what it held) drawn in place

    # -- drawing ------------------------------------------------------------------------
    def _surfaces(self, pieces: Sequence[TruthPiece], encoder: int, scale: float
                  ) -> Iterator[tuple[tuple[slice, slice], np.ndarray]]:
        """Each piece's window (canonical pixels) and its upper surface there, `scale` × metres
        above the belt (float32, NaN off the piece: np.fmax ignores it; a fresh array)."""
        cam = self.cam
        ppm, pa, pc = cam.pulses_per_m, cam.pixel_along_m, cam.pixel_across_m
        x_lo, y_lo = cam.upstream_edge_m, cam.across_origin_m
        with np.errstate(invalid="ignore"):  # sqrt of a negative: NaN, off the piece
            for p in pieces:
                xc, yc = p.x_at(encoder, ppm), p.y_m
                ha, hb = p.box_a_m / 2, p.box_b_m / 2
                i0 = max(int(math.floor((xc - ha - x_lo) / pa)), 0)
                i1 = min(int(math.ceil((xc + ha - x_lo) / pa)) + 1, cam.rows)
                j0 = max(int(math.floor((yc - hb - y_lo) / pc)), 0)
                j1 = min(int(math.ceil((yc + hb - y_lo) / pc)) + 1, cam.cols)
                if i0 >= i1 or j0 >= j1:
                    continue
                dx = self._xf[i0:i1] - np.float32(xc)
                dy = self._yf[j0:j1] - np.float32(yc)
                # 1 − r², r the pixel centre's distance in the ellipse's axes over its
                # semi-axes: 1 − (A dx² + B dx dy + C dy²)
                c, s = math.cos(p.yaw_rad), math.sin(p.yaw_rad)
                ia, ib = 4 / (p.a_m * p.a_m), 4 / (p.b_m * p.b_m)
                qa, qb, qc = c * c * ia + s * s * ib, 2 * c * s * (ia - ib), s * s * ia + c * c * ib
                q = np.add.outer(1 - np.float32(qa) * dx * dx, np.float32(-qc) * dy * dy)
                q -= np.multiply.outer(np.float32(qb) * dx, dy)
                np.sqrt(q, out=q)
                half = np.float32(p.h_m / 2 * scale)
                q *= half
                q += half  # the ellipsoid's top: h/2 (1 + sqrt(1 − r²))
                yield (slice(i0, i1), slice(j0, j1)), q

    def heights(self, pieces: Sequence[TruthPiece], encoder: int) -> np.ndarray:
        """Noise-free heights above the belt (m), canonical layout (rows along, row 0 upstream)."""
        z = np.zeros((self.cam.rows, self.cam.cols), dtype=np.float32)
        for win, top in self._surfaces(pieces, encoder, 1.0):
            np.fmax(z[win], top, out=z[win])
        return z

    def _as_delivered(self, counts: np.ndarray, out: np.ndarray) -> None:
        """Counts (float32, overwritten) into `out` in the camera's dtype (integers rounded and
        clipped; NaN, in an integer type, to its minimum)."""
        if self.dtype.kind == "f":
            out[...] = counts
        else:
            info = np.iinfo(self.dtype)
            np.rint(counts, out=counts)
            np.fmax(counts, info.min, out=counts)
            np.fmin(counts, info.max, out=counts)
            out[...] = counts

    def _noise(self) -> tuple[np.ndarray, np.ndarray | None]:
        """This frame's window of the noise bank (counts, canonical layout; the level added when
        the belt has one) and the same window of the bare-belt bank (None without a level)."""
        cam = self.cam
        n = cam.rows * cam.cols
        if self._bank is None:
            self._bank = self.rng.standard_normal(NOISE_BANK_FRAMES * n, dtype=np.float32)
            self._bank *= np.float32(self.noise_m / cam.unit_m)
            if self._level is not None:
                self._bank += np.float32(self._level)
                self._bare_bank = np.empty(len(self._bank), dtype=self.dtype)  # (drawn into: not the bank)
                self._as_delivered(self._bank.copy(), self._bare_bank)
        o = int(self.rng.integers(0, len(self._bank) - n + 1))
        bare = None if self._bare_bank is None else self._bare_bank[o:o + n].reshape(cam.rows, cam.cols)
        return self._bank[o:o + n].reshape(cam.rows, cam.cols), bare

    def render(self, pieces: Sequence[TruthPiece], encoder: int, reuse: bool = False) -> np.ndarray:
        """One raw frame at `encoder`: heights + belt plane + noise, in the camera's units, dtype, layout.

        The bare belt everywhere, then over each piece's window the higher of what is there and
        the piece's reading (rounding is monotone: the highest surface wins, as in heights()).
        `reuse`: the frame is valid only until the next render (for a consumer that keeps no
        frame, e.g. the Fuser): the pieces are drawn straight into the bare-belt bank, whose
        windows are put back at the next render, instead of into a copy of the whole frame."""
        cam = self.cam
        for view, saved in reversed(self._drawn):  # put back what the last frame drew in place
            view[...] = saved
        self._drawn = []
        noise, bare = self._noise() if self.noise_m > 0 else (None, None)
        if noise is None:
            if self._bare is None:
                self._bare = np.empty((cam.rows, cam.cols), dtype=self.dtype)
                self._as_delivered(self._plane_counts.copy(), self._bare)
            bare = self._bare
        in_place = reuse and bare is not None and self.dropout == 0
        out: np.ndarray
        if bare is not None:
            out = bare if in_place else bare.copy()
        else:
            assert noise is not None, "without noise the bare-belt bank is used"
            out = np.empty((cam.rows, cam.cols), dtype=self.dtype)
            self._as_delivered(self._plane_counts + noise, out)
        floats = self.dtype.kind == "f"
        for win, counts in self._surfaces(pieces, encoder, 1.0 / cam.unit_m):
            if noise is None or self._level is None:
                counts += self._plane_counts[win]
            if noise is not None:
                counts += noise[win]
            if in_place:
                self._drawn.append((out[win], out[win].copy()))
            if floats:  # (NaN off the piece: fmax keeps what is there)
                np.fmax(out[win], counts, out=out[win], casting="unsafe")
            else:
                reading = np.empty(counts.shape, dtype=self.dtype)
                self._as_delivered(counts, reading)
                np.maximum(out[win], reading, out=out[win])
        if self.dropout > 0:
            holes = self.rng.random(out.shape) < self.dropout
            out[holes] = np.nan if self.dtype.kind == "f" else 0
        return np.ascontiguousarray(cam.raw(out))


def nir_detection(piece: TruthPiece, cfg: Config, rng: np.random.Generator | None = None,
                  pos_sigma_m: float = 0.0, size_sigma: float = 0.0, class_error: float = 0.0,
                  capture_x_m: float | None = None) -> dict:
    """The NIR camera's detection of `piece`: captured when its centre is at `capture_x_m`
    (default: its upstream edge has just crossed the NIR line, x = box_a/2), with Gaussian
    position noise (m), relative size noise and a chance of the wrong class."""
    rng = rng if rng is not None else np.random.default_rng()
    ppm = cfg.encoder.pulses_per_m
    x_cap = piece.box_a_m / 2 if capture_x_m is None else capture_x_m
    encoder = int(round((x_cap - piece.x0_m) * ppm))
    x = piece.x_at(encoder, ppm)
    cls = piece.cls
    if class_error > 0 and rng.random() < class_error:
        cls = "coal" if cls == "gangue" else "gangue"
    noise = rng.standard_normal(4) if (pos_sigma_m > 0 or size_sigma > 0) else np.zeros(4)
    lanes, width = cfg.belt.lanes, cfg.belt.lane_width_m
    return {
        "id": piece.id, "encoder": encoder, "class": cls,
        "x_m": round(x + pos_sigma_m * noise[0], 6),
        "y_m": round(piece.y_m + pos_sigma_m * noise[1], 6),
        "a_m": round(piece.box_a_m * max(0.2, 1 + size_sigma * noise[2]), 6),
        "b_m": round(piece.box_b_m * max(0.2, 1 + size_sigma * noise[3]), 6),
        "lane": piece.lane(width, lanes),
    }


def random_piece(rng: np.random.Generator, ident: str, cls: str, sizes: tuple[float, float] = (0.05, 0.20),
                 posture: str | None = None, yaw: bool = True, min_h_m: float = 0.015) -> TruthPiece:
    """A piece with a, b uniform in `sizes`, a posture (Table 1) and its height; position 0."""
    a, b = rng.uniform(*sizes, size=2)
    posture = posture or POSTURES[int(rng.integers(3))]
    m = min(a, b)
    if posture == "flat":
        h = m / rng.uniform(1.4, 3.0)
    elif posture == "oblate":
        h = m / rng.uniform(0.65, 1.25)
    else:
        h = m / rng.uniform(0.35, 0.55)
    h = float(np.clip(h, min_h_m, 0.28))
    yaw_rad = float(rng.uniform(-math.pi / 2, math.pi / 2)) if yaw else 0.0
    return TruthPiece(ident, cls, 0.0, 0.0, float(a), float(b), h, yaw_rad)


def _ellipse_points(p: TruthPiece, x: float, y: float, n: int = 48) -> np.ndarray:
    t = np.linspace(0, 2 * math.pi, n, endpoint=False)
    u, v = p.a_m / 2 * np.cos(t), p.b_m / 2 * np.sin(t)
    c, s = math.cos(p.yaw_rad), math.sin(p.yaw_rad)
    return np.stack([x + u * c - v * s, y + u * s + v * c], axis=1)


def _inside(p: TruthPiece, x: float, y: float, pts: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Which points lie inside p's silhouette (centred at x, y) grown by `margin` (m)."""
    c, s = math.cos(p.yaw_rad), math.sin(p.yaw_rad)
    dx, dy = pts[:, 0] - x, pts[:, 1] - y
    u = (dx * c + dy * s) / (p.a_m / 2 + margin)
    v = (-dx * s + dy * c) / (p.b_m / 2 + margin)
    return u * u + v * v < 1.0


def _overlaps(p: TruthPiece, x: float, y: float, q: TruthPiece, qx: float, qy: float, margin: float = 0.0) -> bool:
    return bool(_inside(p, x, y, _ellipse_points(q, qx, qy), margin).any()
                or _inside(q, qx, qy, _ellipse_points(p, x, y), margin).any())


def touching_offset(p: TruthPiece, q: TruthPiece, angle: float, overlap_m: float = 0.0) -> tuple[float, float]:
    """Centre offset (dx, dy) of q from p along `angle` at which their silhouettes touch,
    pushed `overlap_m` closer so that they meet on the pixel grid."""
    ux, uy = math.cos(angle), math.sin(angle)
    lo, hi = 0.0, (max(p.a_m, p.b_m) + max(q.a_m, q.b_m))
    for _ in range(30):
        mid = (lo + hi) / 2
        if _overlaps(p, 0.0, 0.0, q, mid * ux, mid * uy):
            lo = mid
        else:
            hi = mid
    d = hi - overlap_m
    return d * ux, d * uy


@dataclass
class Scene:
    """A stream of known pieces at a belt speed, with its NIR lines and frame encoders."""

    pieces: list[TruthPiece]
    nir: list[dict]  # sorted by encoder
    frame_encoders: list[int]
    cfg: Config
    touching_ids: set[str] = field(default_factory=set)

    def truth(self) -> dict[str, TruthPiece]:
        return {p.id: p for p in self.pieces}

    def events(self, renderer: "Renderer") -> Iterator[tuple[str, object, int]]:
        """("nir", obj, encoder) and ("frame", array, encoder) in encoder order (frames rendered lazily)."""
        ppm = self.cfg.encoder.pulses_per_m
        cam = renderer.cam
        i = 0
        # pieces sorted by when they reach the depth view, for cheap culling
        order = sorted(self.pieces, key=lambda p: -p.x0_m)
        lo = 0
        for e in self.frame_encoders:
            while i < len(self.nir) and self.nir[i]["encoder"] <= e:
                yield "nir", self.nir[i], self.nir[i]["encoder"]
                i += 1
            x_lo, x_hi = cam.upstream_edge_m - 0.2, cam.upstream_edge_m + cam.length_m + 0.2
            while lo < len(order) and order[lo].x_at(e, ppm) > x_hi:
                lo += 1
            visible = []
            for p in order[lo:]:
                x = p.x_at(e, ppm)
                if x < x_lo:
                    break
                visible.append(p)
            yield "frame", renderer.render(visible, e), e
        for obj in self.nir[i:]:
            yield "nir", obj, obj["encoder"]


def make_scene(cfg: Config, n: int = 200, touching: float = 0.5, gangue_fraction: float = 0.5,
               fps: float | None = None, seed: int = 0, sizes: tuple[float, float] = (0.05, 0.20),
               pos_sigma_m: float = 0.002, size_sigma: float = 0.03, yaw: bool = True,
               spacing_m: float = 0.12, encoder0: int = 0) -> Scene:
    """`n` pieces fed along the lanes at belt.speed_mps; a share `touching` of them in touching
    clusters of 2–3. Frames at `fps` (default: abutting frames, one view length apart)."""
    rng = np.random.default_rng(seed)
    ppm, v = cfg.encoder.pulses_per_m, cfg.belt.speed_mps
    lanes, width = cfg.belt.lanes, cfg.belt.lane_width_m
    cam = view_camera(cfg)
    placed: list[tuple[TruthPiece, float, float]] = []  # piece, s (belt-fixed, later = larger), y
    touching_ids: set[str] = set()
    front = [0.0] * lanes  # per lane: the s beyond which the next cluster starts
    count = 0
    while count < n:
        lane = int(rng.integers(lanes))
        size = 1 if rng.random() >= touching else int(rng.integers(2, 4))
        size = min(size, n - count)
        cls_list = ["gangue" if rng.random() < gangue_fraction else "coal" for _ in range(size)]
        members = [random_piece(rng, f"p{count + k}", cls_list[k], sizes, yaw=yaw) for k in range(size)]
        for attempt in range(50):
            base_s = front[lane] + spacing_m * rng.uniform(0.3, 1.5) + members[0].box_a_m / 2
            y0 = (lane + 0.5) * width + rng.uniform(-0.2, 0.2) * width
            cluster = [(members[0], base_s, y0)]
            for q in members[1:]:
                for _ in range(20):
                    anchor, s_a, y_a = cluster[int(rng.integers(len(cluster)))]
                    ang = rng.uniform(0, 2 * math.pi)
                    dx, dy = touching_offset(anchor, q, ang, overlap_m=rng.uniform(0.0, 0.001))
                    cand = (q, s_a - dx, y_a + dy)  # x grows downstream, s upstream
                    if not any(_overlaps(q, -cand[1], cand[2], o, -so, yo, 0.0005)
                               for o, so, yo in cluster if o is not anchor):
                        cluster.append(cand)
                        break
            ok = len(cluster) == size and all(
                cam.across_origin_m + 0.004 < y - pc.box_b_m / 2 and y + pc.box_b_m / 2 < cam.across_origin_m
                + cam.cols * cam.pixel_across_m - 0.004 for pc, _, y in cluster)
            ok = ok and not any(_overlaps(pc, -s, y, o, -so, yo, 0.006)
                                for pc, s, y in cluster for o, so, yo in placed[-6 * lanes:])
            if ok:
                break
        else:
            continue
        for pc, s, y in cluster:
            placed.append((pc, s, y))
            if size > 1:
                touching_ids.add(pc.id)
            for ln in range(lanes):
                if abs((ln + 0.5) * width - y) < width:
                    front[ln] = max(front[ln], s + pc.box_a_m / 2)
        count += size
    pieces = [TruthPiece(p.id, p.cls, -s, y, p.a_m, p.b_m, p.h_m, p.yaw_rad) for p, s, y in placed]
    pieces = [TruthPiece(p.id, p.cls, p.x0_m - encoder0 / ppm, p.y_m, p.a_m, p.b_m, p.h_m, p.yaw_rad)
              for p in pieces]
    nir = sorted((nir_detection(p, cfg, rng, pos_sigma_m, size_sigma) for p in pieces), key=lambda o: o["encoder"])
    # frames: from before the first piece reaches the view until the last has left it
    step = cam.length_m if fps is None else v / fps
    x_first = max(p.x0_m + p.box_a_m / 2 for p in pieces)
    x_last = min(p.x0_m - p.box_a_m / 2 for p in pieces)
    e_start = (cam.upstream_edge_m - x_first - 0.05) * ppm
    e_stop = (cam.upstream_edge_m + cam.length_m - x_last + 0.05) * ppm
    encs = [int(round(e)) for e in np.arange(e_start, e_stop + step * ppm, step * ppm)]
    return Scene(pieces, nir, encs, cfg, touching_ids)


def run_scene(scene: Scene, fuser: "Fuser", renderer: "Renderer",
              skip: Callable[[str, int], bool] | None = None) -> list[dict]:
    """Feed a scene's NIR lines and frames to `fuser` in encoder order; all fused records.
    `skip(kind, encoder)` may drop events (a dead or flaky camera)."""
    out: list[dict] = []
    for kind, obj, enc in scene.events(renderer):
        if skip is not None and skip(kind, enc):
            continue
        out += fuser.feed_nir(obj) if kind == "nir" else fuser.feed_frame(obj, enc)
    return out + fuser.flush()


@dataclass
class Score:
    """Fused records against the truth of a scene."""

    gangue: int  # gangue in the scene
    associated: int  # gangue whose fused record carries its own depth measurement
    rel_errors: np.ndarray  # (n, 3): |a, b, h relative error| of the associated gangue
    missing: list[str]  # gangue ids with no fused record
    wrong: list[str]  # gangue ids fused with another piece's depth (or none)

    @property
    def association(self) -> float:
        return self.associated / self.gangue if self.gangue else 1.0

    def p95(self) -> np.ndarray:
        return np.percentile(self.rel_errors, 95, axis=0) if len(self.rel_errors) else np.zeros(3)


def score(scene: Scene, records: list[dict], tol_m: float = 0.01) -> Score:
    """Association: a gangue's record is right when its depth centre lies within `tol_m` of the
    piece's true centre (at the record's encoder) — i.e. it was fused with its own depth piece."""
    ppm = scene.cfg.encoder.pulses_per_m
    by_id = {r["id"]: r for r in records}
    gangue = [p for p in scene.pieces if p.cls == "gangue"]
    errs, missing, wrong = [], [], []
    for p in gangue:
        r = by_id.get(p.id)
        if r is None:
            missing.append(p.id)
            continue
        ok = r["depth"] and abs(r["x_m"] - p.x_at(r["encoder"], ppm)) < tol_m and abs(r["y_m"] - p.y_m) < tol_m
        if not ok:
            wrong.append(p.id)
            continue
        errs.append((abs(r["a_m"] / p.box_a_m - 1), abs(r["b_m"] / p.box_b_m - 1), abs(r["h_m"] / p.h_m - 1)))
    return Score(len(gangue), len(errs), np.array(errs).reshape(-1, 3), missing, wrong)


def pack_pieces(cfg: Config, n: int, x_range: tuple[float, float], touching: float = 0.3,
                seed: int = 0, sizes: tuple[float, float] = (0.05, 0.20), gangue_fraction: float = 0.5,
                gap_m: float = 0.006, id_prefix: str = "p") -> list[TruthPiece]:
    """`n` pieces scattered over the belt between x_range (at encoder 0) and across the depth
    view, none overlapping; a share `touching` of them placed touching an earlier one."""
    rng = np.random.default_rng(seed)
    cam = view_camera(cfg)
    y_lo = cam.across_origin_m + 0.005
    y_hi = cam.across_origin_m + cam.cols * cam.pixel_across_m - 0.005
    placed: list[TruthPiece] = []
    tries = 0
    while len(placed) < n and tries < 200 * n:
        tries += 1
        cls = "gangue" if rng.random() < gangue_fraction else "coal"
        q = random_piece(rng, f"{id_prefix}{len(placed)}", cls, sizes)
        if placed and rng.random() < touching:
            anchor = placed[int(rng.integers(len(placed)))]
            dx, dy = touching_offset(anchor, q, rng.uniform(0, 2 * math.pi), overlap_m=rng.uniform(0.0, 0.001))
            x, y = anchor.x0_m + dx, anchor.y_m + dy
            others = [o for o in placed if o is not anchor]
            margin = 0.0005
        else:
            x, y = rng.uniform(*x_range), rng.uniform(y_lo, y_hi)
            others, margin = placed, gap_m
        if not (x_range[0] <= x <= x_range[1] and y_lo + q.box_b_m / 2 < y < y_hi - q.box_b_m / 2):
            continue
        if any(abs(o.x0_m - x) < 0.25 and abs(o.y_m - y) < 0.25 and _overlaps(q, x, y, o, o.x0_m, o.y_m, margin)
               for o in others):
            continue
        placed.append(TruthPiece(q.id, cls, x, y, q.a_m, q.b_m, q.h_m, q.yaw_rad))
    return placed


def save_frame(path: str | Path, frame: np.ndarray) -> None:
    """Write a frame as .npy, or as a 16-bit PNG (uint16 counts) for a .png path."""
    path = Path(path)
    if path.suffix.lower() == ".png":
        from PIL import Image

        if frame.dtype != np.uint16:
            raise ValueError(f"a PNG frame must be uint16 counts (got {frame.dtype})")
        Image.fromarray(frame).save(path)
    else:
        np.save(path, frame)
