"""The simulated rig: sensors, stimulator, fixture and clock around a virtual participant.

The rig is driven the way the runner drives it (start, then read / set_pulses / wait_until) and
checked against hand-computed statics, scipy's solve_ivp and brentq, and ERRATA's eq. 2.7.
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from fesrun.errors import InputError, SafetyLimitError
from fesrun.models import simulate
from fesrun.rig import SimRigConfig, StimulationLimits, make_sim_rig
from fesrun.io.subjects import find_virtual_subject, load_subject

PARTICIPANTS = ["P1", "P2", "P3", "SCI1"]
LIMITS = StimulationLimits(max_mA=80.0, slew_mA_per_s=2000.0)


@functools.lru_cache(maxsize=None)
def subject(name):
    return load_subject(find_virtual_subject(name))


def make_rig(name, seed=0, realtime=False, **config):
    return make_sim_rig(subject(name), SimRigConfig(**config), LIMITS, seed=seed, realtime=realtime)


# -- independent physics ------------------------------------------------------------------------------

def tau_p(phi, phi_dot, k):
    return (k.d1 * (phi - k.phi0) + k.d2 * phi_dot + k.d3 * math.exp(k.d4 * phi)
            - k.d5 * math.exp(k.d6 * phi))


def psi_l(phi, k):
    return k.c2 * phi * phi + k.c1 * phi + k.c0


def mgl(k):
    return k.beta / k.alpha


def u_of_current(current_mA, s):
    """ERRATA eq. 2.7: u = clip((I - I_t)/(I_s - I_t), 0, 1)."""
    st = s.stimulation
    return min(max((current_mA - st.threshold_mA) / (st.saturation_mA - st.threshold_mA), 0.0), 1.0)


def free_leg(t, x, u, s):
    """x = [phi, phi_dot, a, mu] in anatomical coordinates: J phi'' = mgl cos phi - tau_p - tau_a."""
    k, f = s.knee, s.fatigue
    phi, phi_dot, a, mu = x
    psi_v = max(0.0, 1.0 + k.c3 * phi_dot)
    tau_ext = tau_p(phi, phi_dot, k) + psi_l(phi, k) * psi_v * a * mu - mgl(k) * math.cos(phi)
    return [phi_dot, -k.alpha * tau_ext, (u - a) / s.Ta,
            (f.mu_min - mu) * a / f.T_f + (1.0 - mu) * (1.0 - a) / f.T_r]


def muscle(t, x, u, s):
    f = s.fatigue
    a, mu = x
    return [(u - a) / s.Ta, (f.mu_min - mu) * a / f.T_f + (1.0 - mu) * (1.0 - a) / f.T_r]


def integrate_held(fun, t, u, x0, s):
    """solve_ivp of ``fun`` with u[k] held on [t[k], t[k+1]]; the state at every t[k]."""
    out = [np.asarray(x0, dtype=float)]
    x = out[0]
    for k in range(len(t) - 1):
        sol = solve_ivp(fun, (t[k], t[k + 1]), x, args=(u[k], s), method="DOP853", rtol=1e-10, atol=1e-12)
        x = sol.y[:, -1]
        out.append(x)
    return np.array(out)


def rest_angle_ref(k):
    f = lambda phi: tau_p(phi, 0.0, k) - mgl(k) * math.cos(phi)  # noqa: E731
    grid = np.linspace(-0.2, 2.5, 2701)
    vals = np.array([f(g) for g in grid])
    i = np.nonzero((vals[:-1] < 0) & (vals[1:] >= 0))[0]
    assert i.size == 1
    return brentq(f, grid[i[0]], grid[i[0] + 1], xtol=1e-14, rtol=1e-14)


def drive(rig, times, current):
    """The runner's loop: read, command, wait. ``current`` maps time to the commanded mA.

    Returns the readings, the applied currents (held from each time to the next) and the plant's
    true knee angle at each reading.
    """
    readings, applied, true_phi = [], [], []
    for k, t in enumerate(times):
        r = rig.sensors.read()
        readings.append(r)
        true_phi.append(rig.plant.knee_rad())
        applied.append(rig.stimulator.set_pulses(1, current(t), 400.0))
        if k + 1 < len(times):
            rig.clock.wait_until(times[k + 1])
    return readings, np.array(applied), np.array(true_phi)


# -- encoder --------------------------------------------------------------------------------------------

def test_encoder_counts_are_integers_at_4096_per_rev():
    rig = make_rig("P1", load_cell_noise_N=0.0)
    rig.stimulator.start(35.0, 400.0)
    times = np.arange(0.0, 2.0, 0.005)
    readings, _, true_phi = drive(rig, times, lambda t: 60.0 if t > 0.2 else 0.0)
    counts = [r.encoder_counts for r in readings]
    assert all(type(c) is int for c in counts)
    cal = rig.calibration
    assert math.degrees(cal.knee_rad(1) - cal.knee_rad(0)) == pytest.approx(360.0 / 4096.0, rel=1e-12)
    measured = cal.knee_rad(np.array(counts))
    # quantisation: within half a count of the true angle, and the leg moved over many counts
    assert np.max(np.abs(measured - true_phi)) <= 0.5 * 2 * math.pi / 4096 + 1e-12
    assert len(set(counts)) > 100
    deg = np.degrees(measured) / (360.0 / 4096.0)
    np.testing.assert_allclose(deg, np.round(deg), atol=1e-9)


# -- load cell: statics ---------------------------------------------------------------------------------

LOCK_ANGLES_DEG = [20.0, 45.0, 70.0, 95.0]


@pytest.mark.parametrize("name", PARTICIPANTS)
@pytest.mark.parametrize("deg", LOCK_ANGLES_DEG)
def test_locked_relaxed_leg_force_is_passive_plus_gravity(name, deg):
    rig = make_rig(name, load_cell_noise_N=0.0)
    k = subject(name).knee
    phi = math.radians(deg)
    rig.fixture.lock(phi)
    rig.clock.wait_until(2.5)                      # the arm has arrived and stopped
    r = rig.sensors.read()
    expected = tau_p(phi, 0.0, k) - mgl(k) * math.cos(phi)
    assert rig.calibration.torque_Nm(r.force_N) == pytest.approx(expected, rel=1e-10, abs=1e-10)
    assert r.force_N * 0.30 == pytest.approx(expected, rel=1e-10, abs=1e-10)
    assert abs(rig.calibration.knee_rad(r.encoder_counts) - phi) <= math.pi / 4096 + 1e-12


@pytest.mark.parametrize("name", PARTICIPANTS)
@pytest.mark.parametrize("deg", [30.0, 60.0])
def test_locked_leg_at_saturation_force(name, deg):
    s = subject(name)
    k = s.knee
    rig = make_rig(name, load_cell_noise_N=0.0)
    phi = math.radians(deg)
    rig.fixture.lock(phi)
    rig.clock.wait_until(2.0)
    rig.stimulator.start(35.0, 400.0)
    times = 2.0 + np.arange(0.0, 3.0 + 1e-9, 0.01)
    readings, applied, _ = drive(rig, times, lambda t: 80.0)
    assert applied[-1] == 80.0 and u_of_current(80.0, s) == 1.0   # at (or beyond) saturation
    # independent: the muscle from rest (a = 0, mu = 1) driven by the applied currents
    u = [u_of_current(c, s) for c in applied]
    am = integrate_held(muscle, times, u, [0.0, 1.0], s)
    a, mu = am[-1]
    assert a > 0.999                                               # the activation has settled
    force_torque = readings[-1].force_N * rig.calibration.lever_m
    expected = psi_l(phi, k) * a * mu + tau_p(phi, 0.0, k) - mgl(k) * math.cos(phi)
    # tolerance: 1e-7 of the active term (the total can be a small difference of large torques, and
    # the plant's RK4 at 1 ms carries ~1e-9 relative error in a for SCI1's Ta = 20 ms)
    tol = 1e-7 * psi_l(phi, k)
    assert force_torque == pytest.approx(expected, abs=tol)
    # fatigue is visible: fresh-muscle torque would be too high (SCI1 strongly, P-participants a little)
    fresh = psi_l(phi, k) + tau_p(phi, 0.0, k) - mgl(k) * math.cos(phi)
    assert fresh - force_torque > 1e-3 * abs(fresh)
    # and every sample of the recording follows the same statics
    for r, (a_k, mu_k) in zip(readings, am):
        assert r.force_N * 0.30 == pytest.approx(
            psi_l(phi, k) * a_k * mu_k + tau_p(phi, 0.0, k) - mgl(k) * math.cos(phi), abs=tol)


def test_moving_arm_load_includes_inertia_and_damping():
    """During the lock move: force * lever = tau_p(phi, phi') - mgl cos phi + J phi'' (no stimulation),
    with phi', phi'' from finite differences of the true angle."""
    s = subject("P2")
    k = s.knee
    rig = make_rig("P2", load_cell_noise_N=0.0)
    rig.fixture.lock(math.radians(25.0))
    h = 1e-3
    phis, torques = [], []
    for i in range(1, 400):
        rig.clock.wait_until(i * h)
        phis.append(rig.plant.knee_rad())
        torques.append(rig.sensors.read().force_N * rig.calibration.lever_m)
    phis, torques = np.array(phis), np.array(torques)
    phi_dot = (phis[2:] - phis[:-2]) / (2 * h)
    phi_ddot = (phis[2:] - 2 * phis[1:-1] + phis[:-2]) / h ** 2
    expected = np.array([tau_p(p, pd, k) - mgl(k) * math.cos(p) + pdd / k.alpha
                         for p, pd, pdd in zip(phis[1:-1], phi_dot, phi_ddot)])
    np.testing.assert_allclose(torques[1:-1], expected, atol=1e-4)
    assert np.max(np.abs(phi_ddot)) / k.alpha > 1.0            # inertia was a sizeable part


# -- load cell: noise and seeds -------------------------------------------------------------------------

@pytest.mark.parametrize("noise", [0.5, 2.0])
def test_load_cell_noise_std_matches_config(noise):
    rig = make_rig("P1", seed=3, load_cell_noise_N=noise)
    k = subject("P1").knee
    phi = math.radians(45.0)
    rig.fixture.lock(phi)
    rig.clock.wait_until(2.0)
    forces = np.array([rig.sensors.read().force_N for _ in range(20000)])
    true_force = (tau_p(phi, 0.0, k) - mgl(k) * math.cos(phi)) / 0.30
    assert np.std(forces) == pytest.approx(noise, rel=0.03)
    assert np.mean(forces) == pytest.approx(true_force, abs=4 * noise / math.sqrt(forces.size))


def _session_readings(seed):
    rig = make_rig("P3", seed=seed)
    rig.stimulator.start(35.0, 400.0)
    times = np.arange(0.0, 1.0, 0.01)
    rig.fixture.lock(math.radians(50.0))
    readings, applied, _ = drive(rig, times, lambda t: 70.0 if t > 0.3 else 0.0)
    rig.fixture.release()
    more, _, _ = drive(rig, 1.0 + times, lambda t: 0.0)
    return readings + more


def test_same_seed_same_readings_different_seed_different_noise():
    a, b, c = _session_readings(11), _session_readings(11), _session_readings(12)
    assert a == b
    assert [r.encoder_counts for r in a] == [r.encoder_counts for r in c]   # the noise is only on the force
    forces_a = np.array([r.force_N for r in a])
    forces_c = np.array([r.force_N for r in c])
    assert np.all(forces_a != forces_c)
    # the difference is noise of the configured size (two independent 0.5 N draws)
    assert np.std(forces_a - forces_c) == pytest.approx(0.5 * math.sqrt(2), rel=0.25)


# -- stimulator -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("res", [1.0, 2.0, 0.5, 3.0])
def test_stimulator_applies_currents_on_its_grid(res):
    s = subject("P2")
    rig = make_rig("P2", current_resolution_mA=res)
    assert rig.stimulator.resolution_mA == res
    rig.stimulator.start(35.0, 400.0)
    rng = np.random.default_rng(50)
    commands = rng.uniform(0.0, 95.0, 300)
    t = 0.0
    for cmd in commands:
        t += 0.02
        rig.clock.wait_until(t)
        applied = rig.stimulator.set_pulses(1, float(cmd), 400.0)
        steps = applied / res
        assert abs(steps - round(steps)) < 1e-9
        assert 0.0 <= applied <= 80.0
        assert rig.plant.current_mA == applied
        assert rig.plant.u == pytest.approx(u_of_current(applied, s), abs=1e-15)
        assert abs(applied - min(cmd, 80.0)) <= res + 1e-9 or rig.stimulator.last_clamp == "slew"


def test_stimulator_other_channels_do_not_drive_the_quadriceps():
    rig = make_rig("P1")
    rig.stimulator.start(35.0, 400.0)
    rig.clock.wait_until(1.0)
    assert rig.stimulator.set_pulses(3, 50.0, 400.0) == 0.0        # slew from this channel's zero
    rig.clock.wait_until(1.1)
    assert rig.stimulator.set_pulses(3, 50.0, 400.0) == 50.0
    assert rig.plant.current_mA == 0.0 and rig.plant.u == 0.0


@pytest.mark.parametrize("action,error,match", [
    (lambda rig: rig.stimulator.set_pulses(1, 10.0, 400.0), SafetyLimitError, "after stop"),
    (lambda rig: (rig.stimulator.start(35.0, 400.0), rig.stimulator.set_pulses(9, 10.0, 400.0)),
     ValueError, "channel 9 does not exist"),
    (lambda rig: (rig.stimulator.start(35.0, 400.0), rig.stimulator.set_pulses(1, float("nan"), 400.0)),
     SafetyLimitError, "not a finite number"),
])
def test_stimulator_errors_stop_the_plant_current(action, error, match):
    rig = make_rig("P1")
    with pytest.raises(error, match=match):
        action(rig)
    assert rig.stimulator.stopped
    assert rig.plant.current_mA == 0.0


def test_stimulator_ceiling_is_reported():
    rig = make_rig("P1")
    rig.stimulator.start(35.0, 400.0)
    rig.stimulator.set_pulses(1, 0.0, 400.0)
    rig.clock.wait_until(1.0)
    assert rig.stimulator.set_pulses(1, 120.0, 400.0) == 80.0
    assert rig.stimulator.last_clamp == "ceiling"
    assert rig.plant.current_mA == 80.0


def test_unknown_virtual_participant():
    with pytest.raises(InputError, match="no virtual participant 'P9'.*P1, P2, P3, SCI1"):
        find_virtual_subject("P9")


# -- free leg -------------------------------------------------------------------------------------------

def _profile(t):
    if t < 0.5:
        return 0.0
    if t < 2.0:
        return 60.0
    if t < 3.0:
        return 45.0
    return 0.0


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_free_plant_matches_simulate_and_solve_ivp(name):
    s = subject(name)
    k = s.knee
    rig = make_rig(name, load_cell_noise_N=0.0)
    rig.stimulator.start(35.0, 400.0)
    rng = np.random.default_rng(60)
    times = np.cumsum(np.concatenate([[0.0], rng.uniform(0.004, 0.016, 320)]))     # irregular samples
    x0 = rig.plant.x
    readings, applied, true_phi = drive(rig, times, _profile)
    assert all(r.force_N == 0.0 for r in readings)           # free arm: nothing on the load cell
    u = np.array([u_of_current(c, s) for c in applied])
    assert u.max() > 0.3
    # fesrun's offline simulator on the same input (same integrator: a consistency check; the real
    # check is scipy's, below)
    x = simulate(s.leg_params(), times, u, x0)
    phi_sim = math.pi / 2 - x[:, 0] - k.theta_eq
    np.testing.assert_allclose(true_phi, phi_sim, atol=1e-9)
    # scipy, from the hand-written anatomical-angle dynamics, starting at our own rest angle
    ref = integrate_held(free_leg, times, u, [rest_angle_ref(k), 0.0, 0.0, 1.0], s)
    assert np.max(np.abs(true_phi - ref[:, 0])) < 1e-5
    assert np.ptp(true_phi) > math.radians(10.0)             # the stimulation moved the leg


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_locked_then_released_leg_swings(name):
    s = subject(name)
    k = s.knee
    rig = make_rig(name, load_cell_noise_N=0.0)
    phi_lock = math.radians(15.0)
    rig.fixture.lock(phi_lock)
    rig.clock.wait_until(2.0)
    assert rig.plant.knee_rad() == pytest.approx(phi_lock, abs=1e-12)
    assert rig.sensors.read().force_N != 0.0                  # held: the cell carries the leg
    rig.fixture.release()
    times = 2.0 + np.arange(0.0, 4.0 + 1e-9, 0.01)
    phis = []
    for t in times:
        rig.clock.wait_until(t)
        phis.append(rig.plant.knee_rad())
        assert rig.sensors.read().force_N == 0.0
    phis = np.array(phis)
    ref = integrate_held(free_leg, times, np.zeros_like(times), [phi_lock, 0.0, 0.0, 1.0], s)
    assert np.max(np.abs(phis - ref[:, 0])) < 1e-5
    phi_rest = rest_angle_ref(k)
    assert phis.max() - phi_lock > 0.8 * (phi_rest - phi_lock)     # it fell most of the way to rest
    if name == "P1":                                                 # underdamped: it overshoots rest
        assert phis.max() > phi_rest + math.radians(1.0)


@pytest.mark.parametrize("name", PARTICIPANTS)
def test_plant_rest_angle_matches_root_finding(name):
    rig = make_rig(name)
    k = subject(name).knee
    ref = rest_angle_ref(k)
    assert rig.plant.rest_angle() == pytest.approx(ref, abs=1e-9)
    # the plant starts there and stays there unstimulated
    assert rig.plant.knee_rad() == pytest.approx(ref, abs=1e-9)
    rig.clock.wait_until(1.0)
    assert rig.plant.knee_rad() == pytest.approx(ref, abs=1e-9)


# -- clock ----------------------------------------------------------------------------------------------

def test_realtime_clock_paces_at_wall_speed():
    t0 = time.monotonic()
    rig = make_rig("P1", realtime=True)
    rig.stimulator.start(35.0, 400.0)
    drive(rig, np.arange(0.0, 0.3 + 1e-9, 0.01), lambda t: 40.0)
    wall = time.monotonic() - t0
    assert rig.plant.t == pytest.approx(0.3)
    assert 0.3 <= rig.clock.now() < 0.3 + 2.0         # realtime "now" is never behind the wall clock
    assert 0.28 <= wall < 3.0                          # loose above: a loaded machine is slower, never faster


def test_realtime_time_keeps_running_between_steps():
    """A pause (fits between steps) passes for the plant too, so the next step is not late."""
    rig = make_rig("P1", realtime=True)
    rig.stimulator.start(35.0, 400.0)
    drive(rig, np.arange(0.0, 0.1 + 1e-9, 0.01), lambda t: 0.0)
    time.sleep(0.3)                                    # the session fits something
    t0 = rig.clock.now()
    assert t0 >= 0.1 + 0.3
    lateness = [rig.clock.wait_until(t0 + k * 0.01) for k in range(1, 11)]
    assert max(lateness) < 0.01
    assert rig.plant.t == pytest.approx(t0 + 0.1)


def test_simulated_clock_is_never_late_and_exact():
    rig = make_rig("P1")
    rig.stimulator.start(35.0, 400.0)
    for t in np.arange(0.01, 1.0, 0.01):
        assert rig.clock.wait_until(t) == 0.0
        assert rig.clock.now() == t
    # waiting for a time already past changes nothing
    assert rig.clock.wait_until(0.5) == 0.0
    assert rig.clock.now() == pytest.approx(0.99)
