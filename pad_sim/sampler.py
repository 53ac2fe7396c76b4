"""The NMP trajectory sampler: straight lines, circles and clothoids x speed profiles.

Every candidate starts at the ego-frame origin with the ego's current speed and (for the circle
anchor, clothoids and lane changes) its current curvature ``kappa0``, and is returned as
``(x, y, heading)`` waypoints at :data:`~pad_sim.conventions.PLAN_TIMES_S`, columns
:class:`~pad_sim.conventions.Waypoint`. Batches are ``(N, T, 3)`` float64 arrays.

Frames (:mod:`pad_sim.bicycle`): on highway-env's kinematic bicycle the box centre does not move
along the body heading but at the slip angle ``asin(kappa L / 2)`` from it, less half the turn of
one Euler step (``v kappa dt / 2``): :func:`pad_sim.bicycle.travel_slip`. The steering is set at
once, so a path whose first curvature is ``kappa(0)`` starts along
``beta0 = travel_slip(kappa(0), v0)`` from the body heading (``kappa(0)`` is the ego's curvature
for the circle anchor, clothoids and lane changes: its current direction of travel), and the
waypoint heading is the body heading there: the path's tangent minus ``travel_slip`` of the
curvature and speed at that point. (Plans that start along the body heading instead are
executed rotated by ``beta0``: 0.1 rad on a 20 m ring at 10 m/s.) Paths are first built in the
frame of their start direction and then rotated by ``beta0``.

Path families (curvature ``kappa`` as a function of arc length ``s``):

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

Limits by the speed at each point: a candidate's curvature is ``kappa0 a(s) + k g(s)`` with a
fixed shape ``g`` and a sampled ``k``. The constraints ``|kappa(s)| <= min(max_curvature,
max_lat_accel / v(s)^2)`` at 31 points evenly spaced in arc length (and at a lane change's
knots), ``v(s)`` the candidate's own speed there, bound ``k`` to an interval; the sampled
``u in [-1, 1]`` is placed across it (lane changes clip the ``k`` that reaches their offset to
it). A braking candidate may therefore tighten its curve as it slows (a clothoid), while a
circle is bounded by its fastest point. The ego's current curvature is a state, not a choice:
it is only clipped to ``max_curvature``; where it leaves no ``k`` within the limits (a tight
curve and an accelerating profile), the candidate takes the least violating ``k`` and is marked
in ``within_limits``.

Everything is vectorised over candidates; the only Python loops run over the (at most four)
clothoid pieces of a lane change. Random draws are made once per :class:`TrajectorySampler`
(deterministic for a seed) and rescaled to the ego's state at every call, so a sampler with
finer ``times_s`` ending at the same horizon gives the same candidates at finer times.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
from scipy.special import fresnel

from pad_sim.bicycle import VEHICLE_LENGTH_M, slip_from_curvature, travel_slip
from pad_sim.conventions import PLAN_TIMES_S, Waypoint

__all__ = [
    "Family",
    "SampledTrajectories",
    "SamplerConfig",
    "TrajectorySampler",
    "circle_plan",
    "clothoid_local",
    "ego_motion",
    "piecewise_clothoid",
    "sample_trajectories",
    "speed_at_arclength",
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
_LIMIT_POINTS = 31
"""Points (evenly in arc length over the horizon, ends included) at which each candidate's
curvature is held within its limits (lane changes: also at their knots)."""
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
    max_lat_accel_mps2: float = 6.0
    """Largest lateral acceleration v^2 |kappa| at any point of a candidate [m/s^2]: above what
    the expert drivers use (peaks of 4.4 - 4.5 m/s^2 on the roundabout ring: 0.05 1/m at about
    9.5 m/s; dev seeds 500-502), below tyre limits (~8)."""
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
    sim_dt_s: float = 0.1
    """Euler step of the simulation that executes the plans (PAD-v0's 1 / sim_hz) [s]: sets the
    direction of travel (:func:`pad_sim.bicycle.travel_slip`)."""

    def __post_init__(self) -> None:
        if isinstance(self.num_samples, bool) or not isinstance(self.num_samples, int | np.integer):
            raise ValueError(f"SamplerConfig.num_samples must be an int, got {self.num_samples!r}")
        min_n = NUM_ANCHORS + 1 if self.include_anchors else 1
        if self.num_samples < min_n:
            raise ValueError(
                f"SamplerConfig.num_samples must be >= {min_n}, got {self.num_samples}"
            )
        for name in ("max_speed_mps", "max_accel_mps2", "max_decel_mps2", "max_curvature_1pm",
                     "max_lat_accel_mps2", "sim_dt_s"):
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
    curvature_1pm: np.ndarray
    """``(N, T)`` curvature of the path at each waypoint [1/m]."""
    curvature_range_1pm: np.ndarray
    """``(N, 2)`` the range ``[lo, hi]`` the candidate's sampled curvature ``k`` (circle, clothoid
    end, lane change knot) could take within the limits at every check point (``[0, 0]`` where
    nothing is sampled)."""
    within_limits: np.ndarray
    """``(N,)`` bool: False where the ego's own curvature and the speed profile leave no ``k``
    within the limits (the candidate then takes the least violating one)."""
    tangent_rad: np.ndarray
    """``(N, T)`` direction of the path (of travel) at each waypoint, ego frame [rad]."""
    start_slip_rad: np.ndarray
    """``(N,)`` direction of travel at the origin, from the body heading [rad]: the path starts
    along it (:func:`pad_sim.bicycle.travel_slip` of the path's first curvature at the current
    speed: the ego's curvature for the circle anchor, clothoids and lane changes, the sampled
    one for circles, 0 for straight lines)."""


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

    def _lane_change_piece(self, s_end: np.ndarray) -> np.ndarray:
        """Arc length [m] of each of a lane change's four clothoid pieces ``(n_lane_change,)``."""
        blk = self._block[Family.LANE_CHANGE]
        return np.maximum(s_end[blk] * self._span[blk] / 4.0, 1e-9)

    def _families(self) -> np.ndarray:
        """Each candidate's curvature shape ``(N,)``: its :class:`Family`, with the circle anchor
        (anchor 2: a circle at the ego's curvature) as :data:`_EGO_CIRCLE`."""
        fam = self.family.copy()
        if self.cfg.include_anchors:
            fam[2] = _EGO_CIRCLE
        return fam

    def sample(self, speed_mps: float, curvature_1pm: float = 0.0) -> np.ndarray:
        """``(N, T, 3)`` float64 candidates for the ego's current speed and curvature."""
        return self.sample_detailed(speed_mps, curvature_1pm).poses

    def sample_detailed(self, speed_mps: float, curvature_1pm: float = 0.0, *,
                        length_m: float = VEHICLE_LENGTH_M) -> SampledTrajectories:
        """Like :meth:`sample`, with the arc lengths, speeds, curvatures and limits of every
        candidate.

        Args:
            speed_mps: current ego speed [m/s]; negative values are treated as 0 (no reversing).
            curvature_1pm: current curvature of the ego's path [1/m], + = turning left (clipped to
                ``max_curvature_1pm``, the steering limit, but not to the lateral-acceleration
                limit: it is the state the ego is in).
            length_m: the ego's length, the bicycle's axle distance (sets the slip angle).
        """
        cfg = self.cfg
        v0 = float(speed_mps)
        k0 = float(curvature_1pm)
        if not (np.isfinite(v0) and np.isfinite(k0)):
            raise ValueError(f"speed_mps and curvature_1pm must be finite, got {v0}, {k0}")
        v0 = max(v0, 0.0)
        k0 = float(np.clip(k0, -cfg.max_curvature_1pm, cfg.max_curvature_1pm))
        n = cfg.num_samples
        s, v = speed_profile(v0, self._accel, cfg.max_speed_mps, self.times_s)  # (N, T)
        s_end = s[:, -1]
        # Where each candidate's curvature is checked against its limit: evenly in arc length,
        # plus the lane-change knots (set below); the same points whatever times_s is.
        frac = np.linspace(0.0, 1.0, _LIMIT_POINTS)
        s_chk = s_end[:, None] * frac[None, :]  # (N, P)

        # kappa(s) = k0 a(s) + k g(s): a(s) carries the ego's curvature, g(s) the sampled shape
        a_t, g_t = np.zeros_like(s), np.zeros_like(s)  # at the waypoints
        a_c, g_c = np.zeros_like(s_chk), np.zeros_like(s_chk)  # at the check points
        u = self._u_curv.copy()  # sampled k as a fraction of its limit, per candidate
        shaped = np.zeros(n, dtype=bool)  # candidates whose k is sampled (and limited)
        if cfg.include_anchors:  # anchor 2: circle at the ego's curvature
            a_t[2], a_c[2] = 1.0, 1.0
        blk = self._block[Family.CIRCLE]
        g_t[blk], g_c[blk] = 1.0, 1.0
        shaped[blk] = True
        blk = self._block[Family.CLOTHOID]  # k0 -> k at the horizon's arc length
        with np.errstate(divide="ignore", invalid="ignore"):
            f_t = np.where(s_end[blk, None] > 0, s[blk] / s_end[blk, None], 0.0)
        a_t[blk], g_t[blk] = 1.0 - f_t, f_t
        a_c[blk], g_c[blk] = 1.0 - frac, frac
        shaped[blk] = True
        blk = self._block[Family.LANE_CHANGE]  # knots k0 -> k -> 0 -> -k -> 0
        piece = self._lane_change_piece(s_end)  # (n,)
        knot_s = piece[:, None] * self._knot_steps[None, :]
        s_chk_lc = np.concatenate([s_chk[blk], knot_s], axis=1)
        a_t[blk], g_t[blk] = _lane_change_shape(s[blk], piece)
        a_lc, g_lc = _lane_change_shape(s_chk_lc, piece)
        shaped[blk] = True

        # the range of k keeping |kappa(s)| <= min(max_curvature, max_lat_accel / v(s)^2): at
        # each check point -lim - k0 a <= k g <= lim - k0 a, intersected over the points
        k_lo, k_hi = np.full(n, -np.inf), np.full(n, np.inf)
        rest = np.ones(n, dtype=bool)
        rest[blk] = False
        groups = ((rest, s_chk[rest], a_c[rest], g_c[rest]), (blk, s_chk_lc, a_lc, g_lc))
        for sel, s_pts, a_pts, g_pts in groups:
            v_pts = speed_at_arclength(v0, self._accel[sel], cfg.max_speed_mps, s_pts)
            lim = np.minimum(cfg.max_curvature_1pm,
                             cfg.max_lat_accel_mps2 / np.maximum(v_pts * v_pts, 1e-12))
            shape = np.abs(g_pts) > 1e-12
            with np.errstate(divide="ignore", invalid="ignore"):
                one = np.where(shape, (lim - k0 * a_pts) / g_pts, np.inf)
                two = np.where(shape, (-lim - k0 * a_pts) / g_pts, -np.inf)
            hi = np.where(g_pts > 0, one, np.where(shape, two, np.inf))
            lo = np.where(g_pts > 0, two, np.where(shape, one, -np.inf))
            if hi.shape[1]:
                k_hi[sel], k_lo[sel] = hi.min(1), lo.max(1)
        k_hi = np.minimum(k_hi, cfg.max_curvature_1pm)
        k_lo = np.maximum(k_lo, -cfg.max_curvature_1pm)
        feasible = k_lo <= k_hi
        # where the ego's own curvature leaves no k within the limits, the least violating one
        mid = np.where(feasible, 0.0, 0.5 * (k_lo + k_hi))
        k_lo, k_hi = np.where(feasible, k_lo, mid), np.where(feasible, k_hi, mid)
        k_lo, k_hi = np.where(shaped, k_lo, 0.0), np.where(shaped, k_hi, 0.0)
        k = k_lo + 0.5 * (u + 1.0) * (k_hi - k_lo)  # u in [-1, 1] across the range
        lc = self._block[Family.LANE_CHANGE]
        if lc.stop > lc.start:  # the knot curvature that reaches the offset (small angles)
            wanted = self._offset[lc] / (2.0 * piece * piece)
            k[lc] = np.clip(wanted, k_lo[lc], k_hi[lc])
        kappa = k0 * a_t + k[:, None] * g_t  # (N, T) curvature at the waypoints

        poses = np.zeros(s.shape + (3,))  # in the frame of the direction of travel
        poses[..., Waypoint.X] = s  # straight lines (anchors 0-1 and the straight block)
        arcs = np.zeros(n, dtype=bool)
        arcs[self._block[Family.CIRCLE]] = True
        if cfg.include_anchors:
            arcs[2] = True
        kc = kappa[arcs, :1]  # constant along a circle
        x, y = _arc(s[arcs], kc)
        poses[arcs, :, Waypoint.X], poses[arcs, :, Waypoint.Y] = x, y
        poses[arcs, :, Waypoint.HEADING] = kc * s[arcs]

        blk = self._block[Family.CLOTHOID]
        if blk.stop > blk.start:
            sc = s[blk]
            kc0 = np.full((sc.shape[0], 1), k0)
            with np.errstate(divide="ignore", invalid="ignore"):
                c = np.where(s_end[blk, None] > 0, (k[blk, None] - kc0) / s_end[blk, None], 0.0)
            p = _pieces(kc0, c)
            if p["any_small"]:
                p = {key: np.broadcast_to(val, sc.shape) if isinstance(val, np.ndarray) else val
                     for key, val in p.items()}
            x, y = _eval(sc, p)
            poses[blk, :, Waypoint.X] = x
            poses[blk, :, Waypoint.Y] = y
            poses[blk, :, Waypoint.HEADING] = kc0 * sc + 0.5 * c * sc * sc

        if lc.stop > lc.start:
            knot_k = np.stack([np.full(lc.stop - lc.start, k0), k[lc], np.zeros_like(k[lc]),
                               -k[lc], np.zeros_like(k[lc])], axis=1)
            poses[lc] = piecewise_clothoid(s[lc], knot_s, knot_k)

        # Into the ego (body) frame: each path starts along the direction of travel that its
        # first curvature gives (the steering is set at once), and the body heading lags the
        # path's tangent by the travel slip of the curvature and speed there.
        kappa_start = k.copy()  # circles start at their curvature, straight lines at 0 (k = 0)
        kappa_start[self._block[Family.CLOTHOID]] = k0
        kappa_start[lc] = k0
        if cfg.include_anchors:
            kappa_start[2] = k0
        beta0 = travel_slip(kappa_start, v0, cfg.sim_dt_s, length_m)  # (N,)
        cb, sb = np.cos(beta0)[:, None], np.sin(beta0)[:, None]
        x, y = poses[..., Waypoint.X].copy(), poses[..., Waypoint.Y].copy()
        poses[..., Waypoint.X] = cb * x - sb * y
        poses[..., Waypoint.Y] = sb * x + cb * y
        tangent = poses[..., Waypoint.HEADING] + beta0[:, None]
        slip = body_slip(s, s_end, k0, k, self._lane_change_piece(s_end), self._families(),
                         length_m) - 0.5 * v * kappa * cfg.sim_dt_s
        poses[..., Waypoint.HEADING] = tangent - slip

        return SampledTrajectories(
            poses=poses, arclength_m=s, speed_mps=v, accel_mps2=self._accel.copy(),
            family=self.family.copy(), curvature_1pm=kappa,
            curvature_range_1pm=np.stack([k_lo, k_hi], 1), within_limits=feasible | ~shaped,
            tangent_rad=tangent, start_slip_rad=beta0,
        )


_EGO_CIRCLE = -1
"""Curvature shape of the circle anchor (constant at the ego's curvature), in :func:`body_slip`."""
_LAG_STEPS = 8
"""Steps of :func:`body_slip`'s integration over the stretch where a candidate's curvature
changes: a clothoid's whole length, a lane change's four pieces (2 steps per piece, so the
pieces' knots are grid points; a multiple of 4). Within 1e-3 rad of RK4 on every candidate of
eight ego states from 0 to 30 m/s (3e-3 with the 61 uniform points it replaced)."""


def body_slip(s: np.ndarray, s_end: np.ndarray, k0: float, k: np.ndarray, piece: np.ndarray,
              families: np.ndarray, length_m: float = VEHICLE_LENGTH_M) -> np.ndarray:
    """Continuous slip ``(N, T)`` [rad] (from the body heading to the path's tangent) at arc
    lengths ``s (N, T)`` of paths whose curvature is ``kappa(s) = k0 a(s) + k g(s)``.

    On the bicycle the body turns by ``(2 / L) sin(slip)`` per metre travelled while the path's
    tangent turns by ``kappa``, so the slip obeys ``d slip / ds = kappa - (2 / L) sin(slip)``: it
    relaxes towards its steady value ``asin(kappa L / 2)`` over about ``L / 2`` of travel. Where
    the curvature changes over a shorter distance (a clothoid or a lane change while stopping)
    the steering swings the direction of travel, not the body: the steady value alone would
    turn the body by up to 0.5 rad without moving.

    From ``slip(0) = asin(kappa(0) L / 2)``: lines and circles keep that steady slip (their
    curvature is constant). Clothoids and lane changes are integrated over :data:`_LAG_STEPS`
    steps of the stretch where their curvature changes (linear within each step), linearised
    about the slip at each step's start and solved exactly for the curvature's linear change,
    also between the steps' ends. A lane change's straight tail after its four pieces relaxes
    in closed form, ``tan(slip / 2)`` falling as ``exp(-2 s / L)``.

    Args:
        s: arc lengths where the slip is wanted (``0 <= s <= s_end``).
        s_end: ``(N,)`` each path's length.
        k0, k: the ego's curvature and each candidate's sampled ``k (N,)`` [1/m].
        piece: ``(n,)`` a lane change's piece length, for the ``LANE_CHANGE`` candidates in order.
        families: ``(N,)`` the :class:`Family` of each candidate (``_EGO_CIRCLE``: constant
            ``k0``).
    """
    k = np.asarray(k, dtype=np.float64)
    out = np.empty(np.shape(s))
    steady = np.where(families == _EGO_CIRCLE, k0, np.where(families == Family.STRAIGHT, 0.0, k))
    out[:] = slip_from_curvature(steady, length_m)[:, None]  # lines and circles
    clo, lc = families == Family.CLOTHOID, families == Family.LANE_CHANGE
    rows = np.flatnonzero(clo | lc)
    if not len(rows):
        return out
    is_lc = lc[rows]
    stretch = s_end[rows].astype(np.float64)  # where the curvature changes
    stretch[is_lc] = 4.0 * piece
    frac = np.linspace(0.0, 1.0, _LAG_STEPS + 1)
    grid = stretch[:, None] * frac[None, :]  # (M, P)
    a = np.repeat(1.0 - frac[None, :], len(rows), axis=0)  # clothoids: k0 -> k linearly
    g = np.repeat(frac[None, :], len(rows), axis=0)
    if is_lc.any():
        a[is_lc], g[is_lc] = _lane_change_shape(grid[is_lc], piece)
    kappa = k0 * a + k[rows, None] * g  # (M, P)
    slip = np.empty_like(kappa)
    slip[:, 0] = slip_from_curvature(kappa[:, 0], length_m)

    def advance(b: np.ndarray, kappa_a: np.ndarray, kappa_b: np.ndarray, h: np.ndarray,
                d: np.ndarray) -> np.ndarray:
        # linearised about the slip b at a step's start: b' = kappa - c - r b, kappa linear
        # from kappa_a to kappa_b over the step of length h, so b relaxes (rate r) towards a
        # target that moves linearly; solved exactly at distance d into the step
        cos_b = np.cos(b)
        r = (2.0 / length_m) * cos_b
        c = (2.0 / length_m) * (np.sin(b) - b * cos_b)
        t0, t1 = (kappa_a - c) / r, (kappa_b - c) / r
        moving = h > 0
        lag = np.where(moving, (t1 - t0) / (h * r), 0.0)  # steady lag behind the target
        target = t0 + np.where(moving, (t1 - t0) * d / h, 0.0)
        return target - lag + (b - t0 + lag) * np.exp(-r * d)

    h = grid[:, 1]  # (M,) uniform spacing per path
    with np.errstate(divide="ignore", invalid="ignore"):
        for i in range(_LAG_STEPS):
            slip[:, i + 1] = advance(slip[:, i], kappa[:, i], kappa[:, i + 1], h, h)
        sr = np.asarray(s, dtype=np.float64)[rows]
        u = np.where(h[:, None] > 0, sr / h[:, None], 0.0)
        i0 = np.clip(np.floor(u).astype(np.intp), 0, _LAG_STEPS - 1)
        m = np.arange(len(rows))[:, None]
        d = np.clip(sr - i0 * h[:, None], 0.0, h[:, None])
        got = advance(slip[m, i0], kappa[m, i0], kappa[m, i0 + 1], h[:, None], d)
    tail = sr - stretch[:, None]  # a lane change's straight tail (clothoids have none)
    relaxed = 2.0 * np.arctan(np.tan(0.5 * slip[:, -1:]) * np.exp(-(2.0 / length_m)
                                                                  * np.maximum(tail, 0.0)))
    out[rows] = np.where(tail > 0, relaxed, got)
    return out


def _lane_change_shape(s: np.ndarray, piece: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(a, g)`` of a lane change's curvature ``k0 a(s) + k g(s)`` at arc lengths ``s (n, P)``:
    ``a`` falls from 1 to 0 over the first piece, ``g`` runs 0 -> 1 -> 0 -> -1 -> 0 over the four
    pieces of length ``piece (n,)`` and stays 0 after."""
    u = s / piece[:, None]  # arc length in pieces
    a = np.clip(1.0 - u, 0.0, 1.0)
    g = np.interp(u, np.arange(5.0), np.array([0.0, 1.0, 0.0, -1.0, 0.0]))
    return a, g


def speed_at_arclength(speed_mps: float, accel_mps2: np.ndarray, max_speed_mps: float,
                       s: np.ndarray) -> np.ndarray:
    """Speed [m/s] of the profiles of :func:`speed_profile` once they have covered ``s`` metres.

    Args:
        speed_mps: current speed (>= 0).
        accel_mps2: ``(N,)`` accelerations.
        max_speed_mps: speed cap of accelerating profiles (the current speed if higher).
        s: ``(N, P)`` arc lengths [m] (>= 0).

    ``v^2 = v0^2 + 2 a s`` until the profile stops or reaches the cap; then 0 or the cap.
    """
    a = np.asarray(accel_mps2, dtype=np.float64)[:, None]
    v0 = float(speed_mps)
    v_cap = max(float(max_speed_mps), v0)
    v2 = np.maximum(v0 * v0 + 2.0 * a * np.asarray(s, dtype=np.float64), 0.0)
    return np.minimum(np.sqrt(v2), v_cap)


def ego_motion(info: dict[str, Any]) -> tuple[float, float]:
    """``(speed [m/s], curvature [1/m])`` of the ego from a PAD-v0 ``info``: the state every
    candidate starts from (``ego_speed_mps``; ``ego_curvature_1pm``, 0 when absent)."""
    return float(info["ego_speed_mps"]), float(info.get("ego_curvature_1pm", 0.0))


def circle_plan(speed_mps: float, curvature_1pm: float, travel_heading_rad: float = 0.0, *,
                sim_dt_s: float = 0.1, length_m: float = VEHICLE_LENGTH_M,
                times_s: np.ndarray | None = None) -> np.ndarray:
    """A PAD-v0 plan ``(T, 3)`` (ego frame; columns :class:`~pad_sim.conventions.Waypoint`) that
    drives a circle of curvature ``curvature_1pm`` [1/m] (+ = left) at a constant
    ``speed_mps`` for ``times_s`` (default :data:`~pad_sim.conventions.PLAN_TIMES_S`).

    The path is the ego centre's: it starts at the origin along ``travel_heading_rad``, the
    ego's direction of travel in its own frame (PAD-v0's ``info["ego_travel_heading_rad"]``,
    the slip angle); 0, the body heading, is right only for an ego driving straight. The
    tracker realises a circle started along the body heading on a curve with much less turn
    (63% of the heading change at 10 m/s, re-planned every 0.5 s; tests/envs/
    test_action_contract.py). Headings are the body's, as the sampler's: the path's tangent
    minus :func:`pad_sim.bicycle.travel_slip` of the curvature and speed (the tracker reads
    only the positions). ``circle_plan(v, k, travel_slip(k, v, dt))`` is the sampler's circle
    anchor (candidate 2 of ``TrajectorySampler(...).sample(v, k)``)."""
    v, k, theta = float(speed_mps), float(curvature_1pm), float(travel_heading_rad)
    if not (np.isfinite(v) and np.isfinite(k) and np.isfinite(theta)) or v < 0:
        raise ValueError("circle_plan: speed_mps must be finite and >= 0, curvature_1pm and "
                         f"travel_heading_rad finite; got {v}, {k}, {theta}")
    t = np.asarray(PLAN_TIMES_S if times_s is None else times_s, dtype=np.float64)
    s = v * t
    x, y = _arc(s, np.full_like(s, k))
    c, sn = np.cos(theta), np.sin(theta)
    out = np.empty((len(t), 3))
    out[:, Waypoint.X] = c * x - sn * y
    out[:, Waypoint.Y] = sn * x + c * y
    out[:, Waypoint.HEADING] = theta + k * s - travel_slip(k, v, sim_dt_s, length_m)
    return out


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
