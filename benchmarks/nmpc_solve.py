"""Solve-time benchmark of the NMPC's solver options on the full problem (not a timed test).

1. Records the OCPs of a closed-loop run of the default controller on the plant over stairs
   (single and double support, swing envelopes, stair-edge clearances, touchdown rows): for
   every control step the phase, the parameter vector, the warm start the controller used and
   the solution it applied.
2. Replays every recorded problem through each solver option from the same warm start and
   reports, side by side, median / p95 / max solve time per step, the failures, and how far the
   first torque is from a tightly converged reference (ipopt, exact Hessian, tol 1e-9). Every
   row uses the default `qp_options = "mpc"` (solver.FAST_QPOASES) but the last, the default
   solver with `qp_options = "library"` (qpOASES's own defaults).

    .venv/bin/python benchmarks/nmpc_solve.py [--seconds 4] [--stairs 0.2:0.35,...] [--jit]
        [--qp-solvers] [--json out.json]

The targets (brief): median < 5 ms and p95 < 30 ms per step on this 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import casadi as ca
import numpy as np

from biped_cosim.components.controller import codegen
from biped_cosim.components.controller.ocp import PhaseOcp
from biped_cosim.components.controller.settings import NmpcSettings
from biped_cosim.components.controller.solver import (OTHER_QP_SOLVERS, Ipopt,
                                                      RealTimeIteration, SqpMethod, make_solver)
from biped_cosim.cosim import Master, load_system

ROOT = Path(__file__).resolve().parents[1]


def record(seconds: float, stairs: str, controller_params: dict) -> list[tuple]:
    """(phase, P, guess, lam) of every control step of a closed-loop run of
    configs/flat_ground.toml on `stairs` (the master steps it; a hook reads each problem)."""
    overrides = {"plant.stairs": stairs,
                 **{f"controller.{k}": v for k, v in controller_params.items()}}
    problems = []

    def keep_problem(master, name):
        if name == "controller":
            phase, P, guess, lam = master.components["controller"].nmpc.last_problem
            problems.append((phase, P.copy(), np.asarray(guess).copy(),
                             None if lam is None else np.asarray(lam).copy()))

    with Master(load_system(ROOT / "configs" / "flat_ground.toml", overrides, seconds)) as master:
        while master.tick < master.system.stop_ticks:
            master.step(after=keep_problem)
            if master.outputs["plant"]["fallen"]:
                break
    return problems


def first_torque(ocp: PhaseOcp, w, P) -> np.ndarray:
    return np.asarray(ocp.evaluate(w, P)[0])[:, 0]


def measure_variant(name: str, settings: NmpcSettings, problems, u_ref,
                    solver_options: dict | None = None) -> dict:
    """Build `settings`' solvers (with `solver_options`, the keyword arguments of its solver
    class: iterations / step_tolerance of sqp-rti, hessian of ipopt) and replay `problems` through
    them: the row of the table (solve ms median / p95 / max, failures, first-torque error against
    `u_ref`, build s)."""
    options = solver_options or {}
    compile_start = time.perf_counter()
    codegen.COMPILE_SECONDS.clear()
    solvers = {}
    solver_classes = {"sqp-rti": RealTimeIteration, "ipopt": Ipopt, "sqp": SqpMethod}
    for phase in (0, 1):
        ocp = PhaseOcp(settings, phase)
        # without options: the controller's own solver (solver.make_solver)
        solver = (solver_classes[settings.solver](ocp, **options) if options
                  else make_solver(ocp))
        solvers[phase] = (ocp, solver)
    build_s = time.perf_counter() - compile_start
    compile_s = sum(codegen.COMPILE_SECONDS.values())
    times, failures, errors, torques = [], 0, [], []
    qp_s = total_s = 0.0
    for (phase, P, guess, lam), reference_u in zip(problems, u_ref):
        ocp, solver = solvers[phase]
        result = solver.solve(P, guess, lam)
        times.append(result.time_ms)
        qp_s, total_s = qp_s + qp_seconds(solver), total_s + 1e-3 * result.time_ms
        torques.append(first_torque(ocp, result.w, P).tolist() if result.usable else None)
        if not result.usable:
            failures += 1
        elif reference_u is not None:
            errors.append(float(np.max(np.abs(np.array(torques[-1]) - reference_u))))
    t = np.array(times)
    return dict(solver=name, median_ms=float(np.median(t)), p95_ms=float(np.percentile(t, 95)),
                max_ms=float(t.max()), failures=failures, steps=len(t),
                torque_error_median_nm=float(np.median(errors)) if errors else None,
                torque_error_p90_nm=float(np.percentile(errors, 90)) if errors else None,
                qp_share=qp_s / total_s if qp_s > 0.0 else None,
                build_s=round(build_s, 2), compile_s=round(compile_s, 2), first_torques=torques)


def compare_qp_solvers(problems, settings: NmpcSettings, budget_s: float) -> list[dict]:
    """The recorded problems through sqpmethod with qpOASES (`settings.qp_options`) and with each
    of OTHER_QP_SOLVERS, from the same warm starts; each solver's replay stops after `budget_s`
    (its row says how many problems it solved). Prints and returns the table's rows: solve ms
    median / p95 / max, failures, first-torque difference to qpOASES' (N m, median / p90)."""
    ocps = {phase: PhaseOcp(settings, phase) for phase in (0, 1)}
    reference, rows = None, []
    print(f"\n{'QP solver':10s} {'solved':>7s} {'median':>9s} {'p95':>9s} {'max':>9s} "
          f"{'fail':>5s} {'|du0 - qpOASES| med/p90 (N m)':>30s}")
    for qpsol in ("qpoases",) + tuple(OTHER_QP_SOLVERS):
        solvers = {phase: SqpMethod(ocp, settings.sqp_max_iter, qpsol=qpsol)
                   for phase, ocp in ocps.items()}
        times, failures, torques, start = [], 0, [], time.perf_counter()
        for phase, P, guess, lam in problems:
            result = solvers[phase].solve(P, guess, lam)
            times.append(result.time_ms)
            failures += not result.usable
            torques.append(first_torque(ocps[phase], result.w, P) if result.usable else None)
            if time.perf_counter() - start > budget_s:
                break
        reference = torques if reference is None else reference
        errors = [float(np.max(np.abs(a - b))) for a, b in zip(torques, reference)
                  if a is not None and b is not None]
        t = np.array(times)
        row = dict(qpsol=qpsol, solved=len(t), median_ms=float(np.median(t)),
                   p95_ms=float(np.percentile(t, 95)), max_ms=float(t.max()), failures=failures,
                   du0_median_nm=float(np.median(errors)),
                   du0_p90_nm=float(np.percentile(errors, 90)))
        rows.append(row)
        print(f"{qpsol:10s} {row['solved']:7d} {row['median_ms']:9.2f} {row['p95_ms']:9.2f} "
              f"{row['max_ms']:9.1f} {failures:5d} "
              f"{row['du0_median_nm']:14.3g} / {row['du0_p90_nm']:.3g}", flush=True)
    return rows


def qp_seconds(solver) -> float:
    """Seconds the last solve spent in its QPs, by sqpmethod's own timer; 0 for the other solvers
    (and after a failure, when the solver was rebuilt)."""
    try:
        return float(solver.solver.stats().get("t_wall_QP", 0.0))
    except (AttributeError, RuntimeError):
        return 0.0


def largest_torque_difference(row_a: dict, row_b: dict) -> tuple[float, int]:
    """max |u0_a - u0_b| (N m) over the problems both rows solved, and their number."""
    pairs = [(a, b) for a, b in zip(row_a["first_torques"], row_b["first_torques"])
             if a is not None and b is not None]
    if not pairs:
        return float("nan"), 0
    return max(float(np.max(np.abs(np.array(a) - np.array(b)))) for a, b in pairs), len(pairs)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--stairs", default="0.2:0.35,0.2:0.35,0.2:0.35")
    parser.add_argument("--jit", action="store_true", help="also the jit-compiled variants")
    parser.add_argument("--qp-solvers", action="store_true",
                        help="instead: sqpmethod with qpOASES and with each other QP solver "
                             "(daqp, osqp, proxqp, piqp, qrqp, highs), first torques against "
                             "qpOASES'")
    parser.add_argument("--qp-budget-s", type=float, default=240.0,
                        help="--qp-solvers: stop a QP solver's replay after this many seconds")
    parser.add_argument("--json", default="")
    args = parser.parse_args(argv)

    base = NmpcSettings(impact_model="paper")  # the controller of the recorded run (biped_base)
    problems = record(args.seconds, args.stairs, {})
    print(f"recorded {len(problems)} control steps ({sum(p[0] == 0 for p in problems)} single, "
          f"{sum(p[0] == 1 for p in problems)} double support) on stairs {args.stairs!r}")
    if args.qp_solvers:
        rows = compare_qp_solvers(problems, base.with_(jit=args.jit), args.qp_budget_s)
        if args.json:
            Path(args.json).write_text(json.dumps(rows, indent=1))
        return 0

    # without "+ jit" the functions stay interpreted (jit = False; the controller's default is
    # jit = True, the "sqp ... + jit" row)
    # (name, settings changes, solver-class options)
    variants = [
        ("sqp-rti (1 iteration)", dict(solver="sqp-rti", jit=False), {}),
        ("sqp-rti (<= 3, early exit)", dict(solver="sqp-rti", jit=False),
         dict(iterations=3, step_tolerance=1.0)),
        ("sqp (sqpmethod)", dict(solver="sqp", jit=False), {}),
        ("sqp (<= 5 iterations)", dict(solver="sqp", sqp_max_iter=5, jit=False), {}),
        ("ipopt (Gauss-Newton)", dict(solver="ipopt", jit=False), dict(hessian="gauss-newton")),
        ("ipopt (exact Hessian)", dict(solver="ipopt", jit=False), dict(hessian="exact")),
    ]
    if args.jit:
        default = dict(solver="sqp", jit=False)
        variants += [(name + " + jit" + (" (default)" if changes == default else ""),
                      dict(changes, jit=True), options)
                     for name, changes, options in variants[:4]]

    ocps = {phase: PhaseOcp(base, phase) for phase in (0, 1)}
    # reference: ipopt with the exact Hessian, tightly converged, from the same warm start
    reference = {phase: ca.nlpsol(f"reference_{phase}", "ipopt", ocp.nlp,
                                  {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                                   "ipopt.tol": 1e-9, "ipopt.max_iter": 500})
                 for phase, ocp in ocps.items()}
    u_ref = []
    for phase, P, guess, _ in problems:
        ocp = ocps[phase]
        r = reference[phase](x0=guess, p=P, lbg=ocp.lbg, ubg=ocp.ubg, lbx=ocp.lbw, ubx=ocp.ubw)
        ok = reference[phase].stats()["return_status"] in ("Solve_Succeeded",
                                                           "Solved_To_Acceptable_Level")
        u_ref.append(first_torque(ocp, np.asarray(r["x"]).ravel(), P) if ok else None)

    rows = [measure_variant(name, base.with_(**changes), problems, u_ref, options)
            for name, changes, options in variants]
    # the default solver with qp_options = "library" (qpOASES's defaults), side by side
    rows.append(measure_variant("sqp" + (" + jit" if args.jit else "") + ", qp_options library",
                                base.with_(solver="sqp", jit=args.jit, qp_options="library"),
                                problems, u_ref))

    print(f"\n{'solver':32s} {'median':>7s} {'p95':>7s} {'max':>7s} {'fail':>5s} "
          f"{'|du0| med/p90 (N m)':>20s} {'QP share':>9s} {'build/compile s':>16s}")
    for r in rows:
        err = (f"{r['torque_error_median_nm']:.2f}/{r['torque_error_p90_nm']:.2f}"
               if r["torque_error_median_nm"] is not None else "-")
        share = f"{100 * r['qp_share']:.0f} %" if r["qp_share"] is not None else "-"
        print(f"{r['solver']:32s} {r['median_ms']:7.2f} {r['p95_ms']:7.2f} {r['max_ms']:7.1f} "
              f"{r['failures']:5d} {err:>20s} {share:>9s} {r['build_s']:7.2f}/{r['compile_s']:.1f}")
    print("(target: median < 5 ms, p95 < 30 ms)")
    default_row = next(r for r in rows if r["solver"] == ("sqp (sqpmethod) + jit (default)"
                                                          if args.jit else "sqp (sqpmethod)"))
    difference, count = largest_torque_difference(rows[-1], default_row)
    print(f"first torques, {rows[-1]['solver']} against {default_row['solver']}: max |du0| = "
          f"{difference:.3g} N m over the {count} problems both solved")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
