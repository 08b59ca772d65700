"""MarkerTracker on synthetic Motive-like scenes: a thrown ball among unlabeled strays, a hand and ghosts.

Scenes (``scene``) are seeded and built here independently of the tracker: the
ball integrates dv/dt = -g e_z - k|v|v with a fine RK4 step, every marker gets
1 mm (per-axis sigma) Gaussian noise, 1 % of frames are dropped, markers are
shuffled each frame (the tracker sees no ids). The hand wobbles 3 cm at 2 Hz,
winds up for 0.15 s to the release velocity (the ball rides in it, 5 cm off,
or appears already in flight 0-20 ms after release), then decelerates and drifts
slowly away.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from gcs.config import default_config
from gcs.estimation.ball import BallEstimator
from gcs.estimation.markers import MarkerTracker, MarkerTrackerParams, TrackerUpdate, accel_sigma_uniform

G = 9.81
NOISE_M = 0.001
WINDUP_S = 0.15


def rk4_ball(p0, v0, k, t_end, h=5e-4, g=G):
    """Fine RK4 of the drag model on floats: (times, states (M, 6)) every h from 0 until landing or t_end."""
    def f(vx, vy, vz):
        s = k * math.sqrt(vx * vx + vy * vy + vz * vz)
        return -s * vx, -s * vy, -s * vz - g

    px, py, pz = (float(c) for c in p0)
    vx, vy, vz = (float(c) for c in v0)
    out = []
    for _ in range(int(math.ceil(t_end / h)) + 1):
        out.append((px, py, pz, vx, vy, vz))
        if pz < 0.0:
            break
        a1 = f(vx, vy, vz)
        b1 = (vx, vy, vz)
        b2 = tuple(b1[j] + h / 2 * a1[j] for j in range(3))
        a2 = f(*b2)
        b3 = tuple(b1[j] + h / 2 * a2[j] for j in range(3))
        a3 = f(*b3)
        b4 = tuple(b1[j] + h * a3[j] for j in range(3))
        a4 = f(*b4)
        px, py, pz = (c + h / 6 * (b1[j] + 2 * b2[j] + 2 * b3[j] + b4[j]) for j, c in enumerate((px, py, pz)))
        vx, vy, vz = (c + h / 6 * (a1[j] + 2 * a2[j] + 2 * a3[j] + a4[j]) for j, c in enumerate((vx, vy, vz)))
    ss = np.array(out)
    return np.arange(len(ss)) * h, ss


def interp_states(tt, ss, t):
    """Cubic Hermite interpolation of the fine path (0.5 ms grid: error << 1 um)."""
    i = min(max(int(t / (tt[1] - tt[0])), 0), len(tt) - 2)
    h = tt[1] - tt[0]
    s = (t - tt[i]) / h
    p0, v0, p1, v1 = ss[i, :3], ss[i, 3:], ss[i + 1, :3], ss[i + 1, 3:]
    h00, h10, h01, h11 = 2 * s ** 3 - 3 * s ** 2 + 1, s ** 3 - 2 * s ** 2 + s, -2 * s ** 3 + 3 * s ** 2, s ** 3 - s ** 2
    p = h00 * p0 + h10 * h * v0 + h01 * p1 + h11 * h * v1
    v = (1 - s) * v0 + s * v1
    return np.concatenate([p, v])


@dataclasses.dataclass
class Scene:
    times: list            # frame times [s] (dropped frames absent)
    frames: list           # (N, 3) arrays, shuffled
    ball_rows: list        # index of the ball's marker in each frame or -1
    ball_truth: list       # true ball state (6,) or None
    release_s: float | None
    throw_v: np.ndarray | None
    back: tuple | None = None   # the free-flight path extrapolated before the release (fine RK4, time reversed)


def random_throw(rng):
    speed = rng.uniform(4.0, 8.0)
    elev = math.radians(rng.uniform(25.0, 70.0))
    az = rng.uniform(0, 2 * math.pi)
    return speed * np.array([math.cos(elev) * math.cos(az), math.cos(elev) * math.sin(az), math.sin(elev)])


def hand_path(t, base, wob_dir, t_wind, v0, ball_phase):
    """Hand position at t: wobble, wind-up (smoothstep velocity to v0 in WINDUP_S), then slow-down and drift."""
    wob = 0.03 * math.sin(2 * math.pi * 2.0 * t + ball_phase) * wob_dir
    if t_wind is None or t < t_wind:
        return base + wob
    w_end = base + 0.03 * math.sin(2 * math.pi * 2.0 * t_wind + ball_phase) * wob_dir
    tau = min((t - t_wind) / WINDUP_S, 1.0)
    p = w_end + v0 * WINDUP_S * (tau ** 3 - tau ** 4 / 2)
    if t <= t_wind + WINDUP_S:
        return p
    dt = t - t_wind - WINDUP_S
    drift = -0.2 * v0 / np.linalg.norm(v0)
    return p + v0 * 0.03 * (1 - math.exp(-dt / 0.03)) + drift * dt


def scene(seed, rate_hz=200.0, throw=True, duration_s=None, noise_m=NOISE_M, ghost_rate_hz=6.0,
          waves=False, walker=False, ride=None, flight_s=1.5):
    rng = np.random.default_rng(seed)
    strays = rng.uniform([-3, -3, 0], [3, 3, 3], size=(int(rng.integers(2, 7)), 3))
    base = np.array([2.5, 0.0, 1.3]) + rng.normal(0, 0.2, 3)
    wob_dir = rng.normal(size=3)
    wob_dir /= np.linalg.norm(wob_dir)
    phase = rng.uniform(0, 2 * math.pi)
    t_wind = rng.uniform(0.3, 0.6) if throw else None
    v0 = random_throw(rng) if throw else None
    ride = bool(rng.integers(2)) if ride is None else ride
    release = t_wind + WINDUP_S if throw else None
    appear = release + (0.0 if ride else rng.uniform(0.0, 0.02)) if throw else None
    offset = rng.normal(size=3)
    offset *= 0.05 / np.linalg.norm(offset)
    if throw and offset @ v0 < 0:   # the ball leaves the palm forwards, it does not pass through the hand
        offset = -offset
    if throw:
        p_rel = hand_path(release, base, wob_dir, t_wind, v0, phase) + offset
        k = rng.uniform(0.05, 0.3)
        tt, ss = rk4_ball(p_rel, v0, k, 2.0)
        land = np.nonzero(ss[:, 2] < 0.02)[0]
        t_land = release + (tt[land[0]] if land.size else 2.0)
        duration_s = duration_s or min(t_land + 0.1, release + flight_s)
        back = rk4_ball(p_rel, -v0, -k, 0.1)      # reversed time: dv/dt' = -g e_z + k|v|v
    # arm waves (no-throw scenes): horizontal-ish sinusoids, peak speed 1-3 m/s, vertical accel < 2 m/s^2
    wave_list = []
    if waves:
        t0 = 0.2
        while t0 < duration_s:
            while True:
                d = np.array([*rng.normal(size=2), rng.uniform(-0.3, 0.3)])
                d /= np.linalg.norm(d)
                amp = rng.uniform(0.1, 0.3)
                w = rng.uniform(1.0, 3.2) / amp
                if amp * w * w * abs(d[2]) < 2.0:
                    break
            n_cyc = int(rng.integers(1, 4))
            circle = rng.random() < 0.3       # horizontal circles (stirring)
            wave_list.append((t0, t0 + n_cyc * 2 * math.pi / w, d, amp, w, circle))
            t0 += n_cyc * 2 * math.pi / w + rng.uniform(0.2, 1.5)
    walk = None
    if walker:
        hd = rng.normal(size=2)
        hd /= np.linalg.norm(hd)
        walk = (rng.uniform([-3, -3, 1.0], [3, 3, 1.8]), np.array([*hd, 0.0]) * rng.uniform(1.2, 2.5),
                rng.uniform(0, 2 * math.pi))
    # ghosts: Poisson arrivals, 1-3 frames each at one random place
    dt = 1.0 / rate_hz
    n_frames = int(duration_s * rate_hz)
    ghost_at: dict[int, list] = {}
    n_ghosts = rng.poisson(ghost_rate_hz * duration_s)
    for _ in range(n_ghosts):
        i0 = int(rng.integers(0, n_frames))
        gp = rng.uniform([-3, -3, 0], [3, 3, 3])
        for j in range(int(rng.integers(1, 4))):
            ghost_at.setdefault(i0 + j, []).append(gp)
    out = Scene([], [], [], [], release, v0, back if throw else None)
    for i in range(n_frames):
        if rng.random() < 0.01:
            continue
        t = 1.0 + i * dt                        # a clock that does not start at 0
        ts = t - 1.0
        pts = [*strays]
        hand = hand_path(ts, base, wob_dir, t_wind, v0, phase)
        for (a, b, d, amp, w, circle) in wave_list:
            if a <= ts < b:
                if circle:
                    e1 = np.array([d[0], d[1], 0.0]) / math.hypot(d[0], d[1])
                    e2 = np.array([-e1[1], e1[0], 0.0])
                    hand = hand + amp * (math.cos(w * (ts - a)) - 1) * e1 + amp * math.sin(w * (ts - a)) * e2
                else:
                    hand = hand + amp * math.sin(w * (ts - a)) * d
        pts.append(hand)
        if walk is not None:
            p0, vw, ph = walk
            pts.append(p0 + vw * ts + np.array([0, 0, 0.01 * math.sin(2 * math.pi * 2.0 * ts + ph)]))
        pts.extend(ghost_at.get(i, []))
        truth = None
        if throw:
            if ts >= appear and ts < t_land:
                truth = interp_states(tt, ss, ts - release) if ts >= release else None
                if truth is None:   # riding: before release (never for appear >= release)
                    truth = np.concatenate([hand + offset, np.zeros(3)])
            elif ride and ts < release:
                truth = np.concatenate([hand + offset, np.zeros(3)])
        row = -1
        if truth is not None:
            pts.append(truth[:3])
        arr = np.array(pts) + rng.normal(0, noise_m, (len(pts), 3))
        perm = rng.permutation(len(arr))
        arr = arr[perm]
        if truth is not None:
            row = int(np.nonzero(perm == len(pts) - 1)[0][0])
        out.times.append(t)
        out.frames.append(arr)
        out.ball_rows.append(row)
        out.ball_truth.append(truth if ts >= (release if throw else math.inf) else None)
    if throw:
        out.release_s = release + 1.0
    return out


def run(tracker, sc):
    """Feed a scene; returns the list of TrackerUpdate."""
    return [tracker.update(t, f) for t, f in zip(sc.times, sc.frames)]


def check_throw(sc, ups, max_latency_s):
    """Ball confirmed once, within max_latency_s of release, every sample is the ball's marker (exact)."""
    conf = [i for i, u in enumerate(ups) if u.new_ball]
    assert len(conf) >= 1, "ball never confirmed"
    i0 = conf[0]
    latency = sc.times[i0] - sc.release_s
    assert 0 < latency <= max_latency_s, latency
    by_t = {t: i for i, t in enumerate(sc.times)}
    n = 0
    for u in ups:
        for (ts, p) in u.ball_samples:
            i = by_t[ts]
            r = sc.ball_rows[i]
            assert r >= 0, f"a sample at {ts} with no ball in the frame"
            assert np.array_equal(p, sc.frames[i][r]), "sample is not the ball's marker"
            if sc.ball_truth[i] is not None:
                truth = sc.ball_truth[i][:3]
            else:   # the end of the wind-up is all but free flight (smoothstep: no acceleration at the release)
                assert ts > sc.release_s - 0.06, "sample from well before the release"
                truth = interp_states(*sc.back, sc.release_s - ts)[:3]
            assert np.linalg.norm(p - truth) < 0.006, (ts - sc.release_s, np.linalg.norm(p - truth))
            n += 1
    return latency, n, conf


# ---------------------------------------------------------------------------------- params


def test_params_defaults_valid_and_named_errors():
    p = MarkerTrackerParams()
    assert p.gate_m > 0 and p.min_frames >= 4
    for name, bad in (("gate_m", 0.0), ("gate_m", math.nan), ("min_frames", 2), ("min_frames", 8.0),
                      ("noise_std_m", -1.0), ("expiry_s", math.inf), ("drag_max_per_m", -0.1),
                      ("max_markers", 0), ("end_frames", True)):
        with pytest.raises(ValueError, match=name):
            MarkerTrackerParams(**{name: bad})
    with pytest.raises(ValueError, match="max_speed_mps"):
        MarkerTrackerParams(min_speed_mps=5.0, max_speed_mps=4.0)
    with pytest.raises(ValueError, match="g_mps2"):
        MarkerTracker(p, g_mps2=0.0)


def test_accel_sigma_formula_matches_lstsq():
    rng = np.random.default_rng(0)
    n, h = 12, 0.005
    tau = np.arange(n) * h
    X = np.column_stack([np.ones(n), tau, 0.5 * tau ** 2])
    a = [np.linalg.lstsq(X, rng.normal(0, NOISE_M, n), rcond=None)[0][2] for _ in range(4000)]
    assert np.std(a) == pytest.approx(accel_sigma_uniform(NOISE_M, n, (n - 1) * h), rel=0.05)


# ---------------------------------------------------------------------------------- throws


@pytest.mark.parametrize("rate_hz, n_scenes, max_latency_s", [(200.0, 120, 0.125), (100.0, 40, 0.150),
                                                             (360.0, 25, 0.115)])
def test_bulk_throws_confirmed_fast_and_only_the_ball(rate_hz, n_scenes, max_latency_s):
    lat = []
    for seed in range(n_scenes):
        sc = scene(1000 + seed, rate_hz=rate_hz, flight_s=0.35)
        tr = MarkerTracker()
        ups = run(tr, sc)
        latency, n, conf = check_throw(sc, ups, max_latency_s)
        lat.append(latency)
        assert n >= 0.5 * (len([b for b in sc.ball_truth if b is not None])), "ball samples lost mid-flight"
        assert len(conf) == 1, [e for u in ups for e in u.events]
        assert all(u.dropped == 0 for u in ups)
    print(f"{rate_hz} Hz: confirmation latency after release median {np.median(lat) * 1e3:.0f} ms, "
          f"max {np.max(lat) * 1e3:.0f} ms")


def test_ball_with_realistic_noise_confirmed_sooner():
    """With 0.5 mm noise (a well-calibrated Motive volume) and noise_std_m to match, within 90 ms at 200 Hz."""
    p = MarkerTrackerParams(noise_std_m=0.0005)
    for seed in range(60):
        sc = scene(5000 + seed, noise_m=0.0005, flight_s=0.3)
        check_throw(sc, run(MarkerTracker(p), sc), 0.090)


def test_ball_samples_drive_the_ball_estimator_into_flight():
    cfg = default_config()
    for seed in range(10):
        sc = scene(7000 + seed)
        tr = MarkerTracker(g_mps2=cfg.vehicle.g_mps2)
        est = BallEstimator.from_config(cfg)
        by_t = {t: i for i, t in enumerate(sc.times)}
        flew, errs = False, []
        for t, f in zip(sc.times, sc.frames):
            u = tr.update(t, f)
            if u.new_ball:
                est.reset()
            for ts, p in u.ball_samples:
                est.update(ts, p)
            if est.in_flight and u.ball_samples:
                flew = True
                truth = sc.ball_truth[by_t[u.ball_samples[-1][0]]]
                if truth is not None and truth[2] > 0.3:
                    errs.append(np.linalg.norm(est.state.velocity - truth[3:]))
        assert flew, seed
        assert errs and np.median(errs) < 0.1 and np.percentile(errs, 90) < 0.15, (seed, np.median(errs))


def test_hand_never_confirmed_even_when_the_ball_stays_in_it():
    """A wind-up (0.15 s, strong acceleration) with the ball never released: nothing is confirmed."""
    for seed in range(40):
        sc = scene(9000 + seed, ride=True, flight_s=0.1)
        # cut the scene at the release: the ball rode the hand the whole time
        keep = [i for i, t in enumerate(sc.times) if t < sc.release_s]
        tr = MarkerTracker()
        ups = [tr.update(sc.times[i], sc.frames[i]) for i in keep]
        assert not any(u.new_ball for u in ups)


def test_no_throw_ten_minutes_no_confirmation():
    """600 s of strays, a wobbling hand doing arm waves, a walker (1.2-2.5 m/s, 1 cm bob at 2 Hz) and ghosts: 0 confirmations."""
    total, conf = 0.0, 0
    tr_stats = dict(ghosts=0, static=0, nonb=0)
    for seed in range(20):
        sc = scene(20000 + seed, throw=False, duration_s=30.0, waves=True, walker=seed % 2 == 0)
        tr = MarkerTracker()
        for t, f in zip(sc.times, sc.frames):
            u = tr.update(t, f)
            if u.new_ball:
                conf += 1
                raise AssertionError(f"seed {seed}: {u.events}")
        total += sc.times[-1] - sc.times[0]
        tr_stats["ghosts"] += tr.ghosts_ignored
        tr_stats["static"] += tr.static_rejected
        tr_stats["nonb"] += tr.non_ballistic_rejected
    assert total >= 590.0 and conf == 0
    assert tr_stats["ghosts"] > 1000 and tr_stats["static"] >= 40 and tr_stats["nonb"] >= 1


# ---------------------------------------------------------------------------------- stalls, gaps, bad input


def _confirmed_scene(seed=3):
    sc = scene(seed, flight_s=0.6)
    tr = MarkerTracker()
    i = 0
    while True:
        u = tr.update(sc.times[i], sc.frames[i])
        i += 1
        if u.new_ball:
            return sc, tr, u.ball_track_id, i


@pytest.mark.parametrize("lose_frames", [False, True])
def test_stall_or_gap_of_150ms_keeps_the_ball_track(lose_frames):
    """A delivery stall (150 ms, then the held frames at once with true stamps) changes nothing: nothing
    expires between calls. Frames truly lost for 150 ms (an occlusion, a dead link) are bridged by the
    ballistic prediction with a grown gate: same track, no new ball."""
    sc, tr, bid, i = _confirmed_scene()
    t_stall = sc.times[i] + 0.001
    held = [j for j in range(i, len(sc.times)) if sc.times[j] < t_stall + 0.15]
    rest = range(held[-1] + 1, len(sc.times))
    ups = []
    if not lose_frames:
        ups += [tr.update(sc.times[j], sc.frames[j]) for j in held]   # bunched, truthfully stamped
    ups += [tr.update(sc.times[j], sc.frames[j]) for j in rest]
    flying = [u for u, j in zip(ups[-len(rest):], rest) if sc.ball_truth[j] is not None and sc.ball_truth[j][2] > 0.3]
    assert flying and all(u.ball_track_id == bid for u in flying)
    assert not any(u.new_ball for u in ups)
    assert sum(len(u.ball_samples) for u in flying) == len(flying)


def test_bad_input_counted_never_raises():
    tr = MarkerTracker()
    good = np.array([[0.0, 0.0, 1.0], [1.0, 1.0, 1.0]])
    assert tr.update(1.0, good).dropped == 0
    u = tr.update(1.005, np.array([[np.nan, 0, 1], [np.inf, 0, 0], [2e4, 0, 0], [0.0, 0.0, 1.0], [1.0, 1.0, 1.0]]))
    assert u.dropped == 3 and tr.dropped_markers == 3 and tr.markers_seen == 4
    u = tr.update(1.005, good)                          # equal time
    assert u.dropped == 2 and tr.backwards_time_dropped == 1 and "not after" in u.events[0]
    tr.update(0.5, good)                                # backwards
    assert tr.backwards_time_dropped == 2 and tr.frames == 2
    for bad_t in (math.nan, math.inf, "x", None):
        tr.update(bad_t, good)
    assert tr.bad_frames == 4
    for bad_p in (np.zeros((3, 2)), np.zeros(3), "junk", [[1, 2, "a"]], object()):
        tr.update(2.0 + tr.bad_frames, bad_p)
    assert tr.bad_frames == 9
    assert tr.update(20.0, np.zeros((0, 3))).candidates == 0     # empty frame: everything expired
    assert tr.update(20.1, []).dropped == 0
    big = np.random.default_rng(0).uniform(-3, 3, (1000, 3))
    u = tr.update(21.0, big)
    assert u.dropped == 1000 - 256 and u.candidates == MarkerTrackerParams().max_candidates
    assert tr.candidates_refused == 256 - 64


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True, width=64),
                          st.lists(st.tuples(*[st.floats(allow_nan=True, allow_infinity=True)] * 3), max_size=6)),
                max_size=25))
def test_hypothesis_garbage_never_raises(frames):
    tr = MarkerTracker()
    for t, pts in frames:
        u = tr.update(t, np.array(pts, dtype=float).reshape(-1, 3))
        assert isinstance(u, TrackerUpdate) and u.candidates <= tr.params.max_candidates
    assert tr.frames + tr.bad_frames + tr.backwards_time_dropped == len(frames)
