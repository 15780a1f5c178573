"""Solvers of a `PhaseOcp`: real-time iteration, CasADi sqpmethod and ipopt.

* ``sqp-rti``: one Gauss-Newton SQP iteration per control step from the shifted previous solution
  (Diehl's real-time iteration): one evaluation of the linearisation (GN Hessian, gradient,
  constraints and their Jacobian) and one qpOASES QP, full step.
* ``sqp``: CasADi ``sqpmethod`` with qpOASES and the same Gauss-Newton Hessian (passed as
  ``hess_lag``), warm started from the shifted solution and multipliers; the paper's solver family
  (MATLAB fmincon's SQP).
* ``ipopt``: interior point, Gauss-Newton or exact Hessian.

With ``jit`` the functions are generated as C, compiled once with gcc and cached on disk
(`codegen_cache`), keyed by a hash of the functions' serialization (codegen.cache_key), so a
second process loads them at once. A cold-start solver (`like=`) uses the compiled functions of
the main solver of its OCP and keeps its own QP hot start.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from biped_cosim.components.controller.codegen import compiled
from biped_cosim.components.controller.ocp import PhaseOcp

#: solver_status values (the Integer output port)
STATUS_OK = 0
STATUS_NOT_CONVERGED = 1  # the solver stopped early (iteration limit) with a usable point
STATUS_FAILED = 2  # the QP/NLP failed: the fallback plan was applied
STATUS_LATE = 3  # real-time use: over controller.deadline_ms; the fallback plan was applied
STATUS_NAMES = {STATUS_OK: "ok", STATUS_NOT_CONVERGED: "not converged", STATUS_FAILED: "failed",
                STATUS_LATE: "late"}

#: qpOASES: quiet; ramping and far bounds off (halves the active-set iterations of a cold QP here)
def nlp_arguments(ocp: PhaseOcp, P, w_guess, lam_guess=None) -> dict:
    """The keyword arguments of a CasADi nlpsol call for `ocp` at parameters P from a guess."""
    arguments = dict(x0=w_guess, p=P, lbg=ocp.lbg, ubg=ocp.ubg, lbx=ocp.lbw, ubx=ocp.ubw)
    if lam_guess is not None:
        arguments["lam_g0"] = lam_guess
    return arguments


@contextlib.contextmanager
def quiet_native_stdout(descriptors=(1,)):
    """Silence the C libraries' output on these file descriptors (1: stdout, 2: stderr) while a
    solver is built or called: qpOASES prints its licence banner at construction and "ERROR: ..."
    lines on a failed QP whatever `printLevel` says (a failure is reported through
    solver_status and solver_failures instead). Python's own streams are flushed first and the
    descriptors restored after."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = []
    try:
        for fd in descriptors:
            saved.append((fd, os.dup(fd)))
    except OSError:  # no such descriptor (e.g. an embedding host): nothing to silence
        for _, copy in saved:
            os.close(copy)
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd, _ in saved:
            os.dup2(devnull, fd)
        yield
    finally:
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


_QUIET_QPOASES = {"printLevel": "none", "error_on_fail": False, "enableRamping": False,
                  "enableFarBounds": False}
#: qpOASES for the SQP's QPs by `qp_options`: "library", its defaults; "mpc" (the default), close
#: to its MPC preset (Options::setToMPC): equality rows handled as such, every bound inactive at
#: the start, no iterative refinement, drift correction, Cholesky refactorisation, flipping bounds
#: or nonzero-curvature tests. On the 134 replayed problems of benchmarks/nmpc_solve.py "mpc" halves
#: the solve time with the same torque errors (docs/nmpc.md).
LIBRARY_QPOASES = dict(_QUIET_QPOASES, nWSR=500)
FAST_QPOASES = dict(LIBRARY_QPOASES, enableEqualities=True, initialStatusBounds="inactive",
                    numRefinementSteps=0, enableNZCTests=False, enableFlippingBounds=False,
                    enableDriftCorrection=0, enableCholeskyRefactorisation=0)
QPOASES_OPTIONS = {"library": LIBRARY_QPOASES, "mpc": FAST_QPOASES}
#: the other QP solvers of CasADi's conic interface that SqpMethod can use instead of qpOASES
#: (benchmarks/nmpc_solve.py compares them), with their output silenced and a failed QP
#: returned to sqpmethod (which then reports the solve failed) instead of raised
OTHER_QP_SOLVERS = {name: {"error_on_fail": False, **options} for name, options in {
    "daqp": {}, "osqp": {"osqp": {"verbose": False}}, "proxqp": {}, "piqp": {},
    "qrqp": {"print_iter": False, "print_header": False, "print_info": False},
    "highs": {"highs": {"output_flag": False}}}.items()}
#: sqp: stopping tolerance on the dual infeasibility (sqpmethod's tol_du)
SQP_TOL_DU = 1e-2
#: a solution further than this outside the variable bounds (slacks >= 0, the acceleration box) is
#: not a solution: "mpc"'s qpOASES (no nonzero-curvature tests, no flipping bounds) can return
#: steps that run off along the slacks' nearly flat directions (docs/nmpc.md, Solver)
BOUND_TOLERANCE = 1e-6


def bound_violation(ocp: PhaseOcp, w: np.ndarray) -> float:
    """How far `w` is outside the OCP's variable bounds (0 inside; inf if not finite)."""
    w = np.asarray(w, dtype=float).ravel()
    if not np.all(np.isfinite(w)):
        return float("inf")
    return float(max(np.max(ocp.lbw - w), np.max(w - ocp.ubw), 0.0))


@dataclass
class SolveResult:
    w: np.ndarray
    lam_g: np.ndarray
    status: int
    iterations: int
    time_ms: float
    message: str = ""

    @property
    def usable(self) -> bool:
        return (self.status in (STATUS_OK, STATUS_NOT_CONVERGED)
                and bool(np.all(np.isfinite(self.w))))


class _Base:
    def __init__(self, ocp: PhaseOcp):
        self.ocp = ocp
        self.settings = ocp.settings
        #: ms spent building CasADi solvers (at start, a first use, a rebuild after a failure):
        #: not part of a solve's time, so that a deadline (deadline_ms) never depends on the
        #: machine's load through a build a real-time controller would do before it runs
        self.build_ms = 0.0

    def _built(self, build, *args) -> ca.Function:
        start = time.perf_counter()
        function = build(*args)
        self.build_ms += 1e3 * (time.perf_counter() - start)
        return function

    def reset_memory(self) -> None:
        """Forget the QP solver's hot start (qpOASES keeps its last active set in the Function's
        memory, so a solve depends slightly on the solves before it)."""

    def _elapsed_ms(self, start: float, build_ms_at_start: float) -> float:
        """Wall time (ms) since `start`, without the solver builds since then."""
        return 1e3 * (time.perf_counter() - start) - (self.build_ms - build_ms_at_start)

    def _function(self, name, inputs, outputs, names_in, names_out) -> ca.Function:
        function = ca.Function(name, inputs, outputs, names_in, names_out)
        if self.settings.jit:
            return compiled(function)
        return function


class RealTimeIteration(_Base):
    """One Gauss-Newton SQP step per call, QP solved by qpOASES."""

    name = "sqp-rti"

    def __init__(self, ocp: PhaseOcp, iterations: int = 1, step_tolerance: float = 1e-6,
                 like: RealTimeIteration | None = None):
        """`like`: a solver of the same OCP whose linearisation (the compiled function) this one
        uses instead of building its own; its QP solver (and so its hot start) stays its own."""
        super().__init__(ocp)
        self.qp_options = dict(QPOASES_OPTIONS[self.settings.qp_options])
        self.iterations = iterations
        self.step_tolerance = step_tolerance
        if like is not None:
            _check_like(self, like)
            self.linearize, self._qp_structure = like.linearize, like._qp_structure
        else:
            jac = ca.jacobian(ocp.g, ocp.w)
            grad = ca.gradient(ocp.f, ocp.w)
            self.linearize = self._function(
                f"linearize_{ocp.phase}", [ocp.w, ocp.P], [ocp.hessian_gn, grad, ocp.g, jac],
                ["w", "P"], ["H", "grad", "g", "J"])
            self._qp_structure = {"h": ocp.hessian_gn.sparsity(), "a": jac.sparsity()}
        self.qp = self._new_qp()

    def reset_memory(self) -> None:
        self.qp = self._new_qp()

    def _new_qp(self, options=None) -> ca.Function:
        with quiet_native_stdout():
            return self._built(ca.conic, "rti_qp", "qpoases", self._qp_structure,
                               options or self.qp_options)

    def _qp_step(self, w, lam, H, grad, g, J):
        """(step, multipliers, qpOASES stats) of the QP at w; a step that leaves the variable
        bounds is solved again with qpOASES' library defaults."""
        arguments = dict(h=H, g=grad, a=J, lba=self.ocp.lbg - g, uba=self.ocp.ubg - g,
                         lbx=self.ocp.lbw - w, ubx=self.ocp.ubw - w, lam_a0=lam)
        with quiet_native_stdout((1, 2)):
            result = self.qp(**arguments)
        stats = self.qp.stats()
        step = np.asarray(result["x"]).ravel()
        if stats.get("success", False) and bound_violation(self.ocp, w + step) > BOUND_TOLERANCE:
            robust = self._new_qp(LIBRARY_QPOASES)
            with quiet_native_stdout((1, 2)):
                result = robust(**arguments)
            stats = robust.stats()
            step = np.asarray(result["x"]).ravel()
            self.qp = self._new_qp()  # the hot start of the old one followed the bad step
        return step, np.asarray(result["lam_a"]).ravel(), stats

    def solve(self, P, w_guess, lam_guess=None) -> SolveResult:
        start, build_ms = time.perf_counter(), self.build_ms
        w = np.asarray(w_guess, dtype=float).copy()
        lam = np.zeros(self.ocp.ng) if lam_guess is None else np.asarray(lam_guess, float)
        status, message = STATUS_OK, ""
        done = 0
        for _ in range(self.iterations):
            done += 1
            H, grad, g, J = self.linearize(w, P)
            step, lam_step, stats = self._qp_step(w, lam, H, grad, np.asarray(g).ravel(), J)
            if not stats.get("success", False):
                status, message = STATUS_FAILED, str(stats.get("return_status", "qp failed"))
                # qpOASES keeps its hot-start state in the Function's memory and cannot hot-start
                # from a failed QP ("Unable to perform homotopy"): start a fresh QP solver
                self.qp = self._new_qp()
                break
            w, lam = w + step, lam_step
            if np.max(np.abs(step)) < self.step_tolerance:
                break
        return SolveResult(w, lam, status, done, self._elapsed_ms(start, build_ms), message)


class SqpMethod(_Base):
    """CasADi sqpmethod + qpOASES with the Gauss-Newton Hessian. `qpsol`: another QP solver
    (OTHER_QP_SOLVERS, for benchmarks; the re-solve of a result outside the bounds stays
    qpOASES')."""

    name = "sqp"

    def __init__(self, ocp: PhaseOcp, max_iter: int = 20, qpsol: str = "qpoases",
                 like: SqpMethod | None = None):
        """`like`: a solver of the same OCP whose NLP functions (the compiled Hessian and
        Jacobian, the NLP) this one uses instead of building its own; its sqpmethod and QP
        solver (and so their hot start) stay its own."""
        super().__init__(ocp)
        if qpsol != "qpoases" and qpsol not in OTHER_QP_SOLVERS:
            raise ValueError(f"qpsol must be qpoases or one of {', '.join(OTHER_QP_SOLVERS)}; "
                             f"got {qpsol!r}")
        if like is not None:
            _check_like(self, like)
            hess, jac_fg = like._options["hess_lag"], like._options["jac_fg"]
            self._nlp_function = like._nlp_function
        else:
            lam_f = ca.SX.sym("lam_f")
            lam_g = ca.SX.sym("lam_g", ocp.ng)
            hess = self._function("nlp_hess_l", [ocp.w, ocp.P, lam_f, lam_g],
                                  [lam_f * ocp.hessian_gn], ["x", "p", "lam_f", "lam_g"],
                                  ["triu_hess_gamma_x_x"])
            grad = ca.gradient(ocp.f, ocp.w)
            jac = ca.jacobian(ocp.g, ocp.w)
            jac_fg = self._function("nlp_jac_fg", [ocp.w, ocp.P], [ocp.f, grad, ocp.g, jac],
                                    ["x", "p"], ["f", "grad_f_x", "g", "jac_g_x"])
            # the NLP itself stays a CasADi (SX) function: sqpmethod derives its Lagrangian
            # gradient from it (a compiled external has no derivatives); the expensive
            # derivatives are given
            self._nlp_function = ca.Function("nlp", [ocp.w, ocp.P], [ocp.f, ocp.g], ["x", "p"],
                                             ["f", "g"])
        self._options = {
            "qpsol": qpsol,
            "qpsol_options": dict(OTHER_QP_SOLVERS[qpsol] if qpsol != "qpoases"
                                  else QPOASES_OPTIONS[self.settings.qp_options]),
            "hess_lag": hess, "jac_fg": jac_fg, "max_iter": max_iter, "print_time": False,
            "print_header": False, "print_iteration": False, "print_status": False,
            "error_on_fail": False, "tol_pr": 1e-6, "tol_du": SQP_TOL_DU,
            "min_step_size": 1e-10}
        self.solver = self._new_solver()
        self._robust_solver = None  # built at its first use: qpOASES' library defaults

    def reset_memory(self) -> None:
        self.solver = self._new_solver()
        self._robust_solver = None

    def _new_solver(self, qp_options=None) -> ca.Function:
        """The sqpmethod solver; `qp_options`: qpOASES with these options instead."""
        options = dict(self._options)
        if qp_options is not None:
            options["qpsol"], options["qpsol_options"] = "qpoases", dict(qp_options)
        with quiet_native_stdout():
            return self._built(ca.nlpsol, f"sqp_{self.ocp.phase}", "sqpmethod",
                               self._nlp_function, options)

    def solve(self, P, w_guess, lam_guess=None) -> SolveResult:
        """sqpmethod from the guess; a result outside the variable bounds is solved again from
        the same guess with qpOASES' library defaults (and is a failure if it stays outside)."""
        start, build_ms = time.perf_counter(), self.build_ms
        arguments = nlp_arguments(self.ocp, P, w_guess, lam_guess)
        with quiet_native_stdout((1, 2)):
            result = self.solver(**arguments)
        stats = self.solver.stats()
        outside = bound_violation(self.ocp, result["x"]) > BOUND_TOLERANCE
        if outside:
            self.solver = self._new_solver()  # its QP hot start followed the bad steps
            if self._robust_solver is None:
                self._robust_solver = self._new_solver(LIBRARY_QPOASES)
            with quiet_native_stdout((1, 2)):
                result = self._robust_solver(**arguments)
            stats = self._robust_solver.stats()
        return_status = stats.get("return_status", "")
        if stats.get("success", False):
            status = STATUS_OK
        elif return_status == "Maximum_Iterations_Exceeded":
            status = STATUS_NOT_CONVERGED
        else:
            status = STATUS_FAILED
        if outside and bound_violation(self.ocp, result["x"]) > BOUND_TOLERANCE:
            status, return_status = STATUS_FAILED, "outside the variable bounds"
        if status == STATUS_FAILED:
            # a failed QP leaves qpOASES unable to hot-start (see RealTimeIteration.solve): the
            # solver that failed is built again (the default one already was before a re-solve)
            if outside:
                self._robust_solver = None
            else:
                self.solver = self._new_solver()
        return SolveResult(np.asarray(result["x"]).ravel(), np.asarray(result["lam_g"]).ravel(),
                           status, int(stats.get("iter_count", 0)),
                           self._elapsed_ms(start, build_ms), return_status)


class Ipopt(_Base):
    """ipopt, warm started; Gauss-Newton (default) or exact Hessian."""

    name = "ipopt"

    def __init__(self, ocp: PhaseOcp, hessian: str = "gauss-newton", max_iter: int = 100):
        super().__init__(ocp)
        options = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                   "ipopt.max_iter": max_iter, "ipopt.tol": 1e-6, "ipopt.acceptable_tol": 1e-4,
                   "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-3,
                   "ipopt.warm_start_bound_push": 1e-6, "ipopt.warm_start_mult_bound_push": 1e-6,
                   "error_on_fail": False}
        if hessian == "gauss-newton":
            lam_f = ca.SX.sym("lam_f")
            lam_g = ca.SX.sym("lam_g", ocp.ng)
            options["hess_lag"] = self._function(
                "nlp_hess_l", [ocp.w, ocp.P, lam_f, lam_g], [ca.triu(lam_f * ocp.hessian_gn)],
                ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        if self.settings.jit:
            options.update(_jit_nlp_options(self, ocp))
        self.solver = ca.nlpsol(f"ipopt_{ocp.phase}", "ipopt", ocp.nlp, options)
        self._lam_x = None

    def solve(self, P, w_guess, lam_guess=None) -> SolveResult:
        start = time.perf_counter()
        with quiet_native_stdout((1, 2)):
            result = self.solver(**nlp_arguments(self.ocp, P, w_guess, lam_guess))
        stats = self.solver.stats()
        elapsed = 1e3 * (time.perf_counter() - start)
        return_status = stats.get("return_status", "")
        if return_status in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            status = STATUS_OK
        elif return_status in ("Maximum_Iterations_Exceeded",):
            status = STATUS_NOT_CONVERGED
        else:
            status = STATUS_FAILED
        return SolveResult(np.asarray(result["x"]).ravel(), np.asarray(result["lam_g"]).ravel(),
                           status, int(stats.get("iter_count", 0)), elapsed, return_status)


def _check_like(solver: _Base, like: _Base) -> None:
    """A solver shares functions only with a solver of its own kind and of the same OCP."""
    if type(like) is not type(solver) or like.ocp is not solver.ocp:
        which = "the same" if like.ocp is solver.ocp else "another"
        raise ValueError(f"like: a {type(solver).__name__} of the same OCP; got a "
                         f"{type(like).__name__} of {which} OCP")


def _jit_nlp_options(owner: _Base, ocp: PhaseOcp) -> dict:
    """Compiled first-derivative functions for ipopt."""
    grad = ca.gradient(ocp.f, ocp.w)
    jac = ca.jacobian(ocp.g, ocp.w)
    return {"grad_f": owner._function("nlp_grad_f", [ocp.w, ocp.P], [ocp.f, grad], ["x", "p"],
                                      ["f", "grad_f_x"]),
            "jac_g": owner._function("nlp_jac_g", [ocp.w, ocp.P], [ocp.g, jac], ["x", "p"],
                                     ["g", "jac_g_x"])}


def make_solver(ocp: PhaseOcp):
    """The solver named by the OCP's settings."""
    settings = ocp.settings
    if settings.solver == "sqp-rti":
        return RealTimeIteration(ocp, iterations=1, step_tolerance=0.0)
    if settings.solver == "sqp":
        return SqpMethod(ocp, settings.sqp_max_iter)
    if settings.solver == "ipopt":
        return Ipopt(ocp)
    raise ValueError(f"unknown solver {settings.solver!r}")
