"""The fatigue-compensating controller of chapter 3 (``fc``) on simulated legs it does not know exactly.

Every closed loop runs the controller on a *model* (``loop.identified_model``): Table 3.1's ``Ta``
for the leg or one 15 % off the other way, fatigue time constants 25-30 % off, threshold and
saturation a few mA off, knee parameters within 20 % (the fc controller uses none of them, but
the frame's theta = 0 is the plant's rest, as an identified subject has it).

Expected values come from the source (section 3.5: FC 2.9-5.0 deg against PD 5.1-8.9 deg SSRMS on
the 45 deg / 2 s sinusoid), from Table 3.1 (K = w/2) and from eq. 3.46 itself.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from loop import identified_model, run_closed_loop, sinusoid, virtual

from fesrun.actuators import QUADRICEPS
from fesrun.control.base import ESTIMATE_UNITS, Reference
from fesrun.control.fatigue_comp import BUILDERS, KEYS, ThreeLayerNN
from fesrun.control.pid import BUILDERS as PID_BUILDERS
from fesrun.errors import InputError

DT = 0.01
FC_DEFAULTS = {k.name: k.default for k in KEYS["fc"]}
PD_TABLE_3_1 = {"kp": 1.9, "kd": 0.5, "velocity_cutoff_Hz": 10.0}
# Per-leg tuning, as the source did ("After tuning the controller parameters", Table 3.1 varies
# alpha from 4 to 10). P1 and P2 cannot extend faster than 1/c3 (0.78 and 1.01 rad/s: eq. 2.5's
# psi_v is 0 beyond), and the sinusoid's peak rate is 1.23 rad/s: no controller follows the rise,
# and what counts is to switch on before it and off before the peak, which a small alpha (more
# weight on the rate error in r = e_dot + alpha e) does. With alpha = 10 the fc controller is only
# ~5 % better than the PD there. P3 is fast enough and keeps Table 3.1's subject 1 gains.
FC_TUNED = {"P1": {"alpha": 2.0}, "P2": {"alpha": 2.0}, "P3": {}}

STIM = QUADRICEPS.name


def fc(model, **settings):
    return BUILDERS["fc"](model, DT, {**FC_DEFAULTS, **settings})


class Recording:
    """Wrap a controller and keep its estimates (and an optional probe) after every update."""

    def __init__(self, controller, probe=None):
        self.c = controller
        self.name, self.dt_s, self.estimate_names = controller.name, controller.dt_s, controller.estimate_names
        self.actuators = controller.actuators
        self.rows, self.probes, self.probe = [], [], probe

    def reset(self, t_s, theta_rad):
        self.c.reset(t_s, theta_rad)

    def update(self, t_s, theta_rad, reference, applied):
        out = self.c.update(t_s, theta_rad, reference, applied)
        self.rows.append(self.c.estimates())
        if self.probe is not None:
            self.probes.append(self.probe(self.c))
        return out

    def estimates(self):
        return self.c.estimates()


def test_model_is_not_the_plant():
    for name in ("P1", "P2", "P3"):
        for variant in ("A", "B"):
            plant, model = identified_model(name, variant)
            assert abs(model.Ta / plant.Ta - 1) >= 0.1
            assert abs(model.fatigue.T_f / plant.fatigue.T_f - 1) >= 0.2
            assert abs(model.fatigue.T_r / plant.fatigue.T_r - 1) >= 0.2
            assert abs(model.stimulation.threshold_mA - plant.stimulation.threshold_mA) >= 2.0
            assert model.knee != plant.knee


@pytest.mark.parametrize("variant", ["A", "B"])
@pytest.mark.parametrize("name", ["P1", "P2", "P3"])
def test_fc_tracks_the_sinusoid_better_than_pd(name, variant):
    """Section 3.5 / Table 3.2: 30 s of the 0-45 deg, 2 s sinusoid; SSRMS over 4-30 s."""
    plant, model = identified_model(name, variant)
    ref = sinusoid()
    pd = run_closed_loop(PID_BUILDERS["pd"](model, DT, PD_TABLE_3_1), plant, model, ref, 30.0)
    fcr = run_closed_loop(fc(model, **FC_TUNED[name]), plant, model, ref, 30.0)
    pd_ss, fc_ss = pd.rms_error_deg(4, 30), fcr.rms_error_deg(4, 30)
    print(f"{name}{variant}: SSRMS FC {fc_ss:.2f} deg, PD {pd_ss:.2f} deg")
    assert 4.0 < pd_ss < 15.0          # "several degrees" (source: 5.1-8.9 deg)
    assert fc_ss < 0.75 * pd_ss and fc_ss < pd_ss - 2.0
    assert np.all((fcr.u >= 0) & (fcr.u <= 1))


def test_k_defaults_to_table_3_1s_w_over_2():
    """Table 3.1's K equals w/2 on every leg; with Ta = 2/w (ERRATA eq. 3.4) the default k is 1/Ta."""
    plant = virtual("P1")
    for w, K in [(12.5, 6.25), (10.5, 5.3), (6.67, 3.33), (7.69, 3.85), (8.33, 4.17), (10.53, 5.26)]:
        c = fc(replace(plant, Ta=2.0 / w))
        assert c.k == pytest.approx(K, abs=0.06)
    assert fc(plant, k=3.0).k == 3.0
    assert (FC_DEFAULTS["k_s"], FC_DEFAULTS["alpha"], FC_DEFAULTS["k"]) == (0.1, 10.0, None)


def test_estimates_are_named_with_known_units():
    c = fc(virtual("P1"))
    assert c.estimate_names == ("velocity_rad_s", "activation", "fitness", "error_rad", "filtered_error_rad_s",
                                "desired_activation", "nn_output")
    assert set(c.estimate_names) <= set(ESTIMATE_UNITS)
    c.reset(0.0, 0.0)
    c.update(0.0, 0.0, Reference(0.1), {STIM: 0.0})
    assert len(c.estimates()) == len(c.estimate_names)


def test_fc_needs_the_fitted_muscle_model():
    with pytest.raises(InputError, match="fatigue"):
        fc(replace(virtual("P1"), fatigue=None))


def test_virtual_control_is_eq_3_36():
    """x_d = (S_hat + k_s r) / mu_hat, with the fitness estimate falling as the muscle works."""
    plant, model = identified_model("P2")
    rec = Recording(fc(model, **FC_TUNED["P2"]))
    run_closed_loop(rec, plant, model, sinusoid(), 20.0)
    rows = np.array(rec.rows)
    names = rec.estimate_names
    mu, r, x_d, S = (rows[:, names.index(n)] for n in ("fitness", "filtered_error_rad_s", "desired_activation",
                                                          "nn_output"))
    np.testing.assert_allclose(x_d * mu, S + 0.1 * r, rtol=1e-9, atol=1e-12)
    assert mu[-1] < 0.9                 # it did fatigue, so 1/mu_hat compensates


def test_same_seed_same_trial_and_reset_restarts():
    plant, model = identified_model("P3")
    a = run_closed_loop(fc(model, seed=7), plant, model, sinusoid(), 4.0)
    c = fc(model, seed=7)
    b = run_closed_loop(c, plant, model, sinusoid(), 4.0)
    again = run_closed_loop(c, plant, model, sinusoid(), 4.0)       # reset() restarts from the seed
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.u, again.u)
    other = run_closed_loop(fc(model, seed=8), plant, model, sinusoid(), 4.0)
    assert not np.array_equal(a.u, other.u)


def test_weight_norms_never_exceed_their_bounds():
    """Property 2 / eq. 3.38's projection, over 60 s in closed loop with bounds tight enough to bind."""
    W_B, U_B = 1.0, 4.0
    plant, model = identified_model("P1")
    rec = Recording(fc(model, alpha=2.0, W_bound=W_B, U_bound=U_B),
                    probe=lambda c: (np.linalg.norm(c.nn.W), np.linalg.norm(c.nn.U)))
    run_closed_loop(rec, plant, model, sinusoid(), 60.0)
    norms = np.array(rec.probes)
    assert norms[:, 0].max() <= W_B * (1 + 1e-12)
    assert norms[:, 1].max() <= U_B * (1 + 1e-12)
    assert norms[:, 0].max() > 0.99 * W_B and norms[:, 1].max() > 0.99 * U_B   # the projection acted


def test_nn_update_is_eq_3_38_and_survives_huge_errors():
    nn = ThreeLayerNN(hidden=4, gamma_W=2.0, gamma_U=3.0, W_bound=50.0, U_bound=50.0, W_init=0.3, U_init=0.5, seed=3)
    y = np.array([1.0, 0.3, -0.2, 1.5, 0.4, 0.05, 0.7])
    W0, U0 = nn.W.copy(), nn.U.copy()
    S = nn.output(y)
    s = 1.0 / (1.0 + np.exp(-(U0.T @ y)))
    assert S == pytest.approx(W0[0] + W0[1:] @ s, rel=1e-12)            # eq. 3.37, bias "1" first
    r, dt = 0.7, 0.01
    nn.learn(y, r, dt)
    np.testing.assert_allclose(nn.W, W0 + dt * 2.0 * np.concatenate(([1.0], s)) * r, rtol=1e-12)
    np.testing.assert_allclose(nn.U, U0 + dt * 3.0 * np.outer(y, s * (1 - s) * W0[1:] * r), rtol=1e-12)
    for r in (1e6, -1e9, 1e300):
        nn.output(y)
        nn.learn(y, r, dt)
        assert np.all(np.isfinite(nn.W)) and np.all(np.isfinite(nn.U))
        assert np.linalg.norm(nn.W) <= 50.0 * (1 + 1e-12) and np.linalg.norm(nn.U) <= 50.0 * (1 + 1e-12)
    before = nn.W.copy()
    nn.output(y)
    nn.learn(y, math.inf, dt)
    np.testing.assert_array_equal(nn.W, before)


def test_backstepping_error_follows_eq_3_46():
    r"""While u is inside [0, 1], eq. 3.45 makes :math:`\dot e_x = \hat\mu r - k e_x` (eq. 3.46).

    The shank is held 0.02 rad below a 0.3 rad reference (r = alpha e), the stimulation fed back as
    applied, the NN adapting slowly, so x_d ramps. e_x then relaxes with rate k to its fixed point
    mu_hat r / k. The forward difference of e_x is compared with the trapezoid of the right side;
    what separates them is the zero-order hold of the activation (a factor 1 - dt/(2 Ta), 3 %) and
    the start of the x_d rate filter (the first 0.1 s are left out).
    """
    _, model = identified_model("P1")
    c = fc(model, gamma_W=0.05, gamma_U=0.05)
    c.reset(0.0, 0.28)
    u, rows = 0.0, []
    for k in range(300):
        u = c.update(k * DT, 0.28, Reference(0.3), {STIM: u})[STIM]
        _, x_hat, mu, _, r, x_d, _ = c.estimates()
        rows.append((u, x_hat - x_d, mu * r - c.k * (x_hat - x_d), x_d, mu * r / c.k))
    u, e_x, rhs, x_d, fixed = np.array(rows).T
    assert np.all((u > 0) & (u < 1))
    de_x = np.diff(e_x) / DT
    rhs_mid = 0.5 * (rhs[1:] + rhs[:-1])
    xd_dot = np.diff(x_d) / DT
    keep = slice(10, None)
    tol = 0.04 * (np.abs(rhs_mid) + np.abs(xd_dot)) + 2e-4
    assert np.all(np.abs(de_x - rhs_mid)[keep] <= tol[keep])
    assert abs(e_x[0] - fixed[0]) > 0.05                       # it starts far from the fixed point ...
    assert e_x[-1] == pytest.approx(fixed[-1], rel=0.05)       # ... and ends there (t >> 1/k)
