"""The streaming fuser: NIR detections + depth frames → fused detections for the planner.

    fuser = Fuser(cfg)
    out = fuser.feed_nir({"id": 7, "encoder": 1200, "class": "gangue", "x_m": .06, ...})
    out += fuser.feed_frame(frame, encoder=1500)
    out += fuser.flush()                      # end of the streams

Each call returns the fused detections it decided, as planner input records
`{"id", "encoder", "lane", "x_m", "a_m", "b_m", "h_m", "class", "depth", "flags", "y_m",
"match_m", "depth_id"}` (`id`, `encoder` are the NIR's; `x_m` is the centre at that encoder,
downstream of the NIR view line). Bad input never raises: it is reported through
`on_error` (default: the `flexsort.fusion` logger), kept in `errors`, counted in `stats`.

When is a detection decided? A NIR detection once the depth camera has finished every piece
within the gate of it (or, whatever happens, once its centre passes `fusion.decide_by_m`);
a depth piece once every NIR detection that could match it must have arrived (its centre is
the NIR wait + gate past the NIR line, by the latest encoder count seen). The NIR wait is
`fusion.nir_wait_m`, or longer while the NIR camera is seen to lag more: each NIR detection's
lag (how far past the NIR line its piece was, by the latest count, when it came) is kept for the
last `LAG_WINDOW` detections, and the wait is at least their largest + `LAG_MARGIN_M`, at most
`fusion.decide_by_m` − gate. So a slow NIR camera's gangue still meet their depth pieces instead
of being planned NIR-only, and the wait falls back once a stall has passed.
"""
from __future__ import annotations

import logging
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any, Callable

import numpy as np

from foundation.config import Config
from host.fusion.associate import match
from host.fusion.keys import decide_by_m
from host.fusion.camera import DepthCamera, FrameError
from host.fusion.segment import DepthPiece, DepthSegmenter, SegmentParams
from host.fusion.pinhole import PinholeView
from host.fusion.nir import NirDetection, NirError, NirHeartbeat, NirParser

log = logging.getLogger("flexsort.fusion")

LAG_WINDOW = 64  # NIR detections whose lag sets the wait
LAG_MARGIN_M = 0.02  # belt travel added to the largest lag seen (jitter between the two cameras)


class EncoderUnwrapper:
    """Signed 32-bit (or any) encoder counts → one monotone int64 axis (steps < 2³¹ counts)."""

    def __init__(self) -> None:
        self._raw: int | None = None
        self._value = 0

    def __call__(self, raw: int) -> int:
        if self._raw is None:
            self._raw, self._value = raw, raw
            return raw
        step = ((raw - self._raw + 2 ** 31) % 2 ** 32) - 2 ** 31
        self._raw = raw
        self._value += step
        return self._value


@dataclass
class FuserStats:
    nir: int = 0
    nir_heartbeats: int = 0
    nir_errors: int = 0
    frames: int = 0
    frame_errors: int = 0
    depth_pieces: int = 0
    matched: int = 0
    nir_only: int = 0
    depth_only: int = 0
    unconfirmed: int = 0  # NIR gangue without depth, not planned under both-agree
    emitted_gangue: int = 0
    emitted_coal: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass
class _Nir:
    det: NirDetection
    encoder: int  # unwrapped
    s_m: float


class Fuser:
    """Streaming NIR + depth fusion (see the module docstring)."""

    def __init__(self, cfg: Config, on_error: Callable[[str], None] | None = None,
                 keep_errors: int = 200) -> None:
        self.cfg = cfg
        f = cfg.fusion
        self.ppm = cfg.encoder.pulses_per_m
        self.lanes, self.lane_width = cfg.belt.lanes, cfg.belt.lane_width_m
        self.gate, self.size_weight = f.gate_m, f.size_weight
        self.nir_wait_min, self.decide_by = f.nir_wait_m, decide_by_m(cfg)
        self.nir_wait = self.nir_wait_min  # follows the NIR camera's lag (module docstring)
        self._nir_wait_max = max(self.nir_wait_min, self.decide_by - self.gate)
        self._lags: deque[float] = deque(maxlen=LAG_WINDOW)
        self.policy, self.emit_coal, self.h_ratio = f.policy, f.emit_coal, f.nir_only_h_ratio
        self.camera = DepthCamera.from_config(cfg)
        self.pinhole = PinholeView(self.camera) if self.camera.pinhole else None
        grid = self.camera if self.pinhole is None else self.pinhole.grid  # what the segmenter sees
        self.segmenter = DepthSegmenter(grid, SegmentParams.from_config(cfg, grid))
        if self.pinhole is not None:
            self.segmenter.seen_from = (self.camera.offset_m, self.camera.across_origin_m, self.camera.height_m)
        self.parser = NirParser(cfg)
        self.stats = FuserStats()
        self.errors: deque[str] = deque(maxlen=keep_errors)
        self.depth_only: deque[DepthPiece] = deque(maxlen=keep_errors)  # unmatched depth pieces (diagnostics)
        self._on_error = on_error or log.warning
        self._unwrap = EncoderUnwrapper()
        self._clock: int | None = None
        self._nir: list[_Nir] = []
        self._dep: list[DepthPiece] = []
        self._first_nir = self._first_dep = np.inf  # the least pending s (nothing can ripen before it)
        self._last_quiet: tuple | None = None  # the state of the last matching that decided nothing

    # -- input ------------------------------------------------------------------------
    def _error(self, message: str) -> None:
        self.errors.append(message)
        self._on_error(message)

    def _advance(self, encoder: int) -> None:
        self._clock = encoder if self._clock is None else max(self._clock, encoder)

    def feed_nir(self, obj: Any, where: str | None = None) -> list[dict]:
        """One NIR detection (dict, or a JSON line as str/bytes) → decided fused detections."""
        try:
            det = self.parser.parse_line(obj) if isinstance(obj, (str, bytes)) else self.parser.parse(obj)
        except NirError as e:
            self.stats.nir_errors += 1
            self._error(f"nir {where or f'line {self.parser.count}'}: {e}")
            return []
        if det is None:
            return []
        enc = self._unwrap(det.encoder)
        self._advance(enc)
        if isinstance(det, NirHeartbeat):
            self.stats.nir_heartbeats += 1
        else:
            self.stats.nir += 1
            n = _Nir(det, enc, enc / self.ppm - det.x_m)
            self._follow_lag(n.s_m)
            self._nir.append(n)
            self._first_nir = min(self._first_nir, n.s_m)
        return self._decide()

    def feed_frame(self, frame: object, encoder: int, frame_id: Any = None) -> list[dict]:
        """One depth frame (raw layout) with its encoder count at capture → decided fused detections."""
        name = f"frame {frame_id if frame_id is not None else self.stats.frames + self.stats.frame_errors}"
        if isinstance(encoder, bool) or not isinstance(encoder, (int, np.integer)):
            self.stats.frame_errors += 1
            self._error(f"{name}: encoder must be an integer (got {encoder!r})")
            return []
        enc = self._unwrap(int(encoder))
        try:
            if self.pinhole is not None:
                frame, n_bad = self.pinhole.heights(frame, enc)
                self.segmenter.stats.invalid_pixels += n_bad
            pieces = self.segmenter.feed(frame, enc, frame_no=self.stats.frames)
        except FrameError as e:
            self.stats.frame_errors += 1
            self._error(f"{name} (encoder {encoder}): {e}; skipped")
            return []
        except Exception as e:  # never let one frame stop the stream
            self.stats.frame_errors += 1
            self._error(f"{name} (encoder {encoder}): cannot be segmented ({type(e).__name__}: {e}); skipped")
            return []
        self.stats.frames += 1
        self.stats.depth_pieces += len(pieces)
        self._dep.extend(pieces)
        self._first_dep = min([self._first_dep] + [p.s_m for p in pieces])
        self._advance(enc)
        return self._decide()

    def _follow_lag(self, s_m: float) -> None:
        """Lengthen (or, after a stall, shorten back) the NIR wait to the lag seen lately."""
        assert self._clock is not None  # set by _advance before
        self._lags.append(self._clock / self.ppm - s_m)
        wait = min(max(self.nir_wait_min, max(self._lags) + LAG_MARGIN_M), self._nir_wait_max)
        if wait != self.nir_wait:
            self.nir_wait = wait
            self._last_quiet = None  # what is ripe has changed

    def tick(self, encoder: int) -> list[dict]:
        """The belt has reached `encoder` (e.g. from the PLC): decide what is due."""
        self._advance(self._unwrap(int(encoder)))
        return self._decide()

    def flush(self) -> list[dict]:
        """End of both streams: measure what the depth camera still holds, decide everything."""
        pieces = self.segmenter.flush()
        self.stats.depth_pieces += len(pieces)
        self._dep.extend(pieces)
        self._first_dep = min([self._first_dep] + [p.s_m for p in pieces])
        return self._decide(force=True)

    @property
    def pending(self) -> tuple[int, int]:
        """(NIR detections, depth pieces) still waiting for a decision."""
        return len(self._nir), len(self._dep)

    # -- decisions --------------------------------------------------------------------
    def _quiet(self, ns: np.ndarray, ds: np.ndarray, masks: tuple[np.ndarray, ...]) -> bool:
        """Would matching now decide nothing, as the last matching did? True when since then only
        NIR detections were added, none of them ripe or with a depth piece within the gate (so
        no candidate pair changed), and no item became ripe or late."""
        q = self._last_quiet
        if q is None or len(ds) != q[1] or len(ns) < q[0]:
            return False
        n0 = q[0]
        n_late, d_late, n_ripe, d_ripe = masks
        if (n_ripe[:n0].tobytes() != q[2] or n_late[:n0].tobytes() != q[3]
                or d_ripe.tobytes() != q[4] or d_late.tobytes() != q[5]):
            return False
        if n_ripe[n0:].any():
            return False
        if len(ds) and len(ns) > n0:
            dy = np.array([d.y_m for d in self._dep])
            for n in self._nir[n0:]:
                if (np.hypot(ds - n.s_m, dy - n.det.y_m) <= self.gate).any():
                    return False
        return True

    def _decide(self, force: bool = False) -> list[dict]:
        if (not self._nir and not self._dep) or (self._clock is None and not force):
            return []
        now = (self._clock or 0) / self.ppm
        s_depth = self.segmenter.frontier_s
        s_nir = now - self.nir_wait
        s_dead = now - self.decide_by
        if not force and not (self._first_nir < max(s_dead, s_depth - self.gate)
                              or self._first_dep < max(s_dead, s_nir - self.gate)):
            return []  # nothing ripe or late (the test below, on the least pending positions)
        ns = np.array([n.s_m for n in self._nir])
        ds = np.array([d.s_m for d in self._dep])
        n_late = ns < s_dead
        d_late = ds < s_dead
        n_ripe = n_late | (ns + self.gate < s_depth) | force
        d_ripe = d_late | (ds + self.gate < s_nir) | force
        if not n_ripe.any() and not d_ripe.any():
            return []
        masks = (n_late, d_late, n_ripe, d_ripe)
        if not force and self._quiet(ns, ds, masks):
            return []
        pairs = match(ns, np.array([n.det.y_m for n in self._nir]), np.array([n.det.a_m for n in self._nir]),
                      np.array([n.det.b_m for n in self._nir]),
                      ds, np.array([d.y_m for d in self._dep]), np.array([d.a_m for d in self._dep]),
                      np.array([d.b_m for d in self._dep]), self.gate, self.size_weight)
        done_n = np.zeros(len(ns), dtype=bool)
        done_d = np.zeros(len(ds), dtype=bool)
        paired_n = np.zeros(len(ns), dtype=bool)
        paired_d = np.zeros(len(ds), dtype=bool)
        out: list[tuple[int, dict]] = []
        for i, j, dist in pairs:
            paired_n[i] = paired_d[j] = True
            if (n_ripe[i] and d_ripe[j]) or n_late[i] or d_late[j]:
                done_n[i] = done_d[j] = True
                self.stats.matched += 1
                rec = self._fused(self._nir[i], self._dep[j], dist)
                if rec is not None:
                    out.append((self._nir[i].encoder, rec))
        for ni in np.flatnonzero(n_ripe & ~paired_n):
            done_n[ni] = True
            self.stats.nir_only += 1
            rec = self._fused(self._nir[ni], None, None)
            if rec is not None:
                out.append((self._nir[ni].encoder, rec))
        for dj in np.flatnonzero(d_ripe & ~paired_d):
            done_d[dj] = True
            self.stats.depth_only += 1
            self.depth_only.append(self._dep[dj])
        # nothing decided: remember the state, to skip matching again until something changes
        self._last_quiet = None if done_n.any() or done_d.any() else (
            len(ns), len(ds), n_ripe.tobytes(), n_late.tobytes(), d_ripe.tobytes(), d_late.tobytes())
        if done_n.any():
            self._nir = [n for n, d in zip(self._nir, done_n) if not d]
            self._first_nir = min((n.s_m for n in self._nir), default=np.inf)
        if done_d.any():
            self._dep = [p for p, d in zip(self._dep, done_d) if not d]
            self._first_dep = min((p.s_m for p in self._dep), default=np.inf)
        out.sort(key=lambda t: t[0])
        return [r for _, r in out]

    def _fused(self, n: _Nir, d: DepthPiece | None, dist: float | None) -> dict | None:
        det = n.det
        if d is None:
            if det.cls == "gangue" and self.policy == "both-agree":
                self.stats.unconfirmed += 1
                return None
            s, y, a, b = n.s_m, det.y_m, det.a_m, det.b_m
            h = self.h_ratio * min(a, b)
            flags = ["nir-only"]
        else:
            s, y, a, b, h = d.s_m, d.y_m, d.a_m, d.b_m, d.h_m
            flags = list(d.flags)
        if det.cls == "coal" and not self.emit_coal:
            return None
        lane = int(np.floor(y / self.lane_width))
        if not 0 <= lane < self.lanes:
            flags.append("off-belt")
            lane = min(max(lane, 0), self.lanes - 1)
        if det.cls == "gangue":
            self.stats.emitted_gangue += 1
        else:
            self.stats.emitted_coal += 1
        return {
            "id": det.id, "encoder": det.encoder, "lane": lane,
            "x_m": round(n.encoder / self.ppm - s, 6),
            "a_m": round(a, 6), "b_m": round(b, 6), "h_m": round(h, 6),
            "class": det.cls, "depth": d is not None, "flags": flags,
            "y_m": round(y, 6),
            "match_m": None if dist is None else round(dist, 6),
            "depth_id": None if d is None else d.id,
        }
