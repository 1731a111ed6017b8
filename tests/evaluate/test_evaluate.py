"""Tests of flexpath.evaluate: motion frame, Table 1 metrics, ISO 9283."""

from __future__ import annotations

import numpy as np
import pytest

from flexpath.conventions import CYCLE_S, N_JOINTS
from flexpath.evaluate.metrics import (
    ErrorStats,
    PathMetrics,
    band_split,
    error_stats,
    motion_direction,
    motion_frame,
    motion_mask,
    path_error,
    path_metrics,
    reduction,
)
from flexpath.evaluate.iso9283 import iso9283_path, plane_crossings
from flexpath.records import Record

T = CYCLE_S


# ---------------------------------------------------------------- helpers


def circle(n: int, *, r: float = 0.05, v: float = 0.5, lag_s: float = 0.0,
           center=(0.8, 0.1, 0.6), z_rate: float = 0.0) -> np.ndarray:
    """Horizontal CCW circle (helix if z_rate != 0) at constant speed v, m."""
    w = v / r
    t = np.arange(n) * T - lag_s
    c = np.asarray(center)
    return np.stack([c[0] + r * np.cos(w * t), c[1] + r * np.sin(w * t),
                     c[2] + z_rate * t], axis=1)


def resample(poly: np.ndarray, step: float) -> np.ndarray:
    """Points at constant arc-length spacing ``step`` along a dense polyline."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    q = np.arange(0.0, s[-1], step)
    return np.stack([np.interp(q, s, poly[:, i]) for i in range(3)], axis=1)


def pieces(*segments) -> np.ndarray:
    """Concatenate dense sample arrays of curve pieces."""
    return np.concatenate(segments, axis=0)


def arc(c, u, v, r, a0, a1, n=2000):
    """Dense arc c + r (cos a u + sin a v), a in [a0, a1]."""
    a = np.linspace(a0, a1, n)
    return np.asarray(c) + r * (np.cos(a)[:, None] * np.asarray(u) + np.sin(a)[:, None] * np.asarray(v))


def line(p0, p1, n=2000):
    return np.linspace(np.asarray(p0, float), np.asarray(p1, float), n)


def make_record(x_desired, x_motor, *, x_arm=None, x_external=None) -> Record:
    n = x_desired.shape[0]
    z = np.zeros((n, N_JOINTS))
    return Record(t=np.arange(n) * T, q_desired=z, q_command=z, q_motor=z,
                  x_desired=x_desired, x_motor=x_motor, x_arm=x_arm,
                  x_external=x_external, meta={"cycle_s": T})


def frame_steps(T_p: np.ndarray) -> np.ndarray:
    """Largest change of either row of T_p from one sample to the next."""
    return np.linalg.norm(np.diff(T_p, axis=0), axis=2).max(axis=1)


def check_orthonormal(T_p: np.ndarray, t: np.ndarray, tol: float = 1e-12) -> None:
    gram = np.einsum("kij,klj->kil", T_p, T_p)
    assert np.abs(gram - np.eye(2)).max() < tol
    assert np.abs(np.einsum("kij,kj->ki", T_p, t)).max() < tol


# ---------------------------------------------------------------- frame


def test_frame_on_helix_is_orthonormal_normal_and_continuous():
    r, v = 0.2, 0.8
    n = 600
    x = circle(n, r=r, v=v, z_rate=0.4)  # tangent ~27° above the horizontal
    T_p = motion_frame(x, T)
    t = motion_direction(x, T)
    # analytic tangent of the helix
    w = v / r
    ph = w * np.arange(n) * T
    t_exact = np.stack([-v * np.sin(ph), v * np.cos(ph), np.full(n, 0.4)], axis=1)
    t_exact /= np.linalg.norm(t_exact, axis=1)[:, None]
    inner = slice(1, -1)  # one-sided differences at the ends
    # central differences shrink the horizontal part by sinc(step): second order
    assert np.abs(t[inner] - t_exact[inner]).max() < 2e-4
    check_orthonormal(T_p, t)
    # convention: n1 is the horizontal normal e_z × t, i.e. points to the axis (inward)
    inward = -np.stack([np.cos(ph), np.sin(ph), np.zeros(n)], axis=1)
    assert np.abs(T_p[inner, 0] - inward[inner]).max() < 1e-12
    # continuity: the frame turns no faster than the tangent does
    dt = np.linalg.norm(np.diff(t_exact, axis=0), axis=1).max()
    assert frame_steps(T_p[inner]).max() < 1.5 * dt + 1e-12


def test_frame_on_horizontal_circle_n2_is_up():
    T_p = motion_frame(circle(300), T)
    assert np.allclose(T_p[:, 1], [0.0, 0.0, 1.0], atol=1e-12)


@pytest.mark.parametrize("turn", ["hairpin", "corner"])
def test_frame_continuous_through_vertical_segment(turn):
    R = 0.1
    a = line([0.0, 0.0, 0.0], [0.2, 0.0, 0.0])
    b = arc([0.2, 0.0, R], [0, 0, -1], [1, 0, 0], R, 0.0, np.pi / 2)  # +x → up
    c = line([0.2 + R, 0.0, R], [0.2 + R, 0.0, R + 0.2])  # vertical
    top = R + 0.2
    if turn == "hairpin":  # up → −x
        d = arc([0.2, 0.0, top], [1, 0, 0], [0, 0, 1], R, 0.0, np.pi / 2)
        e = line([0.2, 0.0, top + R], [0.0, 0.0, top + R])
    else:  # up → +y: the heading changes by 90° at the vertical
        d = arc([0.2 + R, R, top], [0, -1, 0], [0, 0, 1], R, 0.0, np.pi / 2)
        e = line([0.2 + R, R, top + R], [0.2 + R, R + 0.2, top + R])
    x = resample(pieces(a, b, c, d, e), 0.5 * 1e-3)  # 0.5 mm per cycle
    T_p = motion_frame(x, T)
    t = motion_direction(x, T)
    check_orthonormal(T_p, t)
    vertical = np.abs(t[:, 2]) > 0.999
    assert vertical.sum() > 100  # the path really has a vertical segment
    steps = frame_steps(T_p)
    if turn == "hairpin":
        # n1 = ±e_y stays normal to the plane of the path; the frame turns with t only
        assert np.abs(np.abs(T_p[:, 0, 1]) - 1.0).max() < 1e-9
        assert np.abs(T_p[:, 0] - T_p[0, 0]).max() < 1e-9
        dt = np.linalg.norm(np.diff(t, axis=0), axis=1).max()
        assert steps.max() < 1.5 * dt + 1e-9
    else:
        # the frame rotates inside the blend cone instead of jumping (a jump is >= 1)
        assert steps.max() < 0.1
    # the pure convention e_z × t would jump here; the first and last legs follow it
    assert np.allclose(T_p[0, 1], [0, 0, 1], atol=1e-9)
    assert np.abs(T_p[-1, 0, 2]) < 1e-9  # back to a horizontal n1


def test_frame_on_vertical_circle_keeps_n1_normal_to_its_plane():
    r, v = 0.15, 0.4
    n = int(2.5 * 2 * np.pi * r / v / T)  # 2.5 revolutions, 4-5 passes through the vertical
    ph = v / r * np.arange(n) * T
    x = np.stack([0.8 + r * np.sin(ph), np.full(n, 0.1), 0.7 - r * np.cos(ph)], axis=1)
    T_p = motion_frame(x, T)
    check_orthonormal(T_p, motion_direction(x, T))
    # the pure convention e_z × t flips between ±e_y at every vertical point
    assert np.allclose(T_p[:, 0], [0.0, 1.0, 0.0], atol=1e-12)
    # n2 = t × e_y is the inward radial direction all round
    inward = np.stack([-np.sin(ph), np.zeros(n), np.cos(ph)], axis=1)
    assert np.abs(T_p[1:-1, 1] - inward[1:-1]).max() < 1e-12


def test_frame_on_reversal_keeps_n2_up():
    n_move = 60
    out = np.arange(n_move)[:, None] * T * np.array([0.4, 0.0, 0.0])
    x = np.concatenate([out, np.repeat(out[-1:], 20, 0), out[::-1]])
    T_p = motion_frame(x, T)
    assert np.allclose(T_p[:, 1], [0.0, 0.0, 1.0])
    assert np.allclose(T_p[:n_move, 0], [0, 1, 0]) and np.allclose(T_p[-n_move + 1:, 0], [0, -1, 0])


def test_frame_vertical_only_path_and_start_in_cone():
    x = np.zeros((100, 3))
    x[:, 2] = np.arange(100) * T * 0.5
    T_p = motion_frame(x, T)
    t = np.array([0.0, 0.0, 1.0])
    assert np.allclose(T_p[:, 0], [0, 1, 0])  # fallback reference axis e_y
    assert np.allclose(T_p[:, 1], np.cross(t, [0, 1, 0]))
    # starts vertical, then turns horizontal: carried backwards from the first horizontal sample
    R = 0.1
    poly = pieces(line([0, 0, 0], [0, 0, 0.1]),
                  arc([R, 0, 0.1], [-1, 0, 0], [0, 0, 1], R, 0.0, np.pi / 2),
                  line([R, 0, 0.1 + R], [0.3, 0, 0.1 + R]))
    x = resample(poly, 0.5e-3)
    T_p = motion_frame(x, T)
    assert np.allclose(T_p[-1, 1], [0, 0, 1], atol=1e-9)  # convention sigma = +1 at the end
    assert frame_steps(T_p).max() < 0.05


def test_frame_holds_direction_at_rest_and_refuses_a_still_path():
    n_rest, n_move = 40, 100
    move = np.arange(1, n_move + 1)[:, None] * T * np.array([0.0, 0.3, 0.0])
    x = np.concatenate([np.zeros((n_rest, 3)), move, np.repeat(move[-1:], n_rest, axis=0)])
    T_p = motion_frame(x, T)
    t = motion_direction(x, T)
    assert np.allclose(t, [0.0, 1.0, 0.0])  # before, during and after the motion
    assert np.allclose(T_p[:, 0], [-1.0, 0.0, 0.0]) and np.allclose(T_p[:, 1], [0, 0, 1])
    with pytest.raises(ValueError, match="never moves"):
        motion_frame(np.ones((50, 3)), T)
    with pytest.raises(ValueError, match="NaN"):
        motion_frame(np.full((50, 3), np.nan), T)


# ---------------------------------------------------------------- mask


def test_mask_excludes_standstill_and_includes_pad():
    n_rest, n_move = 100, 200
    move = np.arange(1, n_move + 1)[:, None] * T * np.array([0.5, 0.0, 0.0])
    x = np.concatenate([np.zeros((n_rest, 3)), move, np.repeat(move[-1:], n_rest, axis=0)])
    mask = motion_mask(x, T, pad_s=0.25)
    pad = int(np.ceil(0.25 / T))  # 21 cycles
    assert pad == 21
    # moving samples by central differences: the last rest sample already moves
    first, last = n_rest - 1, n_rest + n_move - 1
    expected = np.zeros(x.shape[0], bool)
    expected[first - pad:last + pad + 1] = True
    assert np.array_equal(mask, expected)
    assert not mask[: first - pad].any() and not mask[last + pad + 1:].any()
    assert np.array_equal(motion_mask(x, T, pad_s=0.0), np.abs(np.gradient(x[:, 0], T)) > 1e-3)


# ---------------------------------------------------------------- path error


def test_along_track_lag_is_not_an_error_on_a_line():
    n = 300
    v = np.array([0.6, -0.3, 0.2])
    x_d = np.array([0.5, 0.0, 0.8]) + np.arange(n)[:, None] * T * v
    x_lag = x_d - 0.030 * v  # 30 ms behind, 21 mm along the path
    e = path_error(x_d, x_lag, motion_frame(x_d, T))
    assert np.abs(e).max() < 1e-14
    assert np.linalg.norm(x_d - x_lag, axis=1).min() > 0.02


def test_lag_on_a_circle_gives_the_chord_sag_only():
    r, v, lag = 0.05, 0.5, 0.024
    n = 400
    x_d = circle(n, r=r, v=v)
    x = circle(n, r=r, v=v, lag_s=lag)
    e = path_error(x_d, x, motion_frame(x_d, T))
    theta = v / r * lag
    # radial component r (1 − cos θ) (inward normal n1: sign −), no vertical component
    inner = slice(1, -1)
    assert np.allclose(e[inner, 0], -r * (1 - np.cos(theta)), atol=1e-14, rtol=1e-10)
    assert np.abs(e[:, 1]).max() < 1e-15
    s = error_stats(e[inner])
    assert s.rms_mm == pytest.approx(r * (1 - np.cos(theta)) * 1e3, rel=1e-9)


def test_known_normal_offsets_on_a_circle():
    r, n = 0.05, 400
    x_d = circle(n, r=r)
    ph = 0.5 / r * np.arange(n) * T
    radial = np.stack([np.cos(ph), np.sin(ph), np.zeros(n)], axis=1)
    dr, dz = 0.4e-3, -0.25e-3
    x = x_d + dr * radial + dz * np.array([0, 0, 1.0])
    e = path_error(x_d, x, motion_frame(x_d, T))
    # n1 = inward normal, n2 = e_z: e = T_p (x_d − x) = (+dr, −dz)
    assert np.allclose(e[1:-1], [dr, -dz], atol=1e-15)
    assert np.allclose(e[[0, -1]], [dr, -dz], atol=1e-8)  # one-sided differences


def test_constant_normal_offset_of_1mm():
    n = 200
    x_d = np.arange(n)[:, None] * T * np.array([0.5, 0.0, 0.0])
    off = np.array([0.0, 0.6e-3, -0.8e-3])  # |off| = 1 mm, normal to +x
    s = error_stats(path_error(x_d, x_d + off, motion_frame(x_d, T)))
    assert s.rms_mm == pytest.approx(1.0, abs=1e-12)
    assert s.max_mm == pytest.approx(1.0, abs=1e-12)
    assert s.n_used == n and s.n_skipped == 0
    assert s.to_dict() == {"rms_mm": s.rms_mm, "max_mm": s.max_mm}


def test_error_stats_skip_and_count_nan():
    rng = np.random.default_rng(7)
    e = rng.normal(scale=1e-3, size=(500, 2))
    e[::7] = np.nan
    e[3, 1] = np.nan
    mask = np.ones(500, bool)
    mask[400:] = False
    s = error_stats(e, mask=mask)
    ok = mask & np.isfinite(e).all(axis=1)
    length = np.linalg.norm(e[ok], axis=1) * 1e3
    assert s.n_used == ok.sum() and s.n_skipped == (mask & ~ok).sum()
    assert s.rms_mm == pytest.approx(np.sqrt(np.mean(length**2)), rel=1e-12)
    assert s.max_mm == pytest.approx(length.max(), rel=1e-12)
    none = error_stats(np.full((5, 2), np.nan))
    assert np.isnan(none.rms_mm) and none.n_used == 0 and none.n_skipped == 5


# ---------------------------------------------------------------- path metrics


def _table_record(*, with_arm: bool, nan_every: int = 0):
    """Rest 1 s, circle 3 s, rest 1 s; known normal offsets only in the mask."""
    rest = int(1.0 / T)
    xc = circle(250)
    x_d = np.concatenate([np.repeat(xc[:1], rest, 0), xc, np.repeat(xc[-1:], rest, 0)])
    T_p = motion_frame(x_d, T)
    mask = motion_mask(x_d, T)
    a_motor = np.where(mask[:, None], [0.3e-3, 0.4e-3], 0.0)  # desired − motor = 0.5 mm
    a_arm = np.where(mask[:, None], [0.0, -1.2e-3], 0.0)      # motor − arm = 1.2 mm
    x_motor = x_d - np.einsum("kij,ki->kj", T_p, a_motor)
    x_arm = x_motor - np.einsum("kij,ki->kj", T_p, a_arm)
    x_ext = x_arm + 0.0
    if nan_every:
        x_ext[::nan_every] = np.nan
    rec = make_record(x_d, x_motor, x_arm=x_arm if with_arm else None, x_external=x_ext)
    return rec, mask


def test_path_metrics_on_known_offsets():
    rec, mask = _table_record(with_arm=True, nan_every=5)
    pm = path_metrics(rec)
    assert pm.arm_source == "x_arm" and pm.n_mask == mask.sum()
    assert pm.desired_motor.rms_mm == pytest.approx(0.5, abs=1e-9)
    assert pm.desired_motor.max_mm == pytest.approx(0.5, abs=1e-9)
    assert pm.motor_arm.rms_mm == pytest.approx(1.2, abs=1e-9)
    expected = np.hypot(0.3, 0.4 - 1.2)  # the vectors add in the common desired frame
    assert pm.desired_arm.rms_mm == pytest.approx(expected, abs=1e-9)
    # external: same as the arm but with NaN every 5th sample, skipped and counted
    assert pm.desired_external.rms_mm == pytest.approx(expected, abs=1e-9)
    assert pm.desired_external.n_skipped == (mask & (np.arange(rec.n) % 5 == 0)).sum()
    assert pm.desired_external.n_used + pm.desired_external.n_skipped == mask.sum()
    d = pm.to_dict()
    assert set(d) == {"desired_motor", "motor_arm", "desired_arm", "desired_external",
                      "motor_external"}
    assert set(d["desired_arm"]) == {"rms_mm", "max_mm"}
    # with every sample the standstill dilutes the rms
    all_samples = path_metrics(rec, mask=np.ones(rec.n, bool))
    assert all_samples.desired_motor.rms_mm < 0.9 * pm.desired_motor.rms_mm


def test_path_metrics_falls_back_to_external():
    rec, _ = _table_record(with_arm=False, nan_every=3)
    pm = path_metrics(rec)
    assert pm.arm_source == "x_external"
    assert pm.desired_arm == pm.desired_external
    assert pm.motor_arm.rms_mm == pytest.approx(1.2, abs=1e-9)
    rec_none = make_record(rec.x_desired, rec.x_motor)
    pm_none = path_metrics(rec_none)
    assert pm_none.arm_source == "none" and pm_none.desired_arm is None
    assert set(pm_none.to_dict()) == {"desired_motor"}
    with pytest.raises(ValueError, match="selects no sample"):
        path_metrics(rec, mask=np.zeros(rec.n, bool))


def test_band_split_separates_slow_error_from_vibration():
    # a long horizontal circle; the arm is off the path vertically by 0.3 mm at 0.5 Hz plus a
    # 0.1 mm vibration at 14 Hz (a main-axis mode), whose amplitude decays after the first half
    n = 1500
    x_d = circle(n, r=0.2, v=0.5)
    t = np.arange(n) * T
    slow = 0.3e-3 * np.sin(2 * np.pi * 0.5 * t)
    fast = 0.1e-3 * np.sin(2 * np.pi * 14.0 * t) * (t < t[-1] / 2)
    x_arm = x_d + np.stack([np.zeros(n), np.zeros(n), slow + fast], axis=1)
    rec = make_record(x_d, x_d, x_arm=x_arm)
    mask = np.ones(n, bool)
    mask[:100] = mask[-100:] = False  # away from the filter's ends
    low, high = band_split(rec, cutoff_hz=6.0, mask=mask)
    assert low.rms_mm == pytest.approx(1e3 * np.sqrt(np.mean(slow[mask] ** 2)), rel=0.01)
    assert high.rms_mm == pytest.approx(1e3 * np.sqrt(np.mean(fast[mask] ** 2)), rel=0.03)
    # the two parts add up to the error sample by sample: their squares to the whole rms here
    whole = path_metrics(rec, mask=mask).desired_arm.rms_mm
    assert np.hypot(low.rms_mm, high.rms_mm) == pytest.approx(whole, rel=0.01)
    # missing device samples (no x_arm): interpolated for the filter, not counted
    ext = x_arm.copy()
    ext[::7] = np.nan
    low_e, high_e = band_split(make_record(x_d, x_d, x_external=ext), cutoff_hz=6.0, mask=mask)
    assert low_e.n_skipped == (mask & (np.arange(n) % 7 == 0)).sum()
    assert low_e.rms_mm == pytest.approx(low.rms_mm, rel=0.02)
    with pytest.raises(ValueError, match="Nyquist"):
        band_split(rec, cutoff_hz=50.0)
    with pytest.raises(ValueError, match="neither x_arm nor x_external"):
        band_split(make_record(x_d, x_d))


def _pm(row):
    dm, ma, da = (ErrorStats(r, m) for r, m in zip(row[::2], row[1::2]))
    return PathMetrics(desired_motor=dm, motor_arm=ma, desired_arm=da)


def test_reduction_reproduces_the_paper_headline():
    standard = _pm((0.766, 5.450, 0.261, 1.509, 0.626, 5.075))
    learned = _pm((0.312, 1.725, 0.303, 1.932, 0.202, 0.853))
    red = reduction(standard, learned)
    assert round(red["desired_arm"], 2) == 0.68
    assert red["motor_arm"] < 0  # it grew
    other_std = _pm((1.834, 2.431, 0.599, 1.223, 1.325, 2.200))
    other_ref = _pm((0.599, 1.227, 0.615, 1.289, 0.411, 1.284))
    assert round(reduction(other_std, other_ref)["desired_arm"], 2) == 0.69
    robot_std = _pm((0.768, 5.473, 0.372, 1.866, 0.584, 4.891))
    robot_l = _pm((0.309, 1.709, 0.457, 2.334, 0.306, 1.665))
    assert round(reduction(robot_std, robot_l)["desired_arm"], 2) == 0.48
    assert reduction(standard, learned, stat="max_mm")["desired_arm"] == pytest.approx(
        1 - 0.853 / 5.075)


# ---------------------------------------------------------------- ISO 9283


def _normal_scatter(x_c, T_p, sigma, n, rng):
    """n runs = commanded + iid normal scatter inside the normal plane."""
    a = rng.normal(scale=sigma, size=(n, x_c.shape[0], 2))
    return x_c[None] + np.einsum("kij,nki->nkj", T_p, a)


def radial_offset_circle(n, r, v, dr):
    """circle(n, r, v) pushed outwards by dr, m."""
    ph = v / r * np.arange(n) * T
    radial = np.stack([np.cos(ph), np.sin(ph), np.zeros(n)], axis=1)
    return circle(n, r=r, v=v) + dr * radial


def test_iso_constant_offset_gives_at_p_and_zero_rt_p():
    n_pts, r, v = 200, 0.2, 0.5  # 6 rad: less than one revolution
    x_c = circle(n_pts, r=r, v=v)
    runs = np.repeat(radial_offset_circle(n_pts, r, v, 0.3e-3)[None], 5, axis=0)
    inner = np.arange(2, n_pts - 2)
    for method in ("plane", "time"):
        res = iso9283_path(x_c, runs, method=method, points=inner)
        assert res.at_p_mm == pytest.approx(0.3, abs=1e-9)
        assert res.rt_p_mm < 1e-9
        assert res.complete.all()
    # a line with a constant 3-D normal offset of 0.3 mm
    x_l = np.arange(200)[:, None] * T * np.array([0.3, 0.4, 0.0])
    off = 0.3e-3 * np.array([0.8, -0.6, 0.0])
    res = iso9283_path(x_l, [x_l + off] * 4)
    assert res.at_p_mm == pytest.approx(0.3, abs=1e-9)
    assert res.to_dict()["n_runs"] == 4


def test_iso_rt_p_matches_direct_computation():
    rng = np.random.default_rng(2024)
    x_c = circle(250, r=0.3, v=0.6)  # 6 rad
    T_p = motion_frame(x_c, T)
    sigma = 0.05e-3
    runs = _normal_scatter(x_c, T_p, sigma, 10, rng)
    inner = np.arange(1, 249)
    res_t = iso9283_path(x_c, runs, method="time", points=inner)
    # direct: barycentre, radial distances, mean + 3 std (n − 1)
    Y = runs[:, inner]
    G = Y.mean(axis=0)
    l = np.linalg.norm(Y - G, axis=2)
    rt = l.mean(axis=0) + 3 * l.std(axis=0, ddof=1)
    ap = np.linalg.norm(G - x_c[inner], axis=1)
    assert np.allclose(res_t.rt_mm, rt * 1e3, rtol=1e-12)
    assert res_t.rt_p_mm == pytest.approx(rt.max() * 1e3, rel=1e-12)
    assert res_t.at_p_mm == pytest.approx(ap.max() * 1e3, rel=1e-12)
    # scale: 2-D normal scatter, l ~ Rayleigh(σ'), σ' = σ·sqrt((n−1)/n) about the barycentre
    assert 2.5 * sigma * 1e3 < np.median(res_t.rt_mm) < 3.5 * sigma * 1e3
    # the runs deviate only normal to the path: the plane intersection is the same
    res_p = iso9283_path(x_c, runs, method="plane", points=inner)
    assert res_p.complete.all()
    assert np.allclose(res_p.barycentre, res_t.barycentre, atol=1e-12)
    assert np.allclose(res_p.rt_mm, res_t.rt_mm, atol=1e-9)
    assert res_p.rt_p_mm == pytest.approx(res_t.rt_p_mm, abs=1e-9)
    res_c = iso9283_path(x_c, runs, method="plane", interpolation="cubic", points=inner)
    assert np.allclose(res_c.barycentre, res_t.barycentre, atol=1e-12)


def test_iso_plane_ignores_a_time_shift_the_time_variant_counts():
    v = np.array([0.5, 0.0, 0.0])
    n = 300
    x_c = np.array([0.6, -0.2, 0.7]) + np.arange(n)[:, None] * T * v
    off = np.array([0.0, 0.0, 0.2e-3])
    shifted = x_c + off - 0.0047 * v  # 4.7 ms late: 2.35 mm behind, 0.2 mm high
    runs = [x_c + off, shifted]
    inner = np.arange(5, n - 5)
    res_p = iso9283_path(x_c, runs, method="plane", points=inner)
    res_t = iso9283_path(x_c, runs, method="time", points=inner)
    assert res_p.at_p_mm == pytest.approx(0.2, abs=1e-9)
    assert res_p.rt_p_mm < 1e-9
    # time-synchronous: barycentre 1.175 mm behind, spread 1.175 mm each side
    assert res_t.at_p_mm == pytest.approx(np.hypot(0.2, 2.35 / 2), rel=1e-9)
    assert res_t.rt_p_mm == pytest.approx(2.35 / 2, rel=1e-9)
    # runs of another length work with the plane method only
    res_short = iso9283_path(x_c, [x_c + off, shifted[:200]], points=inner[:150])
    assert res_short.at_p_mm == pytest.approx(0.2, abs=1e-9)
    with pytest.raises(ValueError, match="method='plane'"):
        iso9283_path(x_c, [x_c, shifted[:200]], method="time")


def test_iso_plane_on_a_circle_time_shift_linear_vs_cubic():
    r, v = 0.05, 0.5
    n = 50  # 6 rad
    x_c = circle(n, r=r, v=v)
    late = circle(n, r=r, v=v, lag_s=0.5 * T)  # half a cycle: samples midway between
    inner = np.arange(3, n - 3)
    lin = iso9283_path(x_c, [late], method="plane", points=inner)
    cub = iso9283_path(x_c, [late], method="plane", interpolation="cubic", points=inner)
    tim = iso9283_path(x_c, [late], method="time", points=inner)
    step = v / r * T  # angle between samples
    sag = r * (1 - np.cos(step / 2)) * 1e3  # chord sag of the polyline, mm
    assert lin.at_p_mm == pytest.approx(sag, rel=1e-3)
    assert cub.at_p_mm < 0.02 * sag
    assert tim.at_p_mm == pytest.approx(2 * r * np.sin(step / 4) * 1e3, rel=1e-9)
    assert np.isnan(lin.rt_p_mm)  # one run: no repeatability


def test_iso_repeated_circle_needs_a_time_window(caplog):
    n, r, v = 300, 0.05, 0.5  # 5.7 revolutions: every plane is crossed by 5-6 passes
    x_c = circle(n, r=r, v=v)
    runs = [radial_offset_circle(n, r, v, 0.3e-3)] * 3
    inner = np.arange(3, n - 3)
    with caplog.at_level("WARNING", logger="flexpath.evaluate.iso9283"):
        loose = iso9283_path(x_c, runs, points=inner)
    assert "window_s" in caplog.text
    # another pass's chord lies inside the circle: the nearest-crossing rule is biased low
    assert loose.at_p_mm < 0.25
    period = 2 * np.pi * r / v
    res = iso9283_path(x_c, runs, points=inner, window_s=0.3 * period)
    assert res.at_p_mm == pytest.approx(0.3, abs=1e-9)


def test_plane_crossings_nearest_passes_and_gaps():
    # a path that crosses the plane x = 0 twice: at y = 1 mm and at y = 5 mm
    X = np.array([[-1, 0.001, 0], [1, 0.001, 0], [1, 0.005, 0], [-1, 0.005, 0]]) * [1e-3, 1, 1]
    tx = np.array([[1.0, 0, 0]])
    y, passes = plane_crossings(np.zeros((1, 3)), tx, X)
    assert np.allclose(y, [[0, 0.001, 0]]) and passes[0] == 1  # never left the ball
    y, _ = plane_crossings(np.array([[0, 0.006, 0]]), tx, X)
    assert np.allclose(y, [[0, 0.005, 0]])
    # a NaN sample breaks the segment: the first crossing disappears
    X2 = X.copy()
    X2[1] = np.nan
    y, _ = plane_crossings(np.zeros((1, 3)), tx, X2)
    assert np.allclose(y, [[0, 0.005, 0]])
    # nothing within max_distance_m
    y, passes = plane_crossings(np.zeros((1, 3)), tx, X2, max_distance_m=1e-3)
    assert np.isnan(y).all() and passes[0] == 0
    # two passes with a long excursion in between (the path leaves the search ball)
    X3 = np.array([[-1e-3, 0, 0], [1e-3, 0, 0], [0.2, 0.1, 0], [1e-3, 0.002, 0], [-1e-3, 0.002, 0]])
    y, passes = plane_crossings(np.zeros((1, 3)), tx, X3, max_distance_m=0.01)
    assert passes[0] == 2 and np.allclose(y, [[0, 0, 0]])
    y, passes = plane_crossings(np.zeros((1, 3)), tx, X3, max_distance_m=0.01,
                                sample_index=np.array([3]), window=1)
    assert passes[0] == 1 and np.allclose(y, [[0, 0.002, 0]])
