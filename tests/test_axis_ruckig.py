"""Differential test of the per-axis planner against Ruckig (independent time-optimal solver).

Ruckig's 1-DoF position interface with target velocity and acceleration 0,
min/max acceleration = a_lo/a_hi, max jerk = j_max and velocity limits so large
they never bind (checked on every Ruckig profile) solves exactly our to-rest
problem. Ruckig's own convention for an initial acceleration outside the limits
is ours: its brake pre-profile applies full jerk towards the violated limit
until it is reached (plus 2.2e-14 s), and only then plans the time-optimal
profile. Ruckig accepts a profile when its end position is within 1e-8 of the
target, so disagreements are checked against both solutions' own end states
before blaming either side.

Interception has no Ruckig interface: the reference here is a root-find around
Ruckig (the fastest stop from Ruckig's velocity interface, then bisection over
q_f on Ruckig's position at t_hat, which is non-decreasing in q_f).
"""

from __future__ import annotations

import numpy as np
import pytest

ruckig = pytest.importorskip("ruckig")

from gcs.planning import intercept, reachable_interval, to_rest, to_rest_duration  # noqa: E402

SEED = 4242
V_LIMIT = 1e4  # m/s: never reached by these problems (checked)
ARGS = ("q0", "v0", "a0", "q_f", "a_lo", "a_hi", "j_max")


def problems(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    q0 = rng.uniform(-20, 20, n)
    q_f = rng.uniform(-20, 20, n)
    v0 = rng.uniform(-15, 15, n)
    a_lo = rng.uniform(-9.8, -0.5, n)
    a_hi = rng.uniform(0.5, 30, n)
    j_max = np.exp(rng.uniform(0.0, np.log(500.0), n))
    a0 = a_lo + (a_hi - a_lo) * rng.uniform(0, 1, n)
    kind = rng.uniform(0, 1, n)
    above = kind > 0.85
    below = kind < 0.10
    a0[above] = a_hi[above] + rng.uniform(0, 20, above.sum())
    a0[below] = a_lo[below] - rng.uniform(0, 15, below.sum())
    rest = (kind > 0.5) & (kind < 0.55)
    v0[rest] = 0.0
    a0[rest] = 0.0
    return dict(q0=q0, v0=v0, a0=a0, q_f=q_f, a_lo=a_lo, a_hi=a_hi, j_max=j_max)


def row(p, i):
    return tuple(float(p[k][i]) for k in ARGS)


class RuckigAxis:
    """One reusable Ruckig instance for 1-DoF to-rest problems."""

    def __init__(self) -> None:
        self.otg = ruckig.Ruckig(1)
        self.inp = ruckig.InputParameter(1)
        self.traj = ruckig.Trajectory(1)
        self.inp.target_velocity = [0.0]
        self.inp.target_acceleration = [0.0]
        self.inp.max_velocity = [V_LIMIT]
        self.inp.min_velocity = [-V_LIMIT]

    def set_start(self, q0, v0, a0, a_lo, a_hi, j_max):
        """The start state (position, velocity, acceleration) and the acceleration and jerk limits of the next solve."""
        inp = self.inp
        inp.current_position = [q0]
        inp.current_velocity = [v0]
        inp.current_acceleration = [a0]
        inp.max_acceleration = [a_hi]
        inp.min_acceleration = [a_lo]
        inp.max_jerk = [j_max]

    def to_rest(self, q0, v0, a0, q_f, a_lo, a_hi, j_max):
        self.set_start(q0, v0, a0, a_lo, a_hi, j_max)
        self.inp.control_interface = ruckig.ControlInterface.Position
        self.inp.target_position = [q_f]
        res = self.otg.calculate(self.inp, self.traj)
        assert res in (ruckig.Result.Working, ruckig.Result.Finished), res
        return self.traj

    def fastest_stop(self, q0, v0, a0, a_lo, a_hi, j_max):
        """Position where the fastest stop (v = a = 0, position free) ends: argmin over q_f of T(q_f)."""
        self.set_start(q0, v0, a0, a_lo, a_hi, j_max)
        self.inp.control_interface = ruckig.ControlInterface.Velocity
        res = self.otg.calculate(self.inp, self.traj)
        assert res in (ruckig.Result.Working, ruckig.Result.Finished), res
        q = self.traj.at_time(self.traj.duration)[0][0]
        self.inp.control_interface = ruckig.ControlInterface.Position
        return q


def peak_speed(traj) -> float:
    """Largest |v| along a Ruckig trajectory (phase boundaries and interior zeros of a)."""
    prof = traj.profiles[0][0]
    vmax = 0.0
    phases = []
    b = prof.brake
    for k in range(2):
        if b.t[k] > 0:
            phases.append((b.t[k], b.v[k], b.a[k], b.j[k]))
    for k in range(7):
        phases.append((prof.t[k], prof.v[k], prof.a[k], prof.j[k]))
    for t, v, a, j in phases:
        vmax = max(vmax, abs(v), abs(v + a * t + j * t * t / 2))
        if j != 0 and 0 < -a / j < t:
            vmax = max(vmax, abs(v - a * a / (2 * j)))
    return vmax


def ruckig_end_error(traj, q_f) -> float:
    q, v, a = (x[0] for x in traj.at_time(traj.duration))
    return max(abs(q - q_f), abs(v), abs(a))


N = 15000


@pytest.fixture(scope="module")
def solved():
    p = problems(N, SEED)
    ra = RuckigAxis()
    T_r = np.empty(N)
    speed = np.empty(N)
    end_err = np.empty(N)
    for i in range(N):
        traj = ra.to_rest(*row(p, i))
        T_r[i] = traj.duration
        speed[i] = peak_speed(traj)
        end_err[i] = ruckig_end_error(traj, p["q_f"][i])
    T_ours = to_rest_duration(*(p[k] for k in ARGS))
    return p, T_r, T_ours, speed, end_err


def test_velocity_limit_never_binds(solved):
    p, T_r, T_ours, speed, end_err = solved
    assert np.all(speed < 0.5 * V_LIMIT), speed.max()


def test_durations_agree_with_ruckig(solved):
    p, T_r, T_ours, speed, end_err = solved
    err = np.abs(T_ours - T_r)
    bad = ~(err <= 1e-9 + 1e-9 * T_r)
    lines = []
    for i in np.flatnonzero(bad)[:10]:
        m = to_rest(*row(p, i))
        lines.append(
            f"{row(p, i)}: ours {T_ours[i]!r} ruckig {T_r[i]!r} diff {T_ours[i] - T_r[i]:+.3e}; "
            f"end error ours {abs(m.q_f - p['q_f'][i]):.1e} (position), ruckig {end_err[i]:.1e}; our arcs "
            f"{m.jerks} {m.switch_times}"
        )
    assert not bad.any(), f"{bad.sum()} of {N} disagree:\n" + "\n".join(lines)


def test_trajectories_agree_with_ruckig(solved):
    """Time-optimal to-rest trajectories are unique: compare positions along the way."""
    p, T_r, T_ours, speed, end_err = solved
    ra = RuckigAxis()
    worst = 0.0
    fails = []
    for i in range(0, N, 6):
        r = row(p, i)
        if abs(T_ours[i] - T_r[i]) > 1e-9 + 1e-9 * T_r[i]:
            continue  # reported by test_durations_agree_with_ruckig
        m = to_rest(*r)
        traj = ra.to_rest(*r)
        ts = np.linspace(0, T_r[i], 9)
        q_ours = m.sample(ts)[0]
        q_r = np.array([traj.at_time(float(t))[0][0] for t in ts])
        e = np.max(np.abs(q_ours - q_r) / (1 + np.abs(q_r)))
        worst = max(worst, e)
        if e > 1e-8:
            fails.append((r, e))
    assert not fails, f"{len(fails)} trajectories differ, first {fails[0]}"


def test_scalar_to_rest_agrees_with_ruckig_on_a_subset(solved):
    p, T_r, T_ours, speed, end_err = solved
    for i in range(0, N, 10):
        T = to_rest(*row(p, i)).duration
        assert abs(T - T_r[i]) <= 1e-9 + 1e-9 * T_r[i], (row(p, i), T, T_r[i])


# --------------------------------------------------------------------------- interception reference


def ruckig_intercept(ra: RuckigAxis, q0, v0, a0, q_hat, t_hat, a_lo, a_hi, j_max):
    """Reference interception around Ruckig: (q_f, duration) of the to-rest maneuver through q_hat at t_hat
    that comes to rest first. T(q_f) is quasi-convex with its minimum at the fastest stop q_s, and
    Q(q_f) = q(t_hat; q_f) is non-decreasing, so the answer is the q_f closest to q_s with Q(q_f) = q_hat."""

    def Q(qf):
        traj = ra.to_rest(q0, v0, a0, qf, a_lo, a_hi, j_max)
        return traj.at_time(min(t_hat, traj.duration))[0][0] if t_hat < traj.duration else qf

    q_s = ra.fastest_stop(q0, v0, a0, a_lo, a_hi, j_max)
    Qs = Q(q_s)
    if Qs == q_hat:
        qf = q_s
    else:
        s = 1.0 if q_hat > Qs else -1.0
        a, step = q_s, 1.0
        b = q_s + s * step
        while s * (Q(b) - q_hat) < 0:
            a, step = b, step * 2
            b = q_s + s * step
            assert step < 1e4
        for _ in range(200):  # smallest |q_f - q_s| with s (Q - q_hat) >= 0
            mid = 0.5 * (a + b)
            if mid in (a, b):
                break
            if s * (Q(mid) - q_hat) < 0:
                a = mid
            else:
                b = mid
        qf = b
    traj = ra.to_rest(q0, v0, a0, qf, a_lo, a_hi, j_max)
    return qf, traj.duration, Q(qf)


def bring_back_time(a0, a_lo, a_hi, j_max):
    return max(a0 - a_hi, a_lo - a0, 0.0) / j_max


def full_effort_state(q0, v0, a0, t, bound, J):
    """(q, v, a) at t under jerk towards `bound` at full J until reached, then holding it."""
    s = 1.0 if bound > a0 else -1.0
    t1 = abs(bound - a0) / J
    h = min(t, t1)
    q = q0 + h * (v0 + h * (a0 / 2 + h * s * J / 6))
    v = v0 + h * (a0 + h * s * J / 2)
    a = a0 + h * s * J
    r = max(t - t1, 0.0)
    if r > 0:
        q, v, a = q + r * (v + r * bound / 2), v + r * bound, bound
    return q, v, a


def velocity_stop_duration(ra: RuckigAxis, q0, v0, a0, a_lo, a_hi, J):
    """Ruckig's velocity interface to v = a = 0: the fastest stop, position free (well-conditioned)."""
    ra.set_start(q0, v0, a0, a_lo, a_hi, J)
    ra.inp.control_interface = ruckig.ControlInterface.Velocity
    res = ra.otg.calculate(ra.inp, ra.traj)
    ra.inp.control_interface = ruckig.ControlInterface.Position
    assert res in (ruckig.Result.Working, ruckig.Result.Finished), res
    return ra.traj.duration


N_STOP = 3000


def test_fastest_stop_agrees_with_ruckig_velocity_interface():
    """intercept at t_hat = 0 (q_hat = q0) and at any t_hat within the bring-back constrains nothing:
    the answer is the fastest stop, whose duration Ruckig's velocity interface gives."""
    p = problems(N_STOP, SEED + 3)
    rng = np.random.default_rng(SEED + 4)
    ra = RuckigAxis()
    fails = []
    for i in range(N_STOP):
        q0, v0, a0, _, a_lo, a_hi, J = row(p, i)
        T_ref = velocity_stop_duration(ra, q0, v0, a0, a_lo, a_hi, J)
        tb = bring_back_time(a0, a_lo, a_hi, J)
        t_hat = float(rng.uniform(0, tb)) if tb > 0 and i % 2 else 0.0
        q_hat = float(reachable_interval(q0, v0, a0, t_hat, a_lo, a_hi, J)[1])
        m = intercept(q0, v0, a0, q_hat, t_hat, a_lo, a_hi, J)
        assert m is not None
        if not abs(m.duration - T_ref) <= 1e-9 + 1e-9 * T_ref:
            fails.append(((q0, v0, a0, q_hat, t_hat, a_lo, a_hi, J), m.duration, T_ref, m.jerks, m.switch_times))
    assert not fails, f"{len(fails)} of {N_STOP} disagree, e.g. (args, ours, ruckig, our jerks, switch times):\n" + "\n".join(
        map(str, fails[:6])
    )


def test_intercept_at_the_reach_limits_is_full_effort_then_the_fastest_stop():
    p = problems(N_STOP, SEED + 5)
    rng = np.random.default_rng(SEED + 6)
    ra = RuckigAxis()
    fails = []
    for i in range(N_STOP):
        q0, v0, a0, _, a_lo, a_hi, J = row(p, i)
        t_hat = float(rng.uniform(0.01, 2.5))
        lo, hi = (float(x) for x in reachable_interval(q0, v0, a0, t_hat, a_lo, a_hi, J))
        for q_hat, bound in ((hi, a_hi), (lo, a_lo)):
            m = intercept(q0, v0, a0, q_hat, t_hat, a_lo, a_hi, J)
            assert m is not None
            state = full_effort_state(q0, v0, a0, t_hat, bound, J)
            assert abs(state[0] - q_hat) <= 1e-9 * (1 + abs(q_hat))
            T_ref = t_hat + velocity_stop_duration(ra, *state, a_lo, a_hi, J)
            assert abs(float(m.sample(t_hat)[0]) - q_hat) <= 1e-9
            # One-sided: maneuvers that leave full effort a time d before t_hat miss q_hat by only
            # J d^3 / 6, so within the 1e-9 m residual a shorter answer is legitimate (d up to
            # (6e-9/J)^(1/3)); a longer one is not.
            if not m.duration <= T_ref + 1e-9 + 1e-9 * T_ref:
                fails.append(((q0, v0, a0, q_hat, t_hat, a_lo, a_hi, J), m.duration, T_ref))
    assert not fails, f"{len(fails)} of {2 * N_STOP} longer, e.g. (args, ours, ruckig):\n" + "\n".join(
        map(str, fails[:6])
    )


N_INT = 500


def test_intercept_agrees_with_a_root_find_around_ruckig():
    """Interior interceptions after the bring-back (the other classes: the two tests above)."""
    p = problems(N_INT, SEED + 1)
    rng = np.random.default_rng(SEED + 2)
    ra = RuckigAxis()
    fails = []
    for i in range(N_INT):
        q0, v0, a0, _, a_lo, a_hi, J = row(p, i)
        tb = bring_back_time(a0, a_lo, a_hi, J)
        t_hat = tb + float(rng.uniform(0.02, 2.5))
        lo, hi = (float(x) for x in reachable_interval(q0, v0, a0, t_hat, a_lo, a_hi, J))
        q_hat = lo + float(rng.uniform(0.02, 0.98)) * (hi - lo)
        m = intercept(q0, v0, a0, q_hat, t_hat, a_lo, a_hi, J)
        assert m is not None
        qf_r, T_r, Q_r = ruckig_intercept(ra, q0, v0, a0, q_hat, t_hat, a_lo, a_hi, J)
        assert abs(Q_r - q_hat) <= 1e-8 * (1 + abs(q_hat)), "reference root-find failed"
        if not abs(m.duration - T_r) <= 1e-9 + 1e-9 * T_r:
            fails.append(((q0, v0, a0, q_hat, t_hat, a_lo, a_hi, J), m.duration, T_r, m.q_f, qf_r))
    assert not fails, f"{len(fails)} of {N_INT} disagree, e.g.:\n" + "\n".join(map(str, fails[:8]))
