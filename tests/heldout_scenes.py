"""Held-out depth scenes, made independently of the rig's renderer (`hil.scene_render`), and
their score through `flexsort fuse` alone.

Shapes: true ellipsoids resting on the belt, flat-bottomed domes, rounded boxes,
superellipsoids and bumpy rocks (lobed outline, bumps on top); postures flat, oblate and
vertical; yawed. About half the pieces are in touching clusters of 2-3: pieces of like
height (a valley between them) or a low slab against a tall piece (a step). The belt is
one fine height field (0.75 mm) of all pieces; a height-map camera samples it at its pixel
centres, a pinhole camera casts each pixel's ray into it (march, then bisection), so the
far side of a tall piece and the belt behind it are hidden as they are for a real camera.
Frames: 30 frames/s, abutting, 20 frames/s at 1.4 m/s; written as .npy files with
`enc<COUNT>` names, 16-bit PNGs with index.csv, or a record stream; encoder counts may wrap.

    .venv/bin/python -m tests.heldout_scenes [--pieces 200] [--camera height-map|pinhole] [--mode 30fps|abutting|20fps]
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CELL = 0.00075  # the height field's cell (m)
SPEED = 1.4
PPM = 10000.0
BELT_W = 1.2
HEIGHT_MAP = {"depth_camera": {}}
PINHOLE = {"depth_camera": {"model": "pinhole", "offset_m": 0.9, "across_origin_m": 0.6, "height_m": 1.0,
                            "fx_px": 400.0, "fy_px": 400.0, "pixel_along_m": 0.0025, "pixel_across_m": 0.0025}}
SHAPES = ("ellipsoid", "dome", "rounded-box", "superellipsoid", "rock")


@dataclass
class Piece:
    id: str
    cls: str
    shape: str
    u_m: float  # semi-axis along the piece's own axis (before yaw)
    v_m: float
    h_m: float
    yaw: float
    x0: float = 0.0  # centre's x when the encoder reads 0 (m)
    y: float = 0.0
    lobes: tuple = ()
    bumps: tuple = ()
    touching: str = ""  # "", "valley" or "step"
    box: tuple = (0.0, 0.0, 0.0, 0.0)  # true silhouette box x_lo, x_hi, y_lo, y_hi (belt-fixed, at encoder 0)

    def local(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = x - self.x0, y - self.y
        return (dx * c + dy * s) / self.u_m, (-dx * s + dy * c) / self.v_m

    def radius(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Normalised outline radius (< 1 inside the silhouette)."""
        if self.shape in ("rounded-box", "superellipsoid"):
            p = 8.0 if self.shape == "rounded-box" else 3.0
            r = (np.abs(u) ** p + np.abs(v) ** p) ** (1 / p)
        else:
            r = np.hypot(u, v)
        if self.lobes:
            th = np.arctan2(v, u)
            r = r / (1 + sum(a * np.cos(k * th + ph) for k, a, ph in self.lobes))
        return r

    def top(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height of the piece's upper surface (0 off the piece)."""
        u, v = self.local(x, y)
        r = self.radius(u, v)
        inside = r < 1
        q = np.clip(1 - r * r, 0, 1)
        h = self.h_m
        if self.shape == "ellipsoid":
            z = h / 2 * (1 + np.sqrt(q))
        elif self.shape == "dome":
            z = h * np.sqrt(q)
        elif self.shape == "rounded-box":
            edge = min(0.3, 0.25 * h / max(min(self.u_m, self.v_m), 1e-3))  # rounding, as a share of the radius
            d = np.clip((r - (1 - edge)) / edge, 0, 1)
            z = h * (0.7 + 0.3 * np.sqrt(1 - d * d))
        elif self.shape == "superellipsoid":
            z = h * np.clip(1 - r ** 3, 0, 1) ** (1 / 3)
        else:  # rock: an ellipsoid with bumps
            z = h / 2 * (1 + np.sqrt(q))
            for bx, by, bs, ba in self.bumps:
                z = z + ba * h * np.exp(-((u - bx) ** 2 + (v - by) ** 2) / (2 * bs * bs))
            z = np.minimum(z, h)
        return np.where(inside, z, 0.0)


def random_piece(rng: np.random.Generator, ident: str, posture: str | None = None, shape: str | None = None,
                 sizes: tuple[float, float] = (0.05, 0.20)) -> Piece:
    a, b = rng.uniform(*sizes, size=2)
    posture = posture or ("flat", "oblate", "vertical")[int(rng.integers(3))]
    m = min(a, b)
    h = m / {"flat": rng.uniform(1.4, 3.0), "oblate": rng.uniform(0.65, 1.25), "vertical": rng.uniform(0.35, 0.55)}[posture]
    h = float(np.clip(h, 0.015, 0.25))
    shape = shape or SHAPES[int(rng.integers(len(SHAPES)))]
    p = Piece(ident, "gangue" if rng.random() < 0.5 else "coal", shape, a / 2, b / 2, h, float(rng.uniform(-math.pi, math.pi)))
    if shape == "rock":
        p.lobes = tuple((k, float(rng.uniform(0, 0.07)), float(rng.uniform(0, 2 * math.pi))) for k in (2, 3, 5))
        p.bumps = tuple((float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.5, 0.5)), float(rng.uniform(0.15, 0.3)),
                         float(rng.uniform(-0.06, 0.06))) for _ in range(3))
    return p


def outline(p: Piece, n: int = 360) -> np.ndarray:
    """(n, 2) belt points on the piece's silhouette outline (radius() is 1-homogeneous in u, v)."""
    th = np.linspace(0, 2 * math.pi, n, endpoint=False)
    u, v = np.cos(th), np.sin(th)
    r = p.radius(u, v)
    u, v = u / r * p.u_m, v / r * p.v_m
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    return np.stack([p.x0 + u * c - v * s, p.y + u * s + v * c], axis=1)


def silhouette(p: Piece) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x grid, y grid, inside) of the piece on the fine cells of its bounding square."""
    reach = 1.2 * max(p.u_m, p.v_m)
    xs = p.x0 + np.arange(-reach, reach, CELL)
    ys = p.y + np.arange(-reach, reach, CELL)
    u, v = p.local(xs[:, None], ys[None, :])
    return xs, ys, p.radius(u, v) < 1


def true_box(p: Piece) -> tuple[float, float, float, float]:
    o = outline(p, 1440)
    return float(o[:, 0].min()), float(o[:, 0].max()), float(o[:, 1].min()), float(o[:, 1].max())


def _inside(p: Piece, pts: np.ndarray, margin: float) -> np.ndarray:
    u, v = p.local(pts[:, 0], pts[:, 1])
    return p.radius(u, v) < 1 + margin / max(min(p.u_m, p.v_m), 1e-3)


def overlaps(p: Piece, q: Piece, margin: float = 0.0) -> bool:
    if abs(p.x0 - q.x0) > 1.3 * (max(p.u_m, p.v_m) + max(q.u_m, q.v_m)) + margin or \
            abs(p.y - q.y) > 1.3 * (max(p.u_m, p.v_m) + max(q.u_m, q.v_m)) + margin:
        return False
    return bool(_inside(p, outline(q, 180), margin).any() or _inside(q, outline(p, 180), margin).any())


def touch(anchor: Piece, q: Piece, angle: float) -> None:
    """Move q along `angle` from the anchor until their silhouettes just touch (0-0.75 mm apart)."""
    lo, hi = 0.0, 2.5 * (max(anchor.u_m, anchor.v_m) + max(q.u_m, q.v_m))
    for _ in range(18):
        mid = (lo + hi) / 2
        q.x0, q.y = anchor.x0 + mid * math.cos(angle), anchor.y + mid * math.sin(angle)
        if overlaps(anchor, q):
            lo = mid
        else:
            hi = mid
    q.x0, q.y = anchor.x0 + hi * math.cos(angle), anchor.y + hi * math.sin(angle)


def make_pieces(n: int, seed: int) -> list[Piece]:
    """`n` pieces along the belt (x0 < 0: upstream of the NIR line at encoder 0), about half in
    touching clusters of 2-3 (valleys or steps)."""
    rng = np.random.default_rng(seed)
    placed: list[Piece] = []
    front = 0.0
    while len(placed) < n:
        size = 1 if rng.random() < 0.7 else int(rng.integers(2, 4))  # (about half the pieces in clusters)
        kind = "step" if size > 1 and rng.random() < 0.5 else "valley"
        for _attempt in range(30):
            if size > 1 and kind == "step":
                first = random_piece(rng, "", posture=("oblate", "vertical")[int(rng.integers(2))], sizes=(0.08, 0.2))
                members = [first] + [random_piece(rng, "", posture="flat", sizes=(0.05, 0.14)) for _ in range(size - 1)]
                for m in members[1:]:
                    m.h_m = float(np.clip(rng.uniform(0.2, 0.45) * first.h_m, 0.015, 0.05))
            else:
                first = random_piece(rng, "")
                members = [first]
                for _ in range(size - 1):
                    m = random_piece(rng, "", sizes=(0.05, 0.18))
                    m.h_m = float(np.clip(first.h_m * rng.uniform(0.7, 1.3), 0.015, 0.25))
                    members.append(m)
            first.x0 = -(front + 0.05 + max(first.u_m, first.v_m) * 1.3)
            first.y = float(rng.uniform(0.12, BELT_W - 0.12))
            ok = True
            for k, m in enumerate(members[1:], start=1):
                touch(first if kind == "step" else members[int(rng.integers(k))], m, float(rng.uniform(0, 2 * math.pi)))
                if any(overlaps(m, o, 0.0005) for o in members if o is not m and o is not first):
                    ok = False
            boxes = [true_box(m) for m in members]
            if not ok or min(b[2] for b in boxes) < 0.01 or max(b[3] for b in boxes) > BELT_W - 0.01:
                continue
            if any(overlaps(m, o, 0.008) for m in members for o in placed[-12:]):
                continue
            break
        else:
            continue
        for m in members:
            m.id = f"h{len(placed)}"
            m.touching = "" if size == 1 else kind
            m.box = true_box(m)
            placed.append(m)
        front = max(front, -min(m.box[0] for m in members) + 0.01 * rng.uniform(0, 3))
    return placed[:n]


class Belt:
    """The fine height field of all pieces, belt-fixed (row = x0 position at encoder 0)."""

    def __init__(self, pieces: list[Piece]) -> None:
        self.x_lo = min(p.box[0] for p in pieces) - 0.05
        self.x_hi = max(p.box[1] for p in pieces) + 0.05
        nx, ny = int((self.x_hi - self.x_lo) / CELL) + 1, int(BELT_W / CELL) + 1
        self.z = np.zeros((nx, ny), dtype=np.float32)
        for p in pieces:
            i0, i1 = int((p.box[0] - self.x_lo) / CELL) - 1, int((p.box[1] - self.x_lo) / CELL) + 2
            j0, j1 = max(int(p.box[2] / CELL) - 1, 0), min(int(p.box[3] / CELL) + 2, ny)
            xs = self.x_lo + (np.arange(i0, i1) + 0.5) * CELL
            ys = (np.arange(j0, j1) + 0.5) * CELL
            np.maximum(self.z[i0:i1, j0:j1], p.top(xs[:, None], ys[None, :]).astype(np.float32),
                       out=self.z[i0:i1, j0:j1])
        self.zmax = float(self.z.max())
        self.pieces = pieces

    def at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Heights at belt-fixed points (x at encoder 0), nearest cell; 0 off the field."""
        i = np.floor((x - self.x_lo) / CELL).astype(np.int64)
        j = np.floor(y / CELL).astype(np.int64)
        ok = (i >= 0) & (i < self.z.shape[0]) & (j >= 0) & (j < self.z.shape[1])
        out = np.zeros(np.shape(x), dtype=np.float32)
        out[ok] = self.z[i[ok], j[ok]]
        return out


def camera_config(camera: str) -> dict:
    return PINHOLE if camera == "pinhole" else HEIGHT_MAP


def height_map_frame(belt: Belt, encoder: int, rng: np.random.Generator, noise_m: float) -> np.ndarray:
    """480x640 uint16 mm heights, the default [depth_camera] (1.875 mm pixels, view centre 0.55 m)."""
    rows, cols, px, offset = 480, 640, 0.001875, 0.55
    x = offset - rows * px / 2 + (np.arange(rows) + 0.5) * px - encoder / PPM
    y = (np.arange(cols) + 0.5) * px
    z = belt.at(np.repeat(x[:, None], cols, 1), np.repeat(y[None, :], rows, 0))
    z += rng.normal(0, noise_m, z.shape).astype(np.float32)
    return np.clip(np.rint(z * 1000), 0, 65535).astype(np.uint16)


def pinhole_frame(belt: Belt, encoder: int, rng: np.random.Generator, noise_m: float) -> np.ndarray:
    """480x640 uint16 mm ranges along the optical axis of the PINHOLE camera (straight down):
    rays under the pieces' projected boxes are marched down in 4 mm steps, then bisected."""
    d = PINHOLE["depth_camera"]
    f, hc, xc, yc = d["fx_px"], d["height_m"], d["offset_m"], d["across_origin_m"]
    rows, cols = 480, 640
    kx = ((np.arange(rows) - 239.5) / f)[:, None] * np.ones((1, cols))
    ky = np.ones((rows, 1)) * ((np.arange(cols) - 319.5) / f)[None, :]
    shift = encoder / PPM
    t_hit = np.full((rows, cols), hc)  # the belt plane
    cand = np.zeros((rows, cols), dtype=bool)
    ztop = 0.0
    for p in belt.pieces:
        x_lo, x_hi = p.box[0] + shift, p.box[1] + shift
        if x_hi < xc - 0.8 or x_lo > xc + 0.8:
            continue
        hh = hc - p.h_m * 1.1 - 0.002
        corners_i = [239.5 + f * (x - xc) / dd for x in (x_lo, x_hi) for dd in (hh, hc)]
        corners_j = [319.5 + f * (y - yc) / dd for y in (p.box[2], p.box[3]) for dd in (hh, hc)]
        i0, i1 = max(int(min(corners_i)) - 1, 0), min(int(max(corners_i)) + 2, rows)
        j0, j1 = max(int(min(corners_j)) - 1, 0), min(int(max(corners_j)) + 2, cols)
        if i0 < i1 and j0 < j1:
            cand[i0:i1, j0:j1] = True
            ztop = max(ztop, p.h_m * 1.1)
    idx = np.flatnonzero(cand)
    step = 0.004
    t = np.full(len(idx), hc - ztop - 0.002)
    kxi, kyi = kx.ravel()[idx], ky.ravel()[idx]
    found = np.full(len(idx), np.nan)
    live = np.arange(len(idx))
    while len(live):
        tt = t[live]
        under = belt.at(xc + tt * kxi[live] - shift, yc + tt * kyi[live]) >= hc - tt
        found[live[under]] = tt[under]
        rest = live[~under]
        t[rest] += step
        live = rest[t[rest] < hc]
    hit = np.flatnonzero(np.isfinite(found))
    a, b = found[hit] - step, found[hit]
    kxh, kyh = kxi[hit], kyi[hit]
    for _ in range(7):
        mid = (a + b) / 2
        under = belt.at(xc + mid * kxh - shift, yc + mid * kyh) >= hc - mid
        b = np.where(under, mid, b)
        a = np.where(under, a, mid)
    t_hit.flat[idx[hit]] = b
    r = t_hit + rng.normal(0, noise_m, t_hit.shape)
    return np.clip(np.rint(r * 1000), 0, 65535).astype(np.uint16)


def view_length(camera: str) -> float:
    from foundation.config import load_config
    from host.fusion.keys import view_camera

    cfg = load_config(None, [f"depth_camera.{k}={v}" for k, v in camera_config(camera)["depth_camera"].items()])
    return view_camera(cfg).length_m


def nir_lines(pieces: list[Piece], rng: np.random.Generator, encoder0: int) -> list[dict]:
    out = []
    for p in pieces:
        cx, cy = (p.box[0] + p.box[1]) / 2, (p.box[2] + p.box[3]) / 2
        a, b = p.box[1] - p.box[0], p.box[3] - p.box[2]
        enc = int(round((a / 2 - cx) * PPM))  # the centre is a/2 past the NIR line
        x = cx + enc / PPM
        out.append({"id": p.id, "encoder": _wrap(enc + encoder0), "class": p.cls,
                    "x_m": round(x + rng.normal(0, 0.002), 6), "y_m": round(cy + rng.normal(0, 0.002), 6),
                    "a_m": round(a * (1 + rng.normal(0, 0.03)), 6), "b_m": round(b * (1 + rng.normal(0, 0.03)), 6)})
    return sorted(out, key=lambda o: _unwrap_key(o["encoder"], encoder0))


def _wrap(e: int) -> int:
    return ((e + 2 ** 31) % 2 ** 32) - 2 ** 31


def _unwrap_key(e: int, encoder0: int) -> int:
    return ((e - encoder0 + 2 ** 31) % 2 ** 32) - 2 ** 31


def frame_encoders(pieces: list[Piece], camera: str, mode: str) -> list[int]:
    length = view_length(camera)
    step = {"30fps": SPEED / 30, "20fps": SPEED / 20, "abutting": length}[mode]
    x_start = 0.55 - 0.6 if camera == "height-map" else 0.9 - 0.6  # a little upstream of the views
    first = (x_start - max(p.box[1] for p in pieces)) * PPM
    last = (x_start + 1.3 - min(p.box[0] for p in pieces)) * PPM
    return [int(round(e)) for e in np.arange(first, last, step * PPM)]


def write_scene(out: Path, pieces: list[Piece], camera: str, mode: str, fmt: str, encoder0: int = 0,
                seed: int = 0, noise_m: float = 0.001) -> tuple[Path, Path]:
    """Frames (in `fmt`: npy, png or stream) and nir.jsonl under `out` → (frames path, nir path)."""
    rng = np.random.default_rng(seed)
    belt = Belt(pieces)
    render = pinhole_frame if camera == "pinhole" else height_map_frame
    out.mkdir(parents=True, exist_ok=True)
    nir = out / "nir.jsonl"
    nir.write_text("".join(json.dumps(o) + "\n" for o in nir_lines(pieces, rng, encoder0)))
    frames = out / ("frames.rec" if fmt == "stream" else "frames")
    if fmt != "stream":
        frames.mkdir(exist_ok=True)
    index = []
    stream = frames.open("wb") if fmt == "stream" else None
    from host.fusion.frame_io import write_record

    for k, e in enumerate(frame_encoders(pieces, camera, mode)):
        f = render(belt, e, rng, noise_m)
        enc = _wrap(e + encoder0)
        if fmt == "npy":
            np.save(frames / f"{k:06d}_enc{enc}.npy", f)
        elif fmt == "png":
            from PIL import Image

            Image.fromarray(f).save(frames / f"{k:06d}.png")
            index.append((f"{k:06d}.png", enc))
        else:
            write_record(stream, f, enc, k)
    if stream is not None:
        stream.close()
    if fmt == "png":
        with (frames / "index.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["file", "encoder"])
            w.writerows(index)
    return frames, nir


STRIP = {"30fps": 0.12, "20fps": 0.16}  # pinhole, overlapping frames: the view a strip under the camera


def config_file(out: Path, camera: str, mode: str = "abutting") -> Path:
    lines = []
    cfg = camera_config(camera)
    if camera == "pinhole" and mode in STRIP:
        cfg = {"depth_camera": {**cfg["depth_camera"], "view_along_m": STRIP[mode]}}
    for sec, kv in cfg.items():
        lines.append(f"[{sec}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in kv.items()]
    lines += ["[belt]", f"speed_mps = {SPEED}"]
    path = out / "line.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def fuse(frames: Path, nir: Path, config: Path) -> tuple[list[dict], str]:
    exe = ROOT / ".venv" / "bin" / "flexsort"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "host.cli"]
    proc = subprocess.run(cmd + ["fuse", "--config", str(config), "--nir", str(nir), "--frames", str(frames), "--stats"],
                          capture_output=True, text=True, cwd=ROOT, timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr)
    return [json.loads(line) for line in proc.stdout.splitlines()], proc.stderr


@dataclass
class Result:
    gangue: int
    fused: int
    errors: np.ndarray  # (n, 5): |rel a|, |rel b|, |rel h|, |dx| m, |dy| m
    by_kind: dict
    failed: list

    def p95(self) -> np.ndarray:
        return np.percentile(self.errors, 95, axis=0) if len(self.errors) else np.zeros(5)

    def line(self) -> str:
        p = self.p95()
        kinds = ", ".join(f"{k} {v[0]}/{v[1]}" for k, v in sorted(self.by_kind.items()))
        return (f"{self.fused}/{self.gangue} = {100 * self.fused / max(self.gangue, 1):.1f} % fused with their own piece "
                f"({kinds}); p95 a {100 * p[0]:.1f} % b {100 * p[1]:.1f} % h {100 * p[2]:.1f} %, "
                f"centre {1000 * p[3]:.1f} / {1000 * p[4]:.1f} mm")


def score(pieces: list[Piece], records: list[dict], encoder0: int = 0) -> Result:
    """A gangue is fused with its own piece when its record has depth and the depth centre is
    nearest this piece's true centre (of all pieces) and within 10 mm of it."""
    by_id = {r["id"]: r for r in records}
    centres = np.array([((p.box[0] + p.box[1]) / 2, (p.box[2] + p.box[3]) / 2) for p in pieces])
    errs, failed, kinds = [], [], {}
    gangue = [p for p in pieces if p.cls == "gangue"]
    for p in gangue:
        kind = p.touching or "single"
        kinds.setdefault(kind, [0, 0])[1] += 1
        r = by_id.get(p.id)
        ok = r is not None and r["depth"]
        if ok:
            x0 = r["x_m"] - _unwrap_key(r["encoder"], encoder0) / PPM
            d = np.hypot(centres[:, 0] - x0, centres[:, 1] - r["y_m"])
            me = pieces.index(p)
            ok = int(np.argmin(d)) == me and d[me] < 0.01
        if not ok:
            failed.append((p.id, kind, p.shape, None if r is None else r["flags"]))
            continue
        kinds[kind][0] += 1
        a, b = p.box[1] - p.box[0], p.box[3] - p.box[2]
        cx, cy = (p.box[0] + p.box[1]) / 2, (p.box[2] + p.box[3]) / 2
        errs.append((abs(r["a_m"] / a - 1), abs(r["b_m"] / b - 1), abs(r["h_m"] / float(p_height(p)) - 1),
                     abs(x0 - cx), abs(r["y_m"] - cy)))
    return Result(len(gangue), len(errs), np.array(errs).reshape(-1, 5), kinds, failed)


def p_height(p: Piece) -> float:
    xs, ys, _ = silhouette(p)
    return float(p.top(xs[:, None], ys[None, :]).max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pieces", type=int, default=200)
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--camera", choices=("height-map", "pinhole"), action="append")
    ap.add_argument("--mode", choices=("30fps", "abutting", "20fps"), action="append")
    ap.add_argument("--format", choices=("npy", "png", "stream"), default=None)
    ap.add_argument("--wrap", action="store_true", help="start the encoder 0.5 m before the signed 32-bit wrap")
    args = ap.parse_args()
    pieces = make_pieces(args.pieces, args.seed)
    fmts = ["npy", "png", "stream"]
    for camera in args.camera or ["height-map", "pinhole"]:
        for k, mode in enumerate(args.mode or ["30fps", "abutting", "20fps"]):
            fmt = args.format or fmts[k % 3]
            enc0 = 2 ** 31 - 5000 if args.wrap else 0
            with tempfile.TemporaryDirectory() as tmp:
                frames, nir = write_scene(Path(tmp), pieces, camera, mode, fmt, enc0, seed=args.seed)
                records, err = fuse(frames, nir, config_file(Path(tmp), camera, mode))
            res = score(pieces, records, enc0)
            print(f"{camera:10s} {mode:8s} {fmt:6s}: {res.line()}", flush=True)
            if res.failed:
                print("   not fused with their own piece:", res.failed[:12], flush=True)
            bad = [line for line in err.splitlines() if not line.startswith("{")]
            if bad:
                print("   stderr:", bad[:5], flush=True)


if __name__ == "__main__":
    main()
