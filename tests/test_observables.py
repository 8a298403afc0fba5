"""The paper's observables: damping b (eq. 4), the two dissipation estimates, velocity fields."""
import math
import types

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import granjax as gj
from granjax.observables import cycle_window, damping, gamma, scaled_units, velocity_field
from granjax.protocols import continue_scene, fast_cooling, slow_cooling_amplitudes

from conftest import TOL


def oscillator_result(beta, omega0=2 * math.pi * 3.0, drive=2 * math.pi * 5.0, mass=2.0, cycles=40, per_cycle=20):
    """A driven damped linear oscillator x'' + 2 beta x' + omega0^2 x = cos(drive t), with the
    ledger columns granjax records: cumulative dissipated work and integral of m v^2."""
    period = 2 * math.pi / drive

    def rhs(t, y):
        x, v, d, k = y
        return [v, math.cos(drive * t) - 2 * beta * v - omega0**2 * x, 2 * beta * mass * v * v, mass * v * v]

    t_rec = np.arange(1, cycles * per_cycle + 1) * period / per_cycle
    sol = solve_ivp(rhs, (0, t_rec[-1]), [0.0, 0.0, 0.0, 0.0], t_eval=t_rec, rtol=1e-10, atol=1e-14)
    zeros = np.zeros_like(t_rec)
    records = dict(time=t_rec, normal_gg=sol.y[2], tangential_gg=zeros, normal_gw=zeros, tangential_gw=zeros,
                   wall_work=sol.y[2], mv2_time=sol.y[3], mv2_time_lab=sol.y[3])
    initial = {k: 0.0 for k in records}
    scene = types.SimpleNamespace(steps_per_cycle=per_cycle * 10)
    return types.SimpleNamespace(scene=scene, record_every=10, records=records, initial=initial)


@pytest.mark.parametrize("beta", [0.5, 2.0, 7.0])
def test_damping_recovers_the_decay_rate_of_a_linear_oscillator(beta):
    """For x'' + 2 beta x' + ... the amplitude relaxes as exp(-beta t): b must equal beta."""
    r = oscillator_result(beta)
    out = damping(r, discard_cycles=20, cycles=20)
    assert out["damping"] == pytest.approx(beta, rel=TOL["float64"]["damping_oscillator"])
    assert out["cycles_averaged"] == 20
    # and with the transient left in, still exact (P = 2 beta m v^2 at every instant)
    assert damping(r)["damping"] == pytest.approx(beta, rel=TOL["float64"]["damping_oscillator"])


def test_cycle_window_refuses_too_few_cycles():
    r = oscillator_result(1.0, cycles=4)
    with pytest.raises(ValueError):
        cycle_window(r, discard_cycles=3, cycles=2)


def test_gamma_and_scaled_units():
    A, w = 4.7746482927568605, 2 * math.pi * 20
    assert gamma(A, w) == pytest.approx(600 * w / 981)
    s = scaled_units(A, w, 100.0)
    assert s["velocity"] == pytest.approx(600 / math.sqrt(100 * 981))
    assert s["amplitude"] == pytest.approx(A / 100) and s["frequency"] == pytest.approx(w / math.sqrt(9.81))


def test_velocity_field_of_a_uniform_drift():
    """Grains drifting together at (12, -5) cm/s without touching: every occupied cell shows
    that velocity and V is its length."""
    xs, ys = np.meshgrid(np.arange(10.0, 90.0, 8.0), np.arange(10.0, 90.0, 8.0))
    pos = np.stack([xs.ravel(), ys.ravel()], -1)
    n = len(pos)
    vel = np.tile([12.0, -5.0], (n, 1))
    scene = gj.make_scene(pos, np.full(n, 1.0), vel, walls=False, gravity=False, frequency=20.0, amplitude=0.0,
                          dtype="float64")
    r = gj.run(scene, cycles=2, record=gj.Record(snapshots=True))
    f = velocity_field(r, discard_cycles=1, cycles=1, cells=10)
    occupied = ~np.isnan(f["vx"])
    assert occupied.sum() >= 50
    tol = TOL["float64"]["velocity_field"]
    np.testing.assert_allclose(f["vx"][occupied], 12.0, rtol=tol)
    np.testing.assert_allclose(f["vy"][occupied], -5.0, rtol=tol)
    assert f["max_collective_velocity"] == pytest.approx(13.0, rel=tol)


@pytest.mark.slow
def test_two_dissipation_estimates_agree_at_the_convective_point():
    """f = 20 Hz, A omega = 600 cm/s: wall power (i) and contact dissipation (ii) within 3 %
    over the averaging window (10 cycles discarded, 30 averaged).

    Their difference over a window is the change of the stored energy across it (the ledger
    balances to 5e-4), divided by the work in the window: a fluctuation that falls as
    1 / window. Measured (float64): over 10 averaged cycles 0.1-4.0 % on seeds 0-6 (2 of 14
    runs above 3 %), over 30 cycles 0.5-1.2 % (seeds 0, 1, 5); the first 2 cycles after the fluidized
    start differ by ~130 % (the start's energy draining), hence the discarded cycles."""
    point, result = fast_cooling(20.0, 600.0, discard=10, average=30)
    assert point.power_mismatch < TOL["float32"]["power_mismatch"]
    assert point.damping > 0 and point.damping_lab_frame > point.damping
    assert point.balance_error < TOL["float32"]["balance_averaged"]  # fast_cooling: the paper scene, float32


@pytest.mark.slow  # end to end or long: the full suite runs it
def test_slow_cooling_keeps_lab_velocities_at_the_switch():
    scene = gj.paper_scene(frequency=20.0, velocity=720.0, n_grains=100)
    state = gj.run(scene, cycles=1).state
    nxt = continue_scene(scene, state, 600.0 / (2 * math.pi * 20.0))
    u_old, u_new = 720.0, 600.0  # container velocity at phase 0 = A omega
    np.testing.assert_allclose(nxt.velocity[:, 0] + u_new, np.asarray(state.velocity[:, 0]) + u_old,
                               rtol=TOL["float32"]["continuation"])  # the paper scene's default dtype
    np.testing.assert_allclose(nxt.position, np.asarray(state.position))
    np.testing.assert_allclose(np.asarray(nxt.params.radius), np.asarray(scene.params.radius))
    assert nxt.amplitude == pytest.approx(600.0 / (2 * math.pi * 20.0))
    gj.run(nxt, cycles=1)  # runs from the overlapping end state


def test_slow_cooling_amplitudes_end_on_the_velocity_asked_for():
    """The default ladder lands on the stop velocity, in equal log steps of at most 1.2, and no
    more of them than the fixed 1.2 ladder needs to get there; 1000 -> 600 cm/s: 3 steps."""
    omega = 2 * math.pi * 20.0
    for start, stop in [(1000.0, 600.0), (2000.0, 600.0), (2000.0, 1.0), (700.0, 600.0), (720.0, 600.0)]:
        v = np.array(slow_cooling_amplitudes(start, stop, 20.0)) * omega
        ratios = v[:-1] / v[1:]
        assert v[0] == pytest.approx(start) and v[-1] == pytest.approx(stop, rel=1e-12)
        assert np.all(ratios <= 1.2 * (1 + 1e-12)) and np.allclose(ratios, ratios[0])
        assert len(v) - 1 == math.ceil(math.log(start / stop) / math.log(1.2) - 1e-9)
    v = np.array(slow_cooling_amplitudes(1000.0, 600.0, 20.0)) * omega
    np.testing.assert_allclose(v, [1000.0, 1000.0 * 0.6 ** (1 / 3), 1000.0 * 0.6 ** (2 / 3), 600.0])
    assert slow_cooling_amplitudes(600.0, 600.0, 20.0) == pytest.approx([600.0 / omega])


def test_slow_cooling_amplitudes_fixed_ratio_divide_by_1_2():
    amps = slow_cooling_amplitudes(2000.0, 600.0, 20.0, end_on_stop=False)
    v = np.array(amps) * 2 * math.pi * 20.0
    np.testing.assert_allclose(v[:-1] / v[1:], 1.2)
    assert v[0] == pytest.approx(2000.0) and v[-1] >= 600.0 and v[-1] / 1.2 < 600.0


def test_velocity_field_removes_the_drive_oscillation():
    """Free grains (no walls, no gravity) in a shaken container frame oscillate at the drive
    with amplitude A but do not drift: their cycle-averaged velocity is their initial lab-frame
    drift, not the ~A omega of the instantaneous container-frame velocity."""
    xs, ys = np.meshgrid(np.arange(20.0, 80.0, 8.0), np.arange(20.0, 80.0, 8.0))
    pos = np.stack([xs.ravel(), ys.ravel()], -1)
    n = len(pos)
    omega = 2 * math.pi * 20.0
    A = 1.0
    vel = np.tile([-A * omega, 0.0], (n, 1))  # at rest in the lab at t = 0
    scene = gj.make_scene(pos, np.full(n, 1.0), vel, walls=False, gravity=False, frequency=20.0, amplitude=A,
                          dtype="float64")
    r = gj.run(scene, cycles=3, record=gj.Record(snapshots=True))
    f = velocity_field(r, cells=10)
    occupied = ~np.isnan(f["vx"])
    assert occupied.sum() >= 20
    # at rest in the lab = moving with -x'(t) in the container frame, which averages to 0
    assert np.nanmax(np.hypot(f["vx"], f["vy"])) < TOL["float64"]["drive_removed"] * A * omega


@pytest.mark.slow  # an end-to-end form of what the fast lane checks in smaller tests
def test_velocity_field_in_float32_long_times():
    """float32 times drift from whole multiples of the period; the cycle check uses steps."""
    scene = gj.paper_scene(n_grains=60, frequency=40.0, velocity=300.0, dtype="float32")
    r = gj.run(scene, cycles=12, record=gj.Record(snapshots=True))
    f = velocity_field(r, discard_cycles=2)
    assert np.isfinite(f["max_collective_velocity"])
    assert list(np.diff(r.snapshots["step"])) == [scene.steps_per_cycle] * 12
