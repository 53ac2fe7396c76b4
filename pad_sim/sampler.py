"""The NMP trajectory sampler: straight lines, circles and clothoids x speed profiles.

Every candidate starts at the ego-frame origin with heading 0, the ego's current speed and
(for clothoids and lane changes) its current curvature, and is returned as ``(x, y, heading)``
waypoints at :data:`~pad_sim.conventions.PLAN_TIMES_S`, columns
:class:`~pad_sim.conventions.Waypoint`. Batches are ``(N, T, 3)`` float64 arrays.

Path families (curvature ``kappa`` as a function of arc length ``s``, all in the ego frame):

- ``STRAIGHT``: ``kappa = 0``.
- ``CIRCLE``: ``kappa = const``.
- ``CLOTHOID``: ``kappa(s) = kappa0 + c s`` (an Euler spiral from the ego's curvature ``kappa0``
  to a sampled end curvature at the horizon's arc length). Positions are Fresnel integrals
  (:func:`scipy.special.fresnel`); the zero-sharpness limit is a circle plus a series correction.
- ``LANE_CHANGE``: four clothoid pieces, curvature linear through the knots
  ``kappa0 -> k -> 0 -> -k -> 0``: an S-curve to a lateral offset (approximately; exact for
  small angles), then straight.

Speed profiles: constant acceleration ``a`` in ``[-max_decel, max_accel]`` from the current
speed, held at ``max_speed`` once reached, and stopping at ``v = 0`` (never reversing).
Curvature is clipped per candidate so that ``|kappa| <= max_curvature`` and
``v_peak^2 |kappa| <= max_lat_accel``, with ``v_peak`` the candidate's highest speed; since
curvature is piecewise linear in ``s`` its extremes are at the knots, so clipping the knots
bounds it everywhere.

Everything is vectorised over candidates; the only Python loops run over the (at most four)
clothoid pieces of a lane change. Random draws are made once per :class:`TrajectorySampler`
(deterministic for a seed) and rescaled to the ego's state at every call.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
from scipy.special import fresnel

from pad_sim.conventions import PLAN_TIMES_S, Waypoint

__all__ = [
    "Family",
    "SampledTrajectories",
    "SamplerConfig",
    "TrajectorySampler",
    "clothoid_local",
    "ego_motion",
    "piecewise_clothoid",
    "sample_trajectories",
    "speed_profile",
    "trajectory_arclength",
]

NUM_ANCHORS = 3
"""Anchors (when enabled) are candidates 0-2: straight at constant speed, straight at full
braking, and a circle at the ego's curvature and constant speed."""

_SMALL_SHARPNESS_1PM2 = 1e-8
"""Below this |c| (or when the Fresnel argument would be huge) a clothoid is a circle plus a
second-order series correction in c (error ~ c^3 s^7 / 336)."""
_MAX_FRESNEL_ARG = 2.0e4
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(16)


class Family(IntEnum):
    """Path family of a sampled candidate."""

    STRAIGHT = 0
    CIRCLE = 1
    CLOTHOID = 2
    LANE_CHANGE = 3


@dataclass(frozen=True)
class SamplerConfig:
    """Limits and mix of the trajectory sampler (SI units, ego frame)."""

    num_samples: int = 2000
    """N: candidates per call (anchors included)."""
    max_speed_mps: float = 35.0
    """Accelerating profiles are held at this speed (or at the current speed if higher)."""
    max_accel_mps2: float = 3.0
    """Largest sampled acceleration [m/s^2]."""
    max_decel_mps2: float = 6.0
    """Largest sampled deceleration, a positive number [m/s^2]."""
    max_curvature_1pm: float = 0.2
    """Largest |curvature| [1/m] (0.2: 5 m turning radius)."""
    max_lat_accel_mps2: float = 4.0
    """Largest lateral acceleration v^2 |kappa| [m/s^2]."""
    frac_straight: float = 0.15
    """Share of the non-anchor candidates that are straight lines."""
    frac_circle: float = 0.25
    """Share that are circles (constant curvature)."""
    frac_clothoid: float = 0.35
    """Share that are clothoids from the current curvature."""
    frac_lane_change: float = 0.25
    """Share that are lane-change S-curves (clothoid pieces)."""
    lane_change_offsets_m: tuple[float, ...] = (-4.0, 4.0)
    """Target lateral offsets of lane changes [m], + = left; drawn uniformly among these."""
    lane_change_jitter_m: float = 0.75
    """Uniform jitter added to a lane change's offset [m]."""
    lane_change_span: tuple[float, float] = (0.4, 1.0)
    """Range of the fraction of the horizon's arc length over which a lane change completes."""
    include_anchors: bool = True
    """Make candidates 0-2 the deterministic anchors (see :data:`NUM_ANCHORS`)."""

    def __post_init__(self) -> None:
        if isinstance(self.num_samples, bool) or not isinstance(self.num_samples, int | np.integer):
            raise ValueError(f"SamplerConfig.num_samples must be an int, got {self.num_samples!r}")
        min_n = NUM_ANCHORS + 1 if self.include_anchors else 1
        if self.num_samples < min_n:
            raise ValueError(
                f"SamplerConfig.num_samples must be >= {min_n}, got {self.num_samples}"
            )
        for name in ("max_speed_mps", "max_accel_mps2", "max_decel_mps2", "max_curvature_1pm",
                     "max_lat_accel_mps2"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"SamplerConfig.{name} must be finite and > 0, got {value}")
        fracs = ("frac_straight", "frac_circle", "frac_clothoid", "frac_lane_change")
        for name in fracs:
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"SamplerConfig.{name} must be finite and >= 0, got {value}")
        total = sum(getattr(self, name) for name in fracs)
        if abs(total - 1.0) > 1e-6:
            raise ValueError(f"SamplerConfig.frac_* must sum to 1, got {total}")
        if self.frac_lane_change > 0 and len(self.lane_change_offsets_m) == 0:
            raise ValueError(
                "SamplerConfig.lane_change_offsets_m is empty but frac_lane_change > 0"
            )
        if not all(np.isfinite(v) for v in self.lane_change_offsets_m):
            raise ValueError("SamplerConfig.lane_change_offsets_m must be finite")
        if not (np.isfinite(self.lane_change_jitter_m) and self.lane_change_jitter_m >= 0):
            raise ValueError(
                f"SamplerConfig.lane_change_jitter_m must be >= 0, got {self.lane_change_jitter_m}"
            )
        lo, hi = self.lane_change_span
        if not (0 < lo <= hi <= 1):
            raise ValueError(
                f"SamplerConfig.lane_change_span must satisfy 0 < lo <= hi <= 1, got {(lo, hi)}"
            )

    def family_counts(self) -> dict[Family, int]:
        """Candidates per family among the non-anchor ones (largest-remainder rounding)."""
        n = self.num_samples - (NUM_ANCHORS if self.include_anchors else 0)
        fracs = np.array([self.frac_straight, self.frac_circle, self.frac_clothoid,
                          self.frac_lane_change])
        raw = fracs * n
        counts = np.floor(raw).astype(int)
        order = np.argsort(-(raw - counts), kind="stable")
        counts[order[: n - counts.sum()]] += 1
        return {Family(i): int(c) for i, c in enumerate(counts)}


@dataclass(frozen=True)
class SampledTrajectories:
    """A batch of candidates and how they were made. N candidates, T waypoints."""

    poses: np.ndarray
    """``(N, T, 3)`` float64 (x, y, heading) in the ego frame [m, m, rad] at PLAN_TIMES_S."""
    arclength_m: np.ndarray
    """``(N, T)`` distance travelled along the path at each waypoint [m]."""
    speed_mps: np.ndarray
    """``(N, T)`` speed at each waypoint [m/s]."""
    accel_mps2: np.ndarray
    """``(N,)`` the profile's acceleration (before holding at max speed / stopping)."""
    family: np.ndarray
    """``(N,)`` int8 :class:`Family` of each candidate."""
    curvature_limit_1pm: np.ndarray
    """``(N,)`` the |curvature| bound applied to each candidate."""


def speed_profile(
    speed_mps: float, accel_mps2: np.ndarray, max_speed_mps: float, times_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Constant-acceleration profiles that stop at v = 0 and hold at the speed cap.

    Args:
        speed_mps: current speed (>= 0).
        accel_mps2: ``(N,)`` accelerations.
        max_speed_mps: speed at which accelerating profiles are held (the current speed if higher).
        times_s: ``(T,)`` query times after now.

    Returns:
        ``(s, v)``: arc length [m] and speed [m/s], each ``(N, T)``.
    """
    a = np.asarray(accel_mps2, dtype=np.float64)[:, None]
    t = np.asarray(times_s, dtype=np.float64)[None, :]
    v0 = float(speed_mps)
    v_cap = max(float(max_speed_mps), v0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_switch = np.where(a < 0, -v0 / a, np.where(a > 0, (v_cap - v0) / a, np.inf))
    tt = np.minimum(t, t_switch)  # time spent accelerating / braking
    v_switch = np.maximum(v0 + a * tt, 0.0)  # exactly 0 once stopped (no -1e-16)
    s = v0 * tt + 0.5 * a * tt * tt + v_switch * (t - tt)
    return s, np.broadcast_to(v_switch, s.shape).copy()


def _arc(s: np.ndarray, kappa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Circle from the origin, heading 0: (x, y) at arc length s; stable at kappa = 0."""
    phi = kappa * s
    x = s * np.sinc(phi / np.pi)
    half = np.sinc(phi / (2 * np.pi))
    y = s * 0.5 * phi * half * half
    return x, y


def _pieces(k0: np.ndarray, c: np.ndarray) -> dict[str, np.ndarray]:
    """Per-piece constants of clothoids ``theta(u) = k0 u + c u^2 / 2`` (any equal shapes).

    Fresnel form (``fres``): mirror ``c < 0`` onto ``c > 0`` (``y -> -y``), complete the square:
    ``theta = (|c|/2)(u + b)^2 - phi`` with ``b = k/|c|``, ``phi = k^2 / (2|c|)``, and
    ``int_0^s exp(i q(u)) du = (F(a (s + b)) - F(a b)) / a`` with ``a = sqrt(|c| / pi)`` and
    ``F = C + iS``.
    Elsewhere (tiny ``|c|``, where that form cancels catastrophically) the constants are
    harmless placeholders and :func:`_eval` uses the circle (+ series correction).
    """
    abs_c = np.abs(c)
    huge_arg = np.abs(k0) > _MAX_FRESNEL_ARG * np.sqrt(np.pi * abs_c)
    small = (abs_c < _SMALL_SHARPNESS_1PM2) | huge_arg
    fres = ~small
    sgn = np.where(c < 0, -1.0, 1.0)
    cm = np.where(fres, abs_c, 1.0)
    km = np.where(fres, k0 * sgn, 0.0)
    a = np.sqrt(cm / np.pi)
    b = km / cm
    phi = 0.5 * km * b
    s0, c0 = fresnel(a * b)
    return {"k0": k0, "c": c, "fres": fres, "sgn": sgn, "a": a, "b": b, "cp": np.cos(phi),
            "sp": np.sin(phi), "s0": s0, "c0": c0, "any_small": bool(small.any())}


def _eval(ds: np.ndarray, p: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) at arc length ``ds`` along clothoids with constants ``p`` (same shape as ds)."""
    s1, c1 = fresnel(p["a"] * (ds + p["b"]))
    i_cos = (c1 - p["c0"]) / p["a"]
    i_sin = (s1 - p["s0"]) / p["a"]
    x = p["cp"] * i_cos + p["sp"] * i_sin
    y = p["sgn"] * (p["cp"] * i_sin - p["sp"] * i_cos)
    if not p["any_small"]:
        return x, y
    small = ~p["fres"]
    k0, c = p["k0"][small], p["c"][small]
    ss = ds[small]
    xs, ys = _arc(ss, k0)
    tiny = c != 0
    if tiny.any():
        # (x + iy) ~= A0 + (ic/2) A2 - (c^2/8) A4, A_n = int_0^s u^n exp(i k u) du (Gauss-Legendre)
        st, ct, kt = ss[tiny], c[tiny], k0[tiny]
        u = 0.5 * st[:, None] * (_GL_NODES[None, :] + 1.0)
        w = 0.5 * st[:, None] * _GL_WEIGHTS[None, :]
        e = np.exp(1j * kt[:, None] * u)
        u2 = u * u
        a2 = (w * u2 * e).sum(-1)
        a4 = (w * u2 * u2 * e).sum(-1)
        corr = 0.5j * ct * a2 - 0.125 * ct * ct * a4
        xs[tiny] += corr.real
        ys[tiny] += corr.imag
    x[small] = xs
    y[small] = ys
    return x, y


def _take(p: dict[str, np.ndarray], idx: tuple[np.ndarray, ...]) -> dict[str, np.ndarray]:
    out = {k: v[idx] for k, v in p.items() if k != "any_small"}
    out["any_small"] = bool((~out["fres"]).any())
    return out


def clothoid_local(
    s: np.ndarray, kappa0: np.ndarray, sharpness: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A clothoid from the origin with heading 0: ``theta(u) = kappa0 u + c u^2 / 2``.

    ``x(s) = int_0^s cos theta(u) du``, ``y(s) = int_0^s sin theta(u) du``, by Fresnel integrals
    after completing the square (mirrored for ``c < 0``); for tiny ``|c|`` (the zero-sharpness
    limit, where the Fresnel form cancels catastrophically) a circle plus the first two terms of
    the series in ``c`` (error ~ c^3 s^7 / 336; ``c == 0``: the circle / straight line itself).

    Args:
        s: arc length [m], any shape (>= 0 in practice; broadcast with the others).
        kappa0: curvature at ``s = 0`` [1/m].
        sharpness: ``c = dkappa/ds`` [1/m^2].

    Returns:
        ``(x, y, theta)`` arrays of the broadcast shape [m, m, rad].
    """
    s, k0, c = np.broadcast_arrays(
        *(np.asarray(v, dtype=np.float64) for v in (s, kappa0, sharpness))
    )
    x, y = _eval(s, _pieces(k0, c))
    return x, y, k0 * s + 0.5 * c * s * s


def piecewise_clothoid(
    s: np.ndarray, knot_s: np.ndarray, knot_kappa: np.ndarray
) -> np.ndarray:
    """Paths whose curvature is piecewise linear in arc length, from the origin with heading 0.

    Args:
        s: ``(N, T)`` query arc lengths [m] (>= 0).
        knot_s: ``(N, K+1)`` non-decreasing knot arc lengths, ``knot_s[:, 0] == 0`` [m].
        knot_kappa: ``(N, K+1)`` curvature at the knots [1/m]; constant after the last knot.

    Returns:
        ``(N, T, 3)`` poses (x, y, heading).
    """
    n, k1 = knot_s.shape
    seg_len = np.diff(knot_s, axis=1)  # (N, K)
    with np.errstate(divide="ignore", invalid="ignore"):
        sharp = np.where(seg_len > 0, np.diff(knot_kappa, axis=1) / seg_len, 0.0)
    sharp = np.concatenate([sharp, np.zeros((n, 1))], axis=1)  # piece K: constant curvature
    p = _pieces(knot_kappa, sharp)  # (N, K+1)
    # each piece's end relative to its start, then chain the start poses
    lx, ly = _eval(seg_len, _take(p, (slice(None), slice(0, k1 - 1))))
    lth = knot_kappa[:, :-1] * seg_len + 0.5 * sharp[:, :-1] * seg_len * seg_len
    start = np.zeros((n, k1, 3))
    for j in range(k1 - 1):
        cth, sth = np.cos(start[:, j, 2]), np.sin(start[:, j, 2])
        start[:, j + 1, 0] = start[:, j, 0] + cth * lx[:, j] - sth * ly[:, j]
        start[:, j + 1, 1] = start[:, j, 1] + sth * lx[:, j] + cth * ly[:, j]
        start[:, j + 1, 2] = start[:, j, 2] + lth[:, j]
    piece = (s[:, :, None] > knot_s[:, None, 1:]).sum(-1)  # (N, T) in [0, K]
    idx = (np.arange(n)[:, None], piece)
    ds = s - knot_s[idx]
    lx, ly = _eval(ds, _take(p, idx))
    lth = knot_kappa[idx] * ds + 0.5 * sharp[idx] * ds * ds
    p0 = start[idx]  # (N, T, 3)
    cth, sth = np.cos(p0[..., 2]), np.sin(p0[..., 2])
    out = np.empty(s.shape + (3,))
    out[..., Waypoint.X] = p0[..., 0] + cth * lx - sth * ly
    out[..., Waypoint.Y] = p0[..., 1] + sth * lx + cth * ly
    out[..., Waypoint.HEADING] = p0[..., 2] + lth
    return out


def trajectory_arclength(trajs: np.ndarray) -> np.ndarray:
    """Cumulative chord length from the origin through the waypoints: ``(..., T, 3) -> (..., T)``.

    A lower bound on the path's arc length (exact for straight segments).
    """
    xy = np.asarray(trajs, dtype=np.float64)[..., :2]
    prev = np.concatenate([np.zeros_like(xy[..., :1, :]), xy[..., :-1, :]], axis=-2)
    return np.cumsum(np.linalg.norm(xy - prev, axis=-1), axis=-1)


class TrajectorySampler:
    """Draws the random parameters once (for a seed or generator), then samples per ego state.

    ``TrajectorySampler(cfg, seed).sample(v, kappa)`` is deterministic: the same seed gives the
    same candidates for the same state, at every call. Candidates are laid out in blocks:
    the anchors (if enabled), then straight lines, circles, clothoids and lane changes.
    """

    def __init__(self, cfg: SamplerConfig | None = None, seed: int | np.random.Generator = 0,
                 *, times_s: np.ndarray | None = None) -> None:
        self.cfg = cfg if cfg is not None else SamplerConfig()
        self.times_s = np.asarray(PLAN_TIMES_S if times_s is None else times_s, dtype=np.float64)
        if self.times_s.ndim != 1 or not (np.diff(self.times_s) > 0).all() or self.times_s[0] <= 0:
            raise ValueError("times_s must be a 1-D increasing array of positive times")
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        cfg = self.cfg
        n = cfg.num_samples
        counts = cfg.family_counts()
        n_anchor = NUM_ANCHORS if cfg.include_anchors else 0
        fam = [np.full(counts[f], f, dtype=np.int8) for f in Family]
        if cfg.include_anchors:
            fam.insert(0, np.array([Family.STRAIGHT, Family.STRAIGHT, Family.CIRCLE], np.int8))
        self.family = np.concatenate(fam)
        bounds = np.cumsum([n_anchor] + [counts[f] for f in Family])
        self._block = {f: slice(int(bounds[i]), int(bounds[i + 1])) for i, f in enumerate(Family)}
        u_accel = rng.uniform(0.0, 1.0, n)
        self._accel = -cfg.max_decel_mps2 + u_accel * (cfg.max_accel_mps2 + cfg.max_decel_mps2)
        if cfg.include_anchors:
            self._accel[:NUM_ANCHORS] = (0.0, -cfg.max_decel_mps2, 0.0)
        # end curvature (clothoids) / curvature (circles) as a fraction of the limit
        self._u_curv = rng.uniform(-1.0, 1.0, n)
        offsets = np.asarray(cfg.lane_change_offsets_m, dtype=np.float64)
        pick = rng.integers(0, max(len(offsets), 1), n)
        jitter = rng.uniform(-1.0, 1.0, n) * cfg.lane_change_jitter_m
        self._offset = (offsets[pick] if len(offsets) else np.zeros(n)) + jitter
        self._span = rng.uniform(*cfg.lane_change_span, n)
        self._knot_steps = np.arange(5.0)

    def sample(self, speed_mps: float, curvature_1pm: float = 0.0) -> np.ndarray:
        """``(N, T, 3)`` float64 candidates for the ego's current speed and curvature."""
        return self.sample_detailed(speed_mps, curvature_1pm).poses

    def sample_detailed(self, speed_mps: float, curvature_1pm: float = 0.0) -> SampledTrajectories:
        """Like :meth:`sample`, with the arc lengths, speeds and limits of every candidate.

        Args:
            speed_mps: current ego speed [m/s]; negative values are treated as 0 (no reversing).
            curvature_1pm: current ego curvature [1/m], + = turning left; clipped to the limits.
        """
        cfg = self.cfg
        v0 = float(speed_mps)
        k0 = float(curvature_1pm)
        if not (np.isfinite(v0) and np.isfinite(k0)):
            raise ValueError(f"speed_mps and curvature_1pm must be finite, got {v0}, {k0}")
        v0 = max(v0, 0.0)
        s, v = speed_profile(v0, self._accel, cfg.max_speed_mps, self.times_s)  # (N, T)
        v_peak = np.maximum(v0, v[:, -1])
        k_lim = np.minimum(cfg.max_curvature_1pm,
                           cfg.max_lat_accel_mps2 / np.maximum(v_peak * v_peak, 1e-12))
        k_start = np.clip(k0, -k_lim, k_lim)
        poses = np.zeros(s.shape + (3,))
        poses[..., Waypoint.X] = s  # straight lines (anchors 0-1 and the straight block)

        if cfg.include_anchors:  # anchor 2: circle at the ego's (clipped) curvature
            x, y = _arc(s[2], k_start[2])
            poses[2, :, 0], poses[2, :, 1], poses[2, :, 2] = x, y, k_start[2] * s[2]

        blk = self._block[Family.CIRCLE]
        if blk.stop > blk.start:
            kc = (self._u_curv[blk] * k_lim[blk])[:, None]
            x, y = _arc(s[blk], kc)
            poses[blk, :, Waypoint.X] = x
            poses[blk, :, Waypoint.Y] = y
            poses[blk, :, Waypoint.HEADING] = kc * s[blk]

        blk = self._block[Family.CLOTHOID]
        if blk.stop > blk.start:
            sc = s[blk]
            s_end = sc[:, -1:]
            kc0 = k_start[blk][:, None]
            k_end = (self._u_curv[blk] * k_lim[blk])[:, None]
            with np.errstate(divide="ignore", invalid="ignore"):
                c = np.where(s_end > 0, (k_end - kc0) / s_end, 0.0)  # reaches k_end at s_end
            p = _pieces(kc0, c)
            if p["any_small"]:
                p = {k: np.broadcast_to(v, sc.shape) if isinstance(v, np.ndarray) else v
                     for k, v in p.items()}
            x, y = _eval(sc, p)
            poses[blk, :, Waypoint.X] = x
            poses[blk, :, Waypoint.Y] = y
            poses[blk, :, Waypoint.HEADING] = kc0 * sc + 0.5 * c * sc * sc

        blk = self._block[Family.LANE_CHANGE]
        if blk.stop > blk.start:
            sl = s[blk]
            piece = np.maximum(sl[:, -1] * self._span[blk] / 4.0, 1e-9)  # (n,)
            # small-angle S-curve: offset = 2 k_peak piece^2
            k_peak = np.clip(self._offset[blk] / (2.0 * piece * piece), -k_lim[blk], k_lim[blk])
            zero = np.zeros_like(k_peak)
            knot_s = piece[:, None] * self._knot_steps[None, :]
            knot_k = np.stack([k_start[blk], k_peak, zero, -k_peak, zero], axis=1)
            poses[blk] = piecewise_clothoid(sl, knot_s, knot_k)

        return SampledTrajectories(
            poses=poses, arclength_m=s, speed_mps=v, accel_mps2=self._accel.copy(),
            family=self.family.copy(), curvature_limit_1pm=k_lim,
        )


def ego_motion(info: dict[str, Any]) -> tuple[float, float]:
    """``(speed [m/s], curvature [1/m])`` of the ego from a PAD-v0 ``info``: the state every
    candidate starts from (``ego_speed_mps``; ``ego_curvature_1pm``, 0 when absent)."""
    return float(info["ego_speed_mps"]), float(info.get("ego_curvature_1pm", 0.0))


def sample_trajectories(
    speed_mps: float,
    curvature_1pm: float = 0.0,
    cfg: SamplerConfig | None = None,
    seed_or_rng: int | np.random.Generator = 0,
) -> np.ndarray:
    """Sample ``(N, T, 3)`` float64 ego-frame candidates (see the module docstring).

    Deterministic for an integer seed. For repeated calls build one :class:`TrajectorySampler`
    (it draws its random parameters once).
    """
    return TrajectorySampler(cfg, seed_or_rng).sample(speed_mps, curvature_1pm)
