r"""The fatigue-compensating NN backstepping controller of chapter 3 (``fc``, eq. 3.12-3.46).

Signals, in the controller frame (``q`` = shank angle theta in rad, extension positive):

* tracking error :math:`e = q_d - q` (eq. 3.12) and filtered error :math:`r = \dot e + \alpha e`
  (eq. 3.13), with :math:`\dot q` the filtered difference of the encoder angle
  (:class:`~fesrun.control.estimators.VelocityFilter`);
* activation and fitness estimates :math:`\hat x, \hat\mu` integrated from the applied stimulation
  with the subject's fitted ``Ta`` and fatigue parameters (eq. 3.27, 3.28;
  :class:`~fesrun.control.estimators.MuscleEstimator`);
* NN input :math:`y = [1, q, \dot q, \ddot q_d, \hat x, e, r]^T` (eq. 3.33) and the three-layer
  NN :math:`\hat S = \hat W^T\sigma(\hat U^T y)` with a sigmoid hidden layer and a bias "1"
  prepended to :math:`\sigma` (eq. 3.14, 3.15, 3.37);
* weight updates :math:`\dot{\hat W} = \mathrm{proj}(\Gamma_1\hat\sigma r)`,
  :math:`\dot{\hat U} = \mathrm{proj}(\Gamma_2 y(\hat\sigma'^T\hat W r)^T)` (eq. 3.38), with
  :math:`\Gamma_i = \gamma_i I`, integrated by explicit Euler over each sample, the projection
  keeping :math:`\|\hat W\|_F \le W_B` and :math:`\|\hat U\|_F \le U_B` (Property 2, eq. 3.20,
  which bounds the squared norms; here the bounds are on the norms themselves);
* virtual control (desired activation) :math:`x_d = \hat\mu^{-1}(\hat S + k_s r)` (eq. 3.36),
  backstepping error :math:`e_x = \hat x - x_d` (eq. 3.40);
* stimulation, eq. 3.45 in normalised stimulation (eq. 4.5 maps it to mA with the subject's
  threshold and saturation), with :math:`\hat w/2 = 1/T_a` (ERRATA eq. 3.4):

  .. math:: u = \frac{2}{\hat w}\left(\dot x_d + \frac{\hat w}{2}\hat x + \hat\mu r - k e_x\right)
               = \hat x + T_a(\dot x_d + \hat\mu r - k e_x)

  so that, while ``u`` is inside [0, 1], :math:`\dot e_x = \hat\mu r - k e_x` (eq. 3.46).
  :math:`\dot x_d` is not available in closed form (it holds :math:`\dot r`, hence the
  acceleration): it is the filtered difference of :math:`x_d` over the samples (a
  :class:`~fesrun.control.estimators.VelocityFilter` applied to :math:`x_d`).

Table 3.1's ``K`` equals :math:`\hat w/2` for every leg (12.5/2 = 6.25, 10.5/2 = 5.3, ...), so ``k``
defaults to :math:`1/T_a` of the subject file. With that choice the law reduces to
:math:`u = x_d + T_a\dot x_d + T_a\hat\mu r`: the activation lag is inverted on the desired
activation.

The source does not give the number of hidden neurons, :math:`\Gamma_1, \Gamma_2`, the initial
weights or the weight bounds; the defaults here are assumptions, chosen so that the controller
tracks the source's sinusoid on the virtual participants better than the PD of Table 3.1 (see
``tests/control/test_fatigue_comp.py``). The initial weights are drawn from a seeded generator, so
a trial is reproducible; :meth:`FatigueCompController.reset` draws them again from the same seed.

The analysis of section 3.3 treats the recruitment curve as linear (eq. 3.44 with
:math:`sat[v] = v`); here ``u`` is clipped to [0, 1] and the weights keep adapting while it is, as
eq. 3.38 has it. :math:`\hat\mu` is floored at 1e-3 in the division of eq. 3.36 (a fitted
:math:`\hat\mu_{min}` may be ~0). A NaN or absurd angle or reference stimulates nothing for that
sample and leaves the state alone.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ..actuators import QUADRICEPS
from ..errors import InputError
from ..models.subject import Subject
from ..settings import Key
from .base import Command, Reference, clip_unit, elapsed_intervals, plausible_angle, plausible_reference
from .estimators import MuscleEstimator, VelocityFilter

STIM = QUADRICEPS.name

N_INPUTS = 7          # y of eq. 3.33, the bias "1" included
_MU_FLOOR = 1e-3      # eq. 3.27 keeps mu_hat > 0, but mu_min may be ~0 (Table 3.1 subject 3 RL): no 1/0


def sigmoid(z: np.ndarray) -> np.ndarray:
    """Logistic function, overflow-free for any finite or infinite input."""
    return 0.5 * (1.0 + np.tanh(0.5 * z))


def project_to_ball(m: np.ndarray, bound: float) -> np.ndarray:
    """Return ``m`` scaled back onto the Frobenius ball of radius ``bound`` if it left it (eq. 3.38's proj).

    The norm is taken of ``m`` scaled by its largest entry, so that entries near the float limit
    (a wild measurement times the gain) don't overflow it.
    """
    peak = float(np.max(np.abs(m)))
    if peak == 0.0:
        return m
    norm = peak * float(np.linalg.norm(m / peak))
    if norm > bound:
        return m * (bound / norm)
    return m


class ThreeLayerNN:
    r"""The three-layer NN of eq. 3.14/3.15/3.37 with the projection update of eq. 3.38.

    :math:`\hat S = \hat W^T\sigma(\hat U^T y)`, :math:`\hat U \in R^{7\times N_2}`,
    :math:`\hat W \in R^{(N_2+1)}` (one output), :math:`\sigma = [1, s(\hat U^T y)]` with the
    logistic ``s``.

    Parameters
    ----------
    hidden : int
        :math:`N_2`, hidden neurons.
    gamma_W, gamma_U : float
        :math:`\Gamma_1 = \gamma_W I`, :math:`\Gamma_2 = \gamma_U I`.
    W_bound, U_bound : float
        Frobenius-norm bounds of the weight estimates (Property 2).
    W_init, U_init : float
        Standard deviations of the initial weights (normal, then projected into the bounds).
    seed : int
        Seed of the initial weights.
    """

    def __init__(self, hidden: int, gamma_W: float, gamma_U: float, W_bound: float, U_bound: float,
                 W_init: float, U_init: float, seed: int):
        self.hidden = hidden
        self.gamma_W, self.gamma_U = gamma_W, gamma_U
        self.W_bound, self.U_bound = W_bound, U_bound
        self.W_init, self.U_init, self.seed = W_init, U_init, seed
        self.init_weights()

    def init_weights(self) -> None:
        """Draw the initial weights from the seed (the same every time)."""
        rng = np.random.default_rng(self.seed)
        self.U = project_to_ball(rng.normal(0.0, self.U_init, (N_INPUTS, self.hidden)), self.U_bound)
        self.W = project_to_ball(rng.normal(0.0, self.W_init, self.hidden + 1), self.W_bound)
        self._s = np.full(self.hidden, 0.5)

    def output(self, y: np.ndarray) -> float:
        r"""Return :math:`\hat S(y)` (eq. 3.37) and keep the hidden layer for :meth:`learn`."""
        self._s = sigmoid(self.U.T @ y)
        return float(self.W[0] + self.W[1:] @ self._s)

    def learn(self, y: np.ndarray, r: float, dt_s: float) -> None:
        r"""One Euler step of eq. 3.38 at the last :meth:`output`'s input, then the projection.

        :math:`\hat\sigma'^T\hat W` is :math:`s(1-s)` times the hidden-to-output weights (the
        bias row of :math:`\sigma'` is zero). Both updates use the weights before the step.
        """
        s = self._s
        with np.errstate(over="ignore", invalid="ignore"):     # checked below
            back = s * (1.0 - s) * self.W[1:] * r                 # sigma'^T W r, shape (N2,)
            W = self.W + (dt_s * self.gamma_W * r) * np.concatenate(([1.0], s))
            U = self.U + (dt_s * self.gamma_U) * np.outer(y, back)
        if np.all(np.isfinite(W)) and np.all(np.isfinite(U)):  # a glitch must not poison the weights
            self.W = project_to_ball(W, self.W_bound)
            self.U = project_to_ball(U, self.U_bound)


class FatigueCompController:
    r"""Chapter 3's fatigue-compensating controller (see the module docstring for the equations).

    Parameters
    ----------
    dt_s : float
        Sample interval in s.
    Ta : float
        Fitted activation time constant in s (:math:`2/\hat w`).
    muscle : MuscleEstimator
        Activation and fitness estimates (eq. 3.27, 3.28).
    nn : ThreeLayerNN
    k_s : float
        :math:`k_s` of eq. 3.36, normalised activation per rad/s.
    alpha : float
        :math:`\alpha` of eq. 3.13 in 1/s.
    k : float
        :math:`k` of eq. 3.45 in 1/s.
    velocity_cutoff_Hz : float
        Corner of the angle's filtered difference.
    xd_rate_cutoff_Hz : float
        Corner of the filtered difference that gives :math:`\dot x_d`.
    """

    name = "fc"
    actuators = (QUADRICEPS.name,)
    estimate_names = ("velocity_rad_s", "activation", "fitness", "error_rad", "filtered_error_rad_s",
                      "desired_activation", "nn_output")

    def __init__(self, dt_s: float, Ta: float, muscle: MuscleEstimator, nn: ThreeLayerNN, k_s: float, alpha: float,
                 k: float, velocity_cutoff_Hz: float, xd_rate_cutoff_Hz: float):
        self.dt_s = dt_s
        self.Ta = Ta
        self.muscle = muscle
        self.nn = nn
        self.k_s, self.alpha, self.k = k_s, alpha, k
        self.velocity = VelocityFilter(dt_s, velocity_cutoff_Hz)
        self.xd_rate_cutoff_Hz = xd_rate_cutoff_Hz
        self.reset(0.0, 0.0)

    def reset(self, t_s: float, theta_rad: float) -> None:
        """Start a trial: shank at rest at ``theta_rad``, rested muscle, initial weights."""
        self.velocity.reset(theta_rad if plausible_angle(theta_rad) else 0.0)
        self.xd_rate = VelocityFilter(self.dt_s, self.xd_rate_cutoff_Hz)   # first x_d: rate 0
        self.muscle.reset()
        self.nn.init_weights()
        self.e = self.r = self.x_d = self.S = 0.0
        self.e_x = 0.0
        self._t_last: float | None = None

    def update(self, t_s: float, theta_rad: float, reference: Reference, applied: Mapping[str, float]) -> Command:
        """Return the stimulation for the interval starting at ``t_s`` (eq. 3.45)."""
        u_applied = clip_unit(applied[STIM])
        for _ in range(elapsed_intervals(t_s, self._t_last, self.dt_s)):
            self.muscle.advance(u_applied)        # x_hat, mu_hat now (eq. 3.27, 3.28)
        self._t_last = t_s
        ref = reference
        if not (plausible_angle(theta_rad) and plausible_reference(ref)):
            return {STIM: 0.0}                    # no usable angle: stimulate nothing, keep the state
        q_dot = self.velocity.update(theta_rad)
        x_hat, mu_hat = self.muscle.activation, max(self.muscle.fitness, _MU_FLOOR)
        self.e = ref.theta_rad - theta_rad                                  # eq. 3.12
        self.r = (ref.theta_dot_rad_s - q_dot) + self.alpha * self.e         # eq. 3.13
        y = np.array([1.0, theta_rad, q_dot, ref.theta_ddot_rad_s2, x_hat, self.e, self.r])   # eq. 3.33
        self.S = self.nn.output(y)                                           # eq. 3.37
        self.x_d = (self.S + self.k_s * self.r) / mu_hat                     # eq. 3.36
        x_d_dot = self.xd_rate.update(self.x_d)                              # filtered difference
        self.e_x = x_hat - self.x_d                                          # eq. 3.40
        u = x_hat + self.Ta * (x_d_dot + mu_hat * self.r - self.k * self.e_x)   # eq. 3.45, 2/w = Ta
        self.nn.learn(y, self.r, self.dt_s)                                  # eq. 3.38, for the next sample
        return {STIM: clip_unit(u)}

    def estimates(self) -> tuple:
        """Velocity (rad/s), activation, fitness, e (rad), r (rad/s), x_d, NN output."""
        return (self.velocity.value, self.muscle.activation, self.muscle.fitness, self.e, self.r, self.x_d,
                self.S)

    def warnings(self) -> list[str]:
        """Nothing to say after a trial."""
        return []


# -- settings and builder ------------------------------------------------------------------------

_ASSUMED = "not in the source; an assumption of fesrun"
KEYS: dict[str, list[Key]] = {
    "fc": [
        Key("k_s", "number", default=0.1, lo=0.0, lo_open=True,
            help="feedback gain k_s of eq. 3.36, activation per rad/s (Table 3.1, subject 1 right leg)"),
        Key("alpha", "number", default=10.0, lo=0.0, lo_open=True,
            help="filtered-error gain alpha of eq. 3.13, 1/s (Table 3.1, subject 1 right leg; the source tuned "
                 "it per leg, 4-10; a leg too slow for the reference tracks better with a smaller one)"),
        Key("k", "number", default=None, lo=0.0, lo_open=True,
            help="backstepping gain k of eq. 3.45, 1/s; default 1/Ta (Table 3.1's K is w/2 for every leg)"),
        Key("hidden_neurons", "int", default=10, lo=1, hi=200, help=f"hidden-layer size N2 ({_ASSUMED})"),
        Key("gamma_W", "number", default=2.0, lo=0.0,
            help=f"adaptation gain of the output weights, Gamma_1 = gamma_W I of eq. 3.38 ({_ASSUMED})"),
        Key("gamma_U", "number", default=2.0, lo=0.0,
            help=f"adaptation gain of the hidden weights, Gamma_2 = gamma_U I of eq. 3.38 ({_ASSUMED})"),
        Key("W_bound", "number", default=10.0, lo=0.0, lo_open=True,
            help=f"Frobenius bound of the output weights, Property 2 ({_ASSUMED})"),
        Key("U_bound", "number", default=20.0, lo=0.0, lo_open=True,
            help=f"Frobenius bound of the hidden weights, Property 2 ({_ASSUMED})"),
        Key("W_init", "number", default=0.01, lo=0.0,
            help=f"standard deviation of the initial output weights ({_ASSUMED})"),
        Key("U_init", "number", default=1.0, lo=0.0,
            help=f"standard deviation of the initial hidden weights ({_ASSUMED})"),
        Key("seed", "int", default=1, lo=0, help="seed of the initial weights (the same trial twice is the same)"),
        Key("velocity_cutoff_Hz", "number", default=10.0, lo=0.0, lo_open=True, hi=500.0,
            help="corner of the angle's filtered difference (q_dot), Hz"),
        Key("xd_rate_cutoff_Hz", "number", default=10.0, lo=0.0, lo_open=True, hi=500.0,
            help="corner of the filtered difference of x_d that eq. 3.45 needs, Hz"),
    ],
}


def build_fc(subject: Subject, dt_s: float, settings: dict, reference_rad=None) -> FatigueCompController:
    """Build the ``fc`` controller from the subject's fitted Ta and fatigue parameters and validated settings."""
    if not dt_s > 0:
        raise InputError(f"the sample interval must be positive, got {dt_s!r} s")
    if not subject.Ta or subject.fatigue is None:        # (Ta = 0: no activation dynamics, eq. 3.45 needs them)
        raise InputError(f"subject {subject.id}: the fc controller needs the fitted activation (Ta) and fatigue "
                         f"(T_f, T_r, mu_min) parameters; identify them first")
    s = settings
    nn = ThreeLayerNN(s["hidden_neurons"], s["gamma_W"], s["gamma_U"], s["W_bound"], s["U_bound"], s["W_init"],
                      s["U_init"], s["seed"])
    k = 1.0 / subject.Ta if s["k"] is None else s["k"]
    return FatigueCompController(dt_s, subject.Ta, MuscleEstimator(dt_s, subject.Ta, subject.fatigue), nn,
                                 s["k_s"], s["alpha"], k, s["velocity_cutoff_Hz"], s["xd_rate_cutoff_Hz"])


BUILDERS = {"fc": build_fc}
