"""How long the NMPC takes per sample, in closed loop on a simulated participant: its solve and its whole update.

Chapter 4's problem (section 4.3): KNEE3 (eq. 4.6), 0.5 s horizon on 51 grid points, 100 Hz,
Q and R of eq. 4.18, the Riccati terminal weight (eq. 4.12), u in [0, 1], 2 gradient iterations
per sample. The plant is virtual participant P1; the controller's model is the plant file itself
in the frame where theta = 0 is the relaxed rest (exact model). Rest until 5 s, then a 40 deg set
point; 30 s. Printed per line search: per-sample ``solve_ms`` (the solver's solve and shift, as the
controller times it) and ``control_ms`` (the whole ``update``: estimators, equilibrium, terminal
weight, solve) median / p99 / max in ms, and the steady-state RMS error (10-30 s, Table 4.1's
window) in deg. Then the default formulation (fatigue state + offset-free) with a mismatched model,
on the same set point and on a moving reference (section 3.5's 0-45 deg sinusoid, period 2 s),
where the terminal weight changes every sample.

``--against DIR`` runs the chapter 4 case in another checkout of fesrun too (this script, with
DIR first on the import path: it speaks both the current and the 0.1 API), rounds interleaved so
that the machine's load falls on both alike, and prints the ratio of the two solve medians (the
lowest median of each over the rounds). Where CasADi is installed (the ``benchmark`` extra), the
same discretised problem is also solved to optimality by CasADi + IPOPT each sample. Figures, no
asserts on time: the machine's load moves them (the load average is printed).

    .venv/bin/python benchmarks/nmpc_speed.py
    .venv/bin/python benchmarks/nmpc_speed.py --against ../fesrun-0.1      # a checkout of the earlier fesrun
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from checkouts import run_in

try:                                   # fesrun 0.2 (this checkout)
    from fesrun.io.subjects import find_virtual_subject, load_subject
except ImportError:                    # fesrun 0.1, for --against
    from fesrun.subjects import find_virtual_subject, load_subject
from fesrun.control.base import Reference
from fesrun.control.nmpc import KEYS, NMPCController
from fesrun.models import current_for_stimulation, normalized_stimulation
from fesrun.rig.sim import SimPlant

DT_S = 0.01
DURATION_S = 30.0
STEP_AT_S = 5.0
SET_POINT_DEG = 40.0
COUNTS_PER_REV = 4096
CHAPTER4 = {"formulation": "chapter4", "offset_free": False}


@dataclass
class LoopFigures:
    """What one closed-loop run gives: per-sample solve and update times, iterations and the tracking error."""

    solve_ms: np.ndarray
    control_ms: np.ndarray
    iterations: np.ndarray
    ssrms_deg: float
    build_s: float

    def stats(self) -> dict:
        s, c = self.solve_ms, self.control_ms             # every sample, the first after reset too
        return {"solve": [float(np.median(s)), float(np.percentile(s, 99)), float(s.max())],
                "control": [float(np.median(c)), float(np.percentile(c, 99)), float(c.max())],
                "iterations": float(self.iterations.mean()), "ssrms_deg": self.ssrms_deg, "build_s": self.build_s}


def row(label: str, stats: dict) -> str:
    s, c = stats["solve"], stats["control"]
    return (f"{label:<30}{s[0]:>8.4f}{s[1]:>8.4f}{s[2]:>7.3f}{c[0]:>9.4f}{c[1]:>8.4f}{c[2]:>7.3f}"
            f"{stats['iterations']:>6.2f}{stats['ssrms_deg']:>8.3f}")


HEADER = (f"{'':<30}{'solve_ms':^23}{'control_ms (whole update)':^24}\n"
          f"{'':<30}{'median':>8}{'p99':>8}{'max':>7}{'median':>9}{'p99':>8}{'max':>7}{'iter':>6}{'SSRMS':>8}")


def settings(**changes) -> dict:
    """The NMPC's settings: every key's default, then ``changes``."""
    out = {k.name: k.default for k in KEYS["nmpc"]}
    out.update(changes)
    return out


def model_of(plant, c_scale: float = 1.0, ta_scale: float = 1.0, saturation_mA: float = 0.0):
    """The controller's subject file: the plant's, in the frame where theta = 0 is the relaxed rest,
    optionally mismatched (torque-length c0..c2, activation time constant, saturation current)."""
    k = plant.knee
    knee = replace(k, theta_eq=math.pi / 2 - SimPlant(plant).rest_angle(), c0=k.c0 * c_scale, c1=k.c1 * c_scale,
                   c2=k.c2 * c_scale)
    stim = replace(plant.stimulation, saturation_mA=plant.stimulation.saturation_mA + saturation_mA)
    return replace(plant, knee=knee, Ta=plant.Ta * ta_scale, stimulation=stim)


def reference(sinusoid: bool) -> np.ndarray:
    """The set point (rest, then 40 deg at 5 s) or section 3.5's 0-45 deg sinusoid of period 2 s, rad per sample."""
    t = np.arange(round(DURATION_S / DT_S)) * DT_S
    if sinusoid:
        return np.radians(22.5 * (1.0 - np.cos(math.pi * t)))
    return np.where(t >= STEP_AT_S, math.radians(SET_POINT_DEG), 0.0)


def closed_loop(plant, model, nmpc_settings: dict, sinusoid: bool = False, solver_factory=None) -> LoopFigures:
    """Run the NMPC (optionally with its solver replaced) on the simulated plant for 30 s."""
    ref = reference(sinusoid)
    t0 = time.perf_counter()
    new_api = "reference_rad" in inspect.signature(NMPCController).parameters      # fesrun 0.2 (else 0.1)
    if new_api:
        controller = NMPCController(model, DT_S, nmpc_settings, ref)      # tabulated over the reference
    else:
        controller = NMPCController(model, DT_S, nmpc_settings)
    if solver_factory is not None:
        controller.solver = solver_factory(controller.solver)
    build_s = time.perf_counter() - t0
    sim = SimPlant(plant)
    theta_eq, stim = model.knee.theta_eq, model.stimulation
    controller.reset(0.0, math.pi / 2 - sim.knee_rad() - theta_eq)
    n = ref.size
    solve_ms, control_ms, iterations, error = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    applied = 0.0
    for k in range(n):
        t = k * DT_S
        counts = round(sim.knee_rad() * COUNTS_PER_REV / (2 * math.pi))        # what the encoder gives
        theta = math.pi / 2 - counts * 2 * math.pi / COUNTS_PER_REV - theta_eq
        started = time.perf_counter()
        command = controller.update(t, theta, Reference(float(ref[k])), {"quadriceps": applied} if new_api else applied)
        control_ms[k] = (time.perf_counter() - started) * 1e3
        u = command["quadriceps"] if new_api else command.stimulation
        current = current_for_stimulation(u, stim.threshold_mA, stim.saturation_mA)
        sim.set_current(current)
        applied = normalized_stimulation(current, stim.threshold_mA, stim.saturation_mA)
        sim.advance_to(t + DT_S)
        est = controller.estimates()
        solve_ms[k], iterations[k], error[k] = est[5], est[6], theta - ref[k]
    t = np.arange(n) * DT_S
    steady = (t >= 10.0) & (t < 30.0)
    return LoopFigures(solve_ms, control_ms, iterations, math.degrees(float(np.sqrt(np.mean(error[steady] ** 2)))),
                       build_s)


def chapter4_stats(line_search: str = "adaptive") -> dict:
    """The chapter 4 case, run twice (the first warms caches and the CPU): the second's figures, the first's build time."""
    plant = load_subject(find_virtual_subject("P1"))
    s = settings(**CHAPTER4, line_search=line_search)
    first = closed_loop(plant, model_of(plant), s)
    return {**closed_loop(plant, model_of(plant), s).stats(), "build_s": first.build_s}


def against(checkout: Path, rounds: int = 4) -> None:
    """Interleave the chapter 4 case here and in ``checkout``; print both and the ratio of their solve medians."""
    here = Path(__file__).resolve()
    runs = {"this checkout": [], str(checkout): []}
    for _ in range(rounds):
        runs[str(checkout)].append(run_in(checkout, here))
        runs["this checkout"].append(run_in(here.parents[1], here))
    print(f"\nchapter 4 case, {rounds} interleaved rounds; each row the round with the lowest solve median")
    print(HEADER)
    best = {label: min(r, key=lambda s: s["solve"][0]) for label, r in runs.items()}
    for label, stats in best.items():
        print(row(label[-30:], stats))
    here_, there = best["this checkout"], best[str(checkout)]
    ratio = here_["solve"][0] / there["solve"][0]
    per_iteration = (here_["solve"][0] / here_["iterations"]) / (there["solve"][0] / there["iterations"])
    print(f"solve median, this checkout / {checkout}: {ratio:.2f}x (goal <= 0.65x); p99 / median here: "
          f"{here_['solve'][1] / here_['solve'][0]:.1f} (goal <= 3)")
    print(f"(per iteration, median over mean iterations: {per_iteration:.2f}x; the two stop after different "
          f"numbers of iterations: {here_['iterations']:.2f} vs {there['iterations']:.2f} per sample)")


# -- CasADi + IPOPT on the same discretised problem ------------------------------------------------------

def casadi_knee3(ca, x, u, p):
    """Eq. 4.6 with eq. 4.3's torque-velocity, written again in CasADi (checked against KNEE3.f)."""
    from fesrun.control.knee_ocp import MU_CONST, TAU_D
    from fesrun.models.core import ALPHA, BETA, C0, C1, C2, C3, D1, D2, D3, D4, D5, D6, PHI0, TA, THETA_EQ
    phi = math.pi / 2 - x[0] - p[THETA_EQ]
    phi_dot = -x[1]
    tau_p = p[D1] * (phi - p[PHI0]) + p[D2] * phi_dot + p[D3] * ca.exp(p[D4] * phi) - p[D5] * ca.exp(p[D6] * phi)
    psi_l = (p[C2] * phi + p[C1]) * phi + p[C0]
    psi_v = 1.0 + p[C3] * phi_dot
    acc = -p[BETA] * ca.sin(x[0] + p[THETA_EQ]) + p[ALPHA] * (tau_p + psi_l * psi_v * x[2] * p[MU_CONST] + p[TAU_D])
    return ca.vertcat(x[1], acc, (u - x[2]) / p[TA])


class CasadiSolver:
    """IPOPT on the discretised problem of :mod:`fesrun.control.gradproj` (single shooting over the
    same Heun grid, trapezoid rule and terminal cost), with the interface the NMPC uses."""

    def __init__(self, ours, ca):
        from fesrun.control.knee_ocp import KNEE3, N_PARAMS
        self.ca, self.options, self.model = ca, ours.options, ours.model
        self.Q, self.R, self.P = ours.Q, ours.R, ours.P
        n, h, nx = ours.options.n_grid, ours.options.h_s, KNEE3.nx
        U = ca.SX.sym("U", n)
        x0, xd, ud = ca.SX.sym("x0", nx), ca.SX.sym("xd", nx), ca.SX.sym("ud")
        Pm, p = ca.SX.sym("P", nx, nx), ca.SX.sym("p", N_PARAMS)
        Q, R = ca.DM(self.Q), float(self.R[0, 0])

        def stage(x, u):
            return ca.mtimes([(x - xd).T, Q, x - xd]) + R * (u - ud) ** 2

        x, J = x0, 0.5 * h * stage(x0, U[0])
        for k in range(n - 1):
            k1 = casadi_knee3(ca, x, U[k], p)
            k2 = casadi_knee3(ca, x + h * k1, U[k + 1], p)
            x = x + 0.5 * h * (k1 + k2)
            J += (0.5 if k + 1 == n - 1 else 1.0) * h * stage(x, U[k + 1])
        J += ca.mtimes([(x - xd).T, Pm, x - xd])
        nlp = {"x": U, "p": ca.vertcat(x0, xd, ud, ca.vec(Pm), p), "f": J}
        self._nlp = ca.nlpsol("knee", "ipopt", nlp, {"expand": True, "print_time": False, "ipopt.print_level": 0,
                                                      "ipopt.sb": "yes", "ipopt.warm_start_init_point": "yes"})
        self._cost = ca.Function("J", [U, nlp["p"]], [J])
        self.U = np.zeros((n, 1))
        self._lam = np.zeros(n)
        self._check_model(p)

    def _check_model(self, p_sym) -> None:
        """The CasADi dynamics must be KNEE3's: compare at random points."""
        from fesrun.control.knee_ocp import KNEE3, parameter_vector
        ca, rng = self.ca, np.random.default_rng(0)
        x_s, u_s = ca.SX.sym("x", 3), ca.SX.sym("u")
        f = ca.Function("f", [x_s, u_s, p_sym], [casadi_knee3(ca, x_s, u_s, p_sym)])
        p = parameter_vector(load_subject(find_virtual_subject("P1")))
        for _ in range(20):
            x, u = np.array([rng.uniform(-0.3, 1.0), rng.uniform(-2, 2), rng.uniform(0, 1)]), rng.uniform(0, 1)
            ours = np.zeros(3)
            KNEE3.f(x, np.array([u]), p, ours)
            theirs = np.array(f(x, u, p)).ravel()
            if not np.allclose(ours, theirs, rtol=1e-12, atol=1e-12):
                raise RuntimeError(f"CasADi knee model differs from KNEE3 at {x}, {u}: {theirs} vs {ours}")

    def parameters(self, x0, p, x_des, u_des) -> np.ndarray:
        # the controller hands the solver x_des as one row per grid point (1 x nx when constant)
        return np.concatenate([x0, np.ravel(x_des), np.ravel(u_des), self.P.ravel(order="F"), p])

    def reset(self, u=None) -> None:
        self.U[:] = 0.0 if u is None else u
        self._lam[:] = 0.0

    def solve(self, x0, p, x_des, u_des, max_iterations=None):
        from fesrun.control.gradproj import SolveStats
        r = self._nlp(x0=self.U[:, 0], p=self.parameters(x0, p, x_des, u_des), lbx=0.0, ubx=1.0, lam_x0=self._lam)
        self.U[:, 0] = np.asarray(r["x"]).ravel()
        self._lam = np.asarray(r["lam_x"]).ravel()
        st = self._nlp.stats()
        return SolveStats(float(r["f"]), int(st["iter_count"]), bool(st["success"]))

    def shift(self, dt_s: float) -> None:
        self.U[:-1] = self.U[1:]
        self._lam[:-1] = self._lam[1:]


def check_same_problem(ca_solver: CasadiSolver, ours) -> float:
    """Relative difference between CasADi's cost and ours at a random input: the same discretisation?"""
    from fesrun.control.knee_ocp import parameter_vector
    ours.P = ca_solver.P                          # the terminal weight the controller set last
    p = parameter_vector(load_subject(find_virtual_subject("P1")))
    x0, xd = np.array([0.1, 0.3, 0.2]), np.array([0.7, 0.0, 0.35])
    U = np.random.default_rng(1).uniform(0, 1, size=ours.options.n_grid)
    theirs = float(ca_solver._cost(U, ca_solver.parameters(x0, p, xd, 0.35)))
    mine = ours.cost(x0, U, p, xd, 0.35)
    return abs(theirs - mine) / abs(mine)


def casadi_row(plant) -> None:
    try:
        import casadi as ca
    except ImportError:
        print("CasADi + IPOPT: skipped (casadi is not installed: pip install -e '.[benchmark]')")
        return
    built = {}

    def factory(solver):
        built["s"] = CasadiSolver(solver, ca)
        built["ours"] = solver
        return built["s"]

    theirs = closed_loop(plant, model_of(plant), settings(**CHAPTER4), solver_factory=factory).stats()
    print(row(f"CasADi {ca.__version__} + IPOPT", theirs))
    print(f"(same discretised problem: the two costs differ by {check_same_problem(built['s'], built['ours']):.1e}"
          " relative at a random input)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--against", type=Path, help="another checkout of fesrun to time the chapter 4 case in too")
    parser.add_argument("--json", action="store_true", help="the chapter 4 case only, as one JSON line (for --against)")
    args = parser.parse_args()
    if args.json:
        print(json.dumps(chapter4_stats()))
        return
    plant = load_subject(find_virtual_subject("P1"))
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; python {sys.version.split()[0]}")
    print(f"\nchapter 4: KNEE3, exact model, 0.5 s horizon, 51 points, {1 / DT_S:.0f} Hz, {DURATION_S:.0f} s,"
          f" {SET_POINT_DEG:.0f} deg from {STEP_AT_S:.0f} s")
    print(HEADER)
    builds = []
    for line_search in ("adaptive", "three_point", "explicit"):
        stats = chapter4_stats(line_search)
        builds.append(stats["build_s"])
        print(row(f"line search {line_search}", stats))
    casadi_row(plant)
    print(f"first controller of this process built in {builds[0]:.2f} s (numba start-up and its disk cache; after a "
          "change to the solver or the model, the first process compiles for a few seconds)")
    print("\ndefault formulation (fatigue state + offset-free), mismatched model (c x0.85, Ta x1.2, saturation +4 mA)")
    print(HEADER)
    mismatched = model_of(plant, 0.85, 1.2, 4.0)
    print(row("set point 40 deg", closed_loop(plant, mismatched, settings()).stats()))
    print(row("0-45 deg sinusoid, 2 s", closed_loop(plant, mismatched, settings(), sinusoid=True).stats()))
    if args.against is not None:
        against(args.against)


if __name__ == "__main__":
    main()
