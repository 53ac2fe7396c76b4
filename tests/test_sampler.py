"""Sampler: analytic paths, Fresnel clothoids vs independent integration, limits, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pad_sim import bicycle
from pad_sim.conventions import PLAN_DT_S, PLAN_STEPS, PLAN_TIMES_S, Waypoint
from pad_sim.sampler import (
    NUM_ANCHORS,
    Family,
    SamplerConfig,
    TrajectorySampler,
    clothoid_local,
    piecewise_clothoid,
    sample_trajectories,
    speed_profile,
    trajectory_arclength,
)


def _travel(d):
    """Poses of sampled candidates in the frame of the direction of travel at the origin, with the
    path's tangent as heading: the frame the path families are defined in."""
    b = d.start_slip_rad[:, None]
    c, s = np.cos(-b), np.sin(-b)
    x, y = d.poses[..., 0], d.poses[..., 1]
    return np.stack([c * x - s * y, s * x + c * y, d.tangent_rad - b], -1)


def _integrate(s_end: float, kappa0: float, c: float, s_eval: np.ndarray) -> np.ndarray:
    """Independent reference: integrate (cos theta, sin theta) with theta = k0 s + c s^2 / 2."""

    def rhs(s, _):
        th = kappa0 * s + 0.5 * c * s * s
        return [np.cos(th), np.sin(th)]

    sol = solve_ivp(rhs, (0.0, s_end), [0.0, 0.0], t_eval=s_eval, rtol=1e-12, atol=1e-12,
                    method="DOP853")
    return sol.y.T  # (len, 2)


@pytest.mark.parametrize(
    ("kappa0", "c"),
    [(0.0, 0.01), (0.05, -0.003), (-0.1, 0.004), (0.2, -0.02), (0.1, 0.0), (0.0, 0.0),
     (0.1, 1e-12), (-0.15, -3e-9), (0.2, 2e-8), (1e-4, 1e-5)],
)
def test_clothoid_matches_numerical_integration(kappa0, c):
    s = np.linspace(0.0, 80.0, 17)
    x, y, th = clothoid_local(s, kappa0, c)
    ref = _integrate(80.0, kappa0, c, s)
    np.testing.assert_allclose(x, ref[:, 0], atol=1e-7)
    np.testing.assert_allclose(y, ref[:, 1], atol=1e-7)
    np.testing.assert_allclose(th, kappa0 * s + 0.5 * c * s * s, atol=1e-12)


def test_clothoid_mirror_symmetry():
    s = np.linspace(0, 50, 11)
    x1, y1, t1 = clothoid_local(s, 0.03, 0.002)
    x2, y2, t2 = clothoid_local(s, -0.03, -0.002)
    np.testing.assert_allclose(x1, x2, atol=1e-12)
    np.testing.assert_allclose(y1, -y2, atol=1e-12)
    np.testing.assert_allclose(t1, -t2, atol=1e-12)


def test_piecewise_clothoid_matches_integration_of_its_curvature():
    knot_s = np.array([[0.0, 10.0, 25.0, 30.0, 45.0]])
    knot_k = np.array([[0.02, 0.08, -0.03, -0.03, 0.0]])
    s = np.linspace(0.0, 60.0, 13)[None]
    out = piecewise_clothoid(s, knot_s, knot_k)[0]

    def rhs(u, z):
        return [np.cos(z[2]), np.sin(z[2]), np.interp(u, knot_s[0], knot_k[0])]

    sol = solve_ivp(rhs, (0, 60.0), [0, 0, 0], t_eval=s[0], rtol=1e-11, atol=1e-11,
                    method="DOP853", max_step=0.5)
    np.testing.assert_allclose(out, sol.y.T, atol=1e-6)


def test_speed_profile_constant_accel_stop_and_cap():
    t = PLAN_TIMES_S
    s, v = speed_profile(10.0, np.array([0.0, 2.0, -4.0, 5.0]), 15.0, t)
    np.testing.assert_allclose(s[0], 10.0 * t)
    np.testing.assert_allclose(s[1, :5], (10.0 * t + t * t)[:5])  # capped at 15 m/s from 2.5 s
    t_cap = 2.5  # 10 + 2 * 2.5 = 15
    assert np.allclose(v[1], np.minimum(10 + 2 * t, 15))
    np.testing.assert_allclose(s[1, -1], 10 * t_cap + t_cap**2 + 15 * (3.0 - t_cap))
    np.testing.assert_allclose(s[2], np.where(t < 2.5, 10 * t - 2 * t * t, 12.5))  # stops at 12.5 m
    assert (v[2] >= 0).all() and v[2, -1] == 0.0
    np.testing.assert_allclose(s[3], np.where(t < 1.0, 10 * t + 2.5 * t * t, 12.5 + 15 * (t - 1)))


def test_straight_anchor_is_x_equals_vt_and_brake_anchor_stops():
    cfg = SamplerConfig(num_samples=50)
    d = TrajectorySampler(cfg, 0).sample_detailed(12.0, 0.02)
    assert d.poses.shape == (50, PLAN_STEPS, 3) and d.poses.dtype == np.float64
    p = _travel(d)
    np.testing.assert_allclose(p[0, :, Waypoint.X], 12.0 * PLAN_TIMES_S)
    np.testing.assert_allclose(p[0, :, 1:], 0.0, atol=1e-12)
    stop = 12.0**2 / (2 * cfg.max_decel_mps2)
    np.testing.assert_allclose(p[1, -1, Waypoint.X], stop)
    # anchor 2: circle at the ego's curvature; its body heading turns by kappa s
    np.testing.assert_allclose(p[2, :, Waypoint.HEADING], 0.02 * 12.0 * PLAN_TIMES_S)
    np.testing.assert_allclose(d.poses[2, :, Waypoint.HEADING], 0.02 * 12.0 * PLAN_TIMES_S)
    # ... not clipped where the ego's curvature breaks the lateral-acceleration limit: it is the
    # state the ego is in (0.05 * 144 > 4 m/s^2)
    d = TrajectorySampler(cfg, 0).sample_detailed(12.0, 0.05)
    np.testing.assert_allclose(d.poses[2, :, Waypoint.HEADING], 0.05 * 12.0 * PLAN_TIMES_S)


def test_straight_family_has_x_equal_integrated_speed():
    cfg = SamplerConfig(num_samples=40, frac_straight=1.0, frac_circle=0.0, frac_clothoid=0.0,
                        frac_lane_change=0.0, include_anchors=False)
    d = TrajectorySampler(cfg, 3).sample_detailed(8.0)
    assert (d.family == Family.STRAIGHT).all() and (d.start_slip_rad == 0.0).all()
    np.testing.assert_allclose(d.poses[..., 0], d.arclength_m)
    np.testing.assert_allclose(d.poses[..., 1:], 0.0)
    a = d.accel_mps2[:, None]
    t = PLAN_TIMES_S[None]
    tt = np.where(a < 0, np.minimum(t, 8.0 / np.abs(a)), t)  # 35 m/s cap not reached in 3 s
    expect = 8.0 * tt + 0.5 * a * tt * tt
    np.testing.assert_allclose(d.poses[..., 0], expect, rtol=1e-12, atol=1e-12)


def test_circles_lie_on_their_circle_with_heading_s_kappa():
    cfg = SamplerConfig(num_samples=200, frac_straight=0.0, frac_circle=1.0, frac_clothoid=0.0,
                        frac_lane_change=0.0, include_anchors=False)
    d = TrajectorySampler(cfg, 1).sample_detailed(6.0)
    assert (d.family == Family.CIRCLE).all()
    s = d.arclength_m
    heading = d.tangent_rad - d.start_slip_rad[:, None]
    kappa = heading[:, -1] / s[:, -1]
    np.testing.assert_allclose(heading, kappa[:, None] * s, atol=1e-12)
    np.testing.assert_allclose(d.curvature_1pm, np.broadcast_to(kappa[:, None], s.shape))
    # the body lags the tangent by the travel slip
    np.testing.assert_allclose(d.start_slip_rad, bicycle.travel_slip(kappa, 6.0, 0.1))
    slip = bicycle.travel_slip(kappa[:, None], d.speed_mps, 0.1)
    np.testing.assert_allclose(d.poses[..., Waypoint.HEADING], d.tangent_rad - slip)
    p = _travel(d)
    ok = np.abs(kappa) > 1e-6
    r = 1.0 / kappa[ok]
    x, y = p[ok, :, 0], p[ok, :, 1]
    np.testing.assert_allclose(np.hypot(x, y - r[:, None]),
                               np.broadcast_to(np.abs(r)[:, None], x.shape), rtol=1e-10)


def test_clothoid_family_starts_at_ego_curvature():
    cfg = SamplerConfig(num_samples=100, frac_straight=0.0, frac_circle=0.0, frac_clothoid=1.0,
                        frac_lane_change=0.0, include_anchors=False)
    k0 = 0.01
    d = TrajectorySampler(cfg, 2).sample_detailed(10.0, k0)
    s = d.arclength_m
    p = _travel(d)
    th = p[..., 2]
    # theta = k0 s + c s^2 / 2 -> theta / s - k0 is linear in s through the origin
    c_est = 2 * (th[:, -1] / s[:, -1] - k0) / s[:, -1]
    np.testing.assert_allclose(th, k0 * s + 0.5 * c_est[:, None] * s * s, atol=1e-9)
    for i in range(0, 100, 25):
        ref = _integrate(s[i, -1], k0, c_est[i], s[i])
        np.testing.assert_allclose(p[i, :, :2], ref, atol=1e-6)


def test_lane_change_reaches_offset_and_straightens():
    cfg = SamplerConfig(num_samples=300, frac_straight=0.0, frac_circle=0.0, frac_clothoid=0.0,
                        frac_lane_change=1.0, include_anchors=False, lane_change_span=(1.0, 1.0),
                        lane_change_jitter_m=0.0, lane_change_offsets_m=(3.5,))
    d = TrajectorySampler(cfg, 4).sample_detailed(10.0)
    assert (d.family == Family.LANE_CHANGE).all()
    final = d.poses[:, -1]
    np.testing.assert_allclose(d.tangent_rad[:, -1], 0.0, atol=1e-9)  # the path ends parallel
    assert np.abs(final[:, Waypoint.HEADING]).max() < 0.1  # the body still lags it a little
    assert (d.poses[..., Waypoint.Y] >= -1e-9).all()  # to the left only
    piece = d.arclength_m[:, -1] / 4
    k_needed = 3.5 / (2 * piece**2)
    unclipped = k_needed < d.curvature_range_1pm[:, 1] - 1e-12
    assert unclipped.sum() > 10
    np.testing.assert_allclose(final[unclipped, Waypoint.Y], 3.5, rtol=0.05)  # small-angle
    assert (final[~unclipped, Waypoint.Y] < 3.5).all()


def _check_limits(d, cfg, v0):
    s, v, p = d.arclength_m, d.speed_mps, d.poses
    assert (v >= 0).all() and (v <= max(cfg.max_speed_mps, v0) + 1e-9).all()
    ds = np.diff(np.concatenate([np.zeros((len(s), 1)), s], 1), axis=1)
    assert (ds >= -1e-12).all()  # never reversing
    # waypoints are consistent with the arc lengths: chord <= arc
    chord = np.diff(np.concatenate([np.zeros((len(s), 1, 2)), p[..., :2]], 1), axis=1)
    assert (np.linalg.norm(chord, axis=-1) <= ds + 1e-9).all()
    # speed changes between waypoints within the acceleration limits
    v_all = np.concatenate([np.full((len(v), 1), v0), v], 1)
    dv = np.diff(v_all, axis=1) / PLAN_DT_S
    assert (dv <= cfg.max_accel_mps2 + 1e-9).all() and (dv >= -cfg.max_decel_mps2 - 1e-9).all()
    # the path's mean curvature over each interval (from its tangent) is within the steering
    # limit, and the curvature at every waypoint within both limits at the waypoint's own speed
    # (checked at 31 points in arc length, so allow 5% between them); the circle anchor carries
    # the ego's own curvature, which is a state, not a choice
    th = np.concatenate([d.start_slip_rad[:, None], d.tangent_rad], 1)
    dth = np.abs(np.diff(th, axis=1))
    moving = ds > 1e-6
    kappa_mean = np.where(moving, dth / np.where(moving, ds, 1.0), 0.0)
    assert (kappa_mean <= cfg.max_curvature_1pm + 1e-9).all()
    kappa = np.abs(d.curvature_1pm)
    assert (kappa <= cfg.max_curvature_1pm + 1e-9).all()
    check = d.within_limits & (np.arange(len(v)) != 2)
    assert (v * v * kappa)[check].max() <= 1.05 * cfg.max_lat_accel_mps2 + 1e-6


@pytest.mark.parametrize(("v0", "k0"), [(0.0, 0.0), (0.3, 0.5), (4.0, -0.1), (15.0, 0.01),
                                        (30.0, -0.004), (40.0, 0.0)])
def test_limits_respected(v0, k0):
    cfg = SamplerConfig(num_samples=1000)
    d = TrajectorySampler(cfg, 7).sample_detailed(v0, k0)
    assert np.isfinite(d.poses).all()
    _check_limits(d, cfg, v0)
    fams, counts = np.unique(d.family[NUM_ANCHORS:], return_counts=True)
    assert dict(zip(fams.tolist(), counts.tolist(), strict=True)) == {
        int(f): n for f, n in cfg.family_counts().items() if n}


def test_negative_speed_never_reverses():
    d = TrajectorySampler(SamplerConfig(num_samples=100), 0).sample_detailed(-3.0, 0.0)
    assert (d.speed_mps >= 0).all() and (np.diff(d.arclength_m, axis=1) >= 0).all()
    assert (d.poses[..., 0] >= -1e-9).all()
    np.testing.assert_allclose(d.poses[d.accel_mps2 <= 0], 0.0, atol=1e-9)  # stays stopped


def test_deterministic_for_a_seed():
    cfg = SamplerConfig(num_samples=300)
    a = sample_trajectories(12.0, 0.01, cfg, 5)
    b = sample_trajectories(12.0, 0.01, cfg, 5)
    c = sample_trajectories(12.0, 0.01, cfg, 6)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[NUM_ANCHORS:], c[NUM_ANCHORS:])
    g1, g2 = np.random.default_rng(9), np.random.default_rng(9)
    np.testing.assert_array_equal(sample_trajectories(3.0, 0, cfg, g1),
                                  sample_trajectories(3.0, 0, cfg, g2))
    ts = TrajectorySampler(cfg, 5)
    np.testing.assert_array_equal(ts.sample(12.0, 0.01), a)
    np.testing.assert_array_equal(ts.sample(12.0, 0.01), a)  # repeated calls: same set


def test_num_samples_is_config():
    assert sample_trajectories(5.0, 0.0, SamplerConfig(num_samples=17)).shape == (17, 6, 3)
    assert sample_trajectories(5.0).shape == (SamplerConfig().num_samples, 6, 3)


def test_trajectory_arclength_straight():
    p = np.zeros((2, 3, 3))
    p[0, :, 0] = [1, 3, 6]
    p[1, :, 1] = [-2, -2, 0]
    np.testing.assert_allclose(trajectory_arclength(p), [[1, 3, 6], [2, 2, 4]])


@pytest.mark.parametrize(
    ("field", "value"),
    [("num_samples", 0), ("num_samples", 2.5), ("max_accel_mps2", -1.0), ("max_decel_mps2", 0.0),
     ("max_curvature_1pm", float("nan")), ("max_lat_accel_mps2", 0.0), ("max_speed_mps", -1.0),
     ("frac_circle", -0.1), ("frac_clothoid", 0.9), ("lane_change_span", (0.0, 1.0)),
     ("lane_change_jitter_m", -1.0), ("lane_change_offsets_m", ())],
)
def test_config_validation_names_the_field(field, value):
    pattern = field if field != "frac_clothoid" else r"frac_\* must sum"
    with pytest.raises(ValueError, match=pattern):
        dataclasses.replace(SamplerConfig(), **{field: value})


def test_non_finite_state_rejected():
    with pytest.raises(ValueError, match="finite"):
        TrajectorySampler(SamplerConfig(num_samples=10)).sample(float("nan"), 0.0)



@pytest.mark.parametrize(("v0", "k0"), [(0.46, 0.0), (3.0, 0.05), (10.0, 0.02), (25.0, 0.0)])
def test_body_heading_turns_no_faster_than_the_bicycle_can(v0, k0):
    # the body turns by (2 / L) sin(slip) <= max_curvature per metre travelled; only the Euler
    # steps' half-step term (-v kappa dt / 2, a chord offset) may change without travel. The old
    # steady-state headings turned the body by up to 28 rad per metre while stopping (dev
    # intersection 508: a clothoid stopping in 0.12 m swung the box's corner 0.48 rad clear)
    cfg = SamplerConfig()
    d = TrajectorySampler(cfg, 0).sample_detailed(v0, k0)
    euler = 0.5 * d.speed_mps * d.curvature_1pm * cfg.sim_dt_s
    body = d.poses[..., Waypoint.HEADING] - euler  # tangent - continuous slip
    k_start = np.where(d.family == Family.STRAIGHT, 0.0,
                       np.where(d.family == Family.CIRCLE, d.curvature_1pm[:, 0], k0))
    start = -0.5 * v0 * k_start * cfg.sim_dt_s  # the same at s = 0, where the heading is 0
    dpsi = np.abs(np.diff(np.concatenate([start[:, None], body], 1), axis=1))
    ds = np.diff(np.concatenate([np.zeros((len(body), 1)), d.arclength_m], 1), axis=1)
    assert (dpsi <= cfg.max_curvature_1pm * ds * 1.01 + 1e-6).all()


def _rk4_slip(kappa, s_end: float, at: np.ndarray, steps: int = 20000) -> np.ndarray:
    """``d slip / ds = kappa(s) - (2 / L) sin(slip)`` by RK4 from the steady slip at s = 0."""
    from pad_sim.bicycle import VEHICLE_LENGTH_M as L

    def f(x, b):
        return kappa(x) - (2.0 / L) * np.sin(b)

    h = s_end / steps
    b, out = np.arcsin(kappa(0.0) * L / 2), {}
    marks = np.round(at / h).astype(int)
    for step in range(steps + 1):
        out[step] = b
        x = step * h
        k1 = f(x, b)
        k2 = f(x + h / 2, b + h / 2 * k1)
        k3 = f(x + h / 2, b + h / 2 * k2)
        k4 = f(x + h, b + h * k3)
        b = b + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array([out[m] for m in marks])


def test_body_slip_matches_integrating_the_bicycle():
    # a clothoid that tightens within 2 m (stopping) and one that turns over 60 m
    from pad_sim.bicycle import VEHICLE_LENGTH_M as L
    from pad_sim.sampler import body_slip

    s_end, k0, k = np.array([2.0, 60.0]), 0.0, np.array([0.19, -0.05])
    s = s_end[:, None] * np.linspace(0.0, 1.0, 7)[None, :]
    got = body_slip(s, s_end, k0, k, np.zeros(0), np.full(2, Family.CLOTHOID), L)
    for i in range(2):
        ref = _rk4_slip(lambda x, i=i: k0 + (k[i] - k0) * x / s_end[i], s_end[i], s[i])
        np.testing.assert_allclose(got[i], ref, atol=2e-3)
    # over 2 m the path's tangent turns by 0.19 rad and the body by only 0.19 - slip = 0.04
    # (at most max_curvature per metre); the steady slip, asin(kappa L / 2) = 0.50 at the end,
    # would have turned the body 0.3 rad the other way
    body = 0.5 * k[0] * s_end[0] - got[0, -1]
    assert 0.0 < body < 0.2 * s_end[0]
    assert 0.5 * k[0] * s_end[0] - np.arcsin(k[0] * L / 2) < -0.3


def test_body_slip_of_lane_changes_and_circles_matches_integrating_the_bicycle():
    # lane changes from a turning ego (k0 != 0), short (stopping) and long, with a straight tail
    # after the four pieces; the circle and the line keep their steady slip
    from pad_sim.bicycle import VEHICLE_LENGTH_M as L
    from pad_sim.sampler import _lane_change_shape, body_slip

    k0 = 0.1
    s_end = np.array([3.0, 37.0, 80.0, 20.0, 20.0])
    k = np.array([-0.19, -0.028, 0.02, 0.05, 0.0])
    piece = np.array([0.4, 8.5, 8.0])  # 4 pieces: 1.6 of 3 m, 34 of 37 m, 32 of 80 m
    fam = np.array([Family.LANE_CHANGE] * 3 + [Family.CIRCLE, Family.STRAIGHT])
    s = s_end[:, None] * np.linspace(0.0, 1.0, 13)[None, :]
    got = body_slip(s, s_end, k0, k, piece, fam, L)
    for i in range(3):
        def kappa(x, i=i):
            a, g = _lane_change_shape(np.array([[x]]), piece[i:i + 1])
            return k0 * a[0, 0] + k[i] * g[0, 0]
        np.testing.assert_allclose(got[i], _rk4_slip(kappa, s_end[i], s[i], 4000), atol=1e-3)
    np.testing.assert_allclose(got[3], np.arcsin(0.05 * L / 2), atol=1e-12)
    np.testing.assert_allclose(got[4], 0.0, atol=1e-12)
