"""The two protocols on the pre-impact section (analysis/pre_impact.py; docs/analysis.md).

    run_pre_impact(config, walks, overrides, settings, jobs, progress, scheduler) -> dict

1. Walks (the paper's): walk 0 from the config's state, walk i > 0 with its rates changed at its
   first single-support point (analysis/poincare.py); their pre-impact states from the
   (skip_steps + 1)th touchdown on. Their mean is the paper's fixed point (57)-(60).
2. A context: the recorded section point nearest the mean, walked to again (the walks are
   deterministic: `rerun_error` checks it) and held as the master's snapshot before its step.
3. The paper's Jacobian at the mean: central differences with `delta` (0.05), one step.
4. For each map (1: a step, 2: a stride), from the context's own section point: damped Newton on
   P(x) = x, then central differences at the fixed point for every Delta of the sweep.
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from biped_cosim.analysis.closed_loop import (STATE_NAMES, AnalysisError, ClosedLoop,
                                              PoincareSettings, perturb_at_next_section)
from biped_cosim.analysis.pre_impact import (MAP_NAMES, Evaluation, capture_context,
                                             counted_records, eigen_list, evaluate, plateau,
                                             record_state)
from biped_cosim.core.robot import PAPER_SIGN
from biped_cosim.cosim.parallel import ClusterError, map_tasks

#: fewer walks than this make the mean a poor estimate (the paper: 50); a warning says so
MIN_WALKS_FOR_MEAN = 10


def _start_walk(loop: ClosedLoop, settings: PoincareSettings, index: int) -> dict:
    """Walk i > 0: its rates + U(-spread, spread) rad/s at its first single-support point."""
    if index == 0:
        return loop.master.outputs["plant"]
    rng = np.random.default_rng([settings.seed, index])

    def spread_rates(state):
        state = state.copy()
        state[5:] += rng.uniform(-settings.initial_rate_spread, settings.initial_rate_spread, 5)
        return state
    return perturb_at_next_section(loop, spread_rates, settings)


def section_walk(args) -> dict:
    """One walk's pre-impact section points (with the tick of each touchdown's macro step)."""
    config, overrides, settings, index = args
    loop = ClosedLoop(config, overrides, settings.section_offset_steps)
    points = []
    try:
        measured = _start_walk(loop, settings, index)
        for _ in range(int(round(settings.walk_time_s / settings.step_s))):
            if measured["fallen"]:
                break
            tick = loop.master.tick
            measured = loop.advance()
            for record in counted_records(loop.plant, measured):
                if record["step_count"] + 1 > settings.skip_steps:
                    points.append({"tick": tick, "time_s": record["time_s"],
                                   "touchdown": record["step_count"] + 1,
                                   "state": record_state(record).tolist()})
    finally:
        loop.close()
    return {"index": index, "fell": bool(measured["fallen"]),
            "fall_reason": measured["fall_reason"] or None, "points": points}


def context_at(config, overrides, settings: PoincareSettings, walk: int, point: dict):
    """(the loop, the context of `point` of walk `walk`), walked to again from the start."""
    loop = ClosedLoop(config, overrides, settings.section_offset_steps)
    _start_walk(loop, settings, walk)
    while loop.master.tick < point["tick"]:
        loop.advance()
    context = capture_context(loop, walk, point["touchdown"])
    if context is None:
        loop.close()
        raise AnalysisError(f"walk {walk} did not reach its touchdown {point['touchdown']} again "
                            f"at t={point['time_s']:.4f} s (the walks are not deterministic)")
    return loop, context


def _evaluate_chunk(task) -> list:
    """Evaluations on a fresh loop in a worker process: [(index, Evaluation)]."""
    config, overrides, settings, context, items, steps = task
    loop = ClosedLoop(config, overrides, settings.section_offset_steps)
    try:
        return [(i, evaluate(loop, context, x, steps, settings.step_s)) for i, x in items]
    finally:
        loop.close()


class Evaluator:
    """P^steps at many states from one context: here, or split over `jobs` processes."""

    def __init__(self, config, overrides, settings, loop, context, jobs: int = 1):
        self.config, self.overrides, self.settings = config, tuple(overrides), settings
        self.loop, self.context, self.jobs = loop, context, jobs
        self.count = 0

    def __call__(self, states: list, steps: int) -> list[Evaluation]:
        self.count += len(states)
        if self.jobs <= 1 or len(states) < 2 * self.jobs:
            return [evaluate(self.loop, self.context, x, steps, self.settings.step_s)
                    for x in states]
        items = list(enumerate(states))
        tasks = [(self.config, self.overrides, self.settings, self.context,
                  items[k::self.jobs], steps) for k in range(self.jobs)]
        results: list = [None] * len(states)
        try:
            for chunk in map_tasks(_evaluate_chunk, tasks, self.jobs):
                for i, evaluation in chunk:
                    results[i] = evaluation
        except ClusterError as error:
            raise AnalysisError(str(error)) from None
        return results


def central_jacobian(evaluate_many, x: np.ndarray, deltas, steps: int,
                     base: Evaluation | None = None) -> list[dict]:
    """For each Delta: the Jacobian of P^steps at x by central differences (62), its
    evaluations (x + Delta e_i, x - Delta e_i for i = 1..10) and the columns that failed.
    With `base` (the evaluation at x) the branch is held: a column whose one side took another
    branch than the base (another signature of decisions) is a one-sided difference on the other
    side, and a column whose both sides did is a failed column (`schemes` says which)."""
    states = [x + sign * d * np.eye(10)[i] for d in deltas for i in range(10) for sign in (1, -1)]
    evaluations = evaluate_many(states, steps)
    out = []
    for k, d in enumerate(deltas):
        block = evaluations[20 * k:20 * (k + 1)]
        jacobian = np.full((10, 10), np.nan)
        failed, schemes = [], []
        for i in range(10):
            plus, minus = block[2 * i], block[2 * i + 1]
            scheme, column = _column(plus, minus, base, d)
            schemes.append(scheme)
            if column is None:
                failed.append({"state": STATE_NAMES[i],
                               "why": plus.failure or minus.failure or scheme})
                continue
            jacobian[:, i] = column
        out.append({"delta": float(d), "jacobian": jacobian, "evaluations": block,
                    "failed": failed, "schemes": schemes})
    return out


def _column(plus: Evaluation, minus: Evaluation, base: Evaluation | None, delta: float):
    """(scheme, column) of one central difference; see central_jacobian."""
    if plus.image is None or minus.image is None:
        ok = plus if plus.image is not None else minus
        if base is None or ok.image is None or base.image is None:
            return "failed", None
        sign = 1.0 if ok is plus else -1.0
        return ("forward" if ok is plus else "backward",
                sign * (ok.image - base.image) / delta)
    if base is None:
        return "central", (plus.image - minus.image) / (2.0 * delta)
    on_plus, on_minus = plus.branch == base.branch, minus.branch == base.branch
    if on_plus and on_minus:
        return "central", (plus.image - minus.image) / (2.0 * delta)
    if on_plus:
        return "forward", (plus.image - base.image) / delta
    if on_minus:
        return "backward", (base.image - minus.image) / delta
    return "crossed: both sides on other branches", None


def forward_jacobian(evaluate_many, x: np.ndarray, base: Evaluation, delta: float,
                     steps: int) -> np.ndarray:
    """The Jacobian of P^steps at x by one-sided differences on the base's branch (Newton's):
    x + delta e_i, or x - delta e_i where that took another branch; NaN where both did."""
    eye = np.eye(10)
    evaluations = evaluate_many([x + delta * eye[i] for i in range(10)], steps)
    jacobian = np.full((10, 10), np.nan)
    redo = [i for i, e in enumerate(evaluations)
            if e.image is None or e.branch != base.branch]
    backward = dict(zip(redo, evaluate_many([x - delta * eye[i] for i in redo], steps)))
    for i, e in enumerate(evaluations):
        if i not in backward:
            jacobian[:, i] = (e.image - base.image) / delta
        elif backward[i].image is not None and backward[i].branch == base.branch:
            jacobian[:, i] = (base.image - backward[i].image) / delta
    return jacobian


def newton(evaluate_many, x0: np.ndarray, steps: int, settings: PoincareSettings,
           say: Callable[[str], None]) -> dict:
    """Damped Newton on P^steps(x) = x on the section, from x0: (J - I) dx = -(P(x) - x) with a
    forward-difference J, the step halved (up to 4 times) until |P(x) - x| decreases."""
    base = evaluate_many([x0], steps)[0]
    if base.image is None:
        return {"converged": False, "why": base.failure, "history": [], "evaluation": base}
    x, current = base.start, base
    history = [float(np.linalg.norm(current.image - x))]
    why = None
    for iteration in range(settings.newton_iterations):
        if history[-1] <= settings.newton_tolerance:
            break
        jacobian = forward_jacobian(evaluate_many, x, current, settings.newton_delta, steps)
        if not np.all(np.isfinite(jacobian)):
            why = (f"a column of Newton's Jacobian crossed to another branch on both sides "
                   f"(delta {settings.newton_delta})")
            break
        dx = np.linalg.solve(jacobian - np.eye(10), -(current.image - x))
        accepted = None
        for alpha in (1.0, 0.5, 0.25, 0.125, 0.0625):
            trial = evaluate_many([x + alpha * dx], steps)[0]
            if trial.image is not None and np.linalg.norm(trial.image - trial.start) < history[-1]:
                accepted = trial
                break
        if accepted is None:
            why = "no damped step reduced |P(x) - x|"
            break
        x, current = accepted.start, accepted
        history.append(float(np.linalg.norm(current.image - x)))
        say(f"  Newton ({MAP_NAMES[steps]}) iteration {iteration + 1}: |P(x) - x| = "
            f"{history[-1]:.3e} (step {alpha})")
    converged = history[-1] <= settings.newton_tolerance
    if not converged and why is None:
        why = f"{settings.newton_iterations} iterations did not reach the tolerance"
    return {"converged": bool(converged), "why": None if converged else why,
            "history": history, "evaluation": current}


def branch_summary(base: Evaluation, sweep: list[dict]) -> dict:
    """The decisions seen: the base evaluation's signature, how often each signature occurred,
    and the differences whose evaluations took another branch than the base."""
    seen: dict[str, int] = {base.signature: 1}
    off = []
    for entry in sweep:
        for k, e in enumerate(entry["evaluations"]):
            seen[e.signature] = seen.get(e.signature, 0) + 1
            if e.branch != base.branch:
                off.append({"delta": entry["delta"], "state": STATE_NAMES[k // 2],
                            "side": "+" if k % 2 == 0 else "-", "signature": e.signature})
    return {"base": base.signature, "base_branch": base.branch, "seen": seen, "off_base": off}


def _sweep_json(entry: dict) -> dict:
    jacobian = entry["jacobian"]
    ok = not entry["failed"]
    eigen = eigen_list(jacobian) if ok else None
    return {"delta": entry["delta"], "eigenvalues": eigen,
            "max_abs_eigenvalue": eigen[0]["abs"] if ok else None,
            "stable": bool(eigen[0]["abs"] < 1.0) if ok else None,
            "columns_failed": entry["failed"], "schemes": entry.get("schemes"),
            "max_section_error": float(np.nanmax([e.section_error
                                                  for e in entry["evaluations"]] or [math.nan])),
            "jacobian": [[None if not math.isfinite(v) else float(v) for v in row]
                         for row in jacobian]}


def paper_convention(state) -> list[float]:
    """A state (rad, rad/s) in the paper's convention (docs/conventions.md: the swing leg's sign
    flipped)."""
    state = np.asarray(state, dtype=float)
    return np.r_[PAPER_SIGN * state[:5], PAPER_SIGN * state[5:]].tolist()


def analyse_map(evaluate_many, x0: np.ndarray, steps: int, settings: PoincareSettings,
                say: Callable[[str], None]) -> dict:
    """One map (a step or a stride): its fixed point by Newton and the Delta sweep there."""
    say(f"{MAP_NAMES[steps]} map: Newton on P(x) = x")
    solution = newton(evaluate_many, x0, steps, settings, say)
    base = solution["evaluation"]
    result = {"steps": steps, "newton_converged": solution["converged"],
              "newton_failure": solution["why"], "residual_history": solution["history"]}
    if base.image is None:
        result.update(fixed_point=None, fixed_point_residual=None, delta_sweep=[],
                      branches=None, max_abs_eigenvalue=None, stable=None, plateau=None)
        return result
    x_star = base.start
    say(f"{MAP_NAMES[steps]} map: Delta sweep {list(settings.deltas)} at the fixed point")
    sweep = central_jacobian(evaluate_many, x_star, settings.deltas, steps, base)
    rows = [_sweep_json(entry) for entry in sweep]
    level = plateau(rows)
    accepted = next((r for r in rows if r["delta"] == level["accepted_delta"]), None)
    result.update(
        fixed_point=x_star.tolist(), fixed_point_paper_convention=paper_convention(x_star),
        image_of_fixed_point=base.image.tolist(),
        fixed_point_residual=float(np.linalg.norm(base.image - x_star)),
        delta_sweep=rows, plateau=level, branches=branch_summary(base, sweep),
        eigenvalues=accepted["eigenvalues"] if accepted else None,
        max_abs_eigenvalue=accepted["max_abs_eigenvalue"] if accepted else None,
        stable=accepted["stable"] if accepted else None,
        columns_failed=accepted["columns_failed"] if accepted else None)
    return result


def paper_protocol(evaluate_many, mean: np.ndarray, settings: PoincareSettings) -> dict:
    """The paper's: the Jacobian of the one-step map at the walks' mean, central differences
    with `settings.delta`; P(mean) for the residual."""
    base = evaluate_many([mean], 1)[0]
    entry = central_jacobian(evaluate_many, mean, [settings.delta], 1)[0]
    row = _sweep_json(entry)
    return {"fixed_point": np.asarray(mean).tolist(),
            "fixed_point_paper_convention": paper_convention(mean),
            "fixed_point_projected": base.start.tolist(),
            "fixed_point_residual": (None if base.image is None
                                     else float(np.linalg.norm(base.image - mean))),
            "delta": settings.delta, "eigenvalues": row["eigenvalues"],
            "max_abs_eigenvalue": row["max_abs_eigenvalue"], "stable": row["stable"],
            "columns_failed": row["columns_failed"],
            "branches": branch_summary(base, [entry])}


def _walks(config, overrides, settings, jobs, scheduler, say) -> list[dict]:
    tasks = [(config, tuple(overrides), settings, i) for i in range(settings.walks)]
    results = []
    try:
        for result in map_tasks(section_walk, tasks, jobs, scheduler):
            results.append(result)
            say(f"walk {len(results)}/{settings.walks}: {len(result['points'])} section points"
                f"{', fell' if result['fell'] else ''}")
    except ClusterError as error:
        raise AnalysisError(str(error)) from None
    return sorted(results, key=lambda r: r["index"])


def _nearest(results: list[dict], mean: np.ndarray, spread: np.ndarray) -> tuple[int, dict]:
    """(walk, point) of the section point nearest the mean (in units of the spread)."""
    best = None
    for r in results:
        for point in r["points"]:
            d = float(np.linalg.norm((np.array(point["state"]) - mean) / np.maximum(spread, 1e-6)))
            if best is None or d < best[0]:
                best = (d, r["index"], point)
    return best[1], best[2]


def _warnings(settings, results, maps: dict, paper: dict | None) -> list[str]:
    out = []
    if settings.walks < MIN_WALKS_FOR_MEAN:
        out.append(f"{settings.walks} walks are too few for the mean of the paper's protocol "
                   f"(at least {MIN_WALKS_FOR_MEAN}; the paper: 50)")
    fell = sum(1 for r in results if r["fell"])
    if fell:
        out.append(f"{fell} of {len(results)} walks fell")
    for name, m in maps.items():
        if not m["newton_converged"]:
            last = m["residual_history"][-1] if m["residual_history"] else None
            out.append(f"{name} map: Newton did not converge ({m['newton_failure']}; "
                       f"|P(x) - x| = {last})")
        if m.get("plateau") and m["plateau"]["accepted_delta"] is None:
            out.append(f"{name} map: max |eigenvalue| forms no plateau over the Deltas "
                       f"(no two neighbours within {100 * 0.1:.0f} %)")
        if m.get("branches") and m["branches"]["off_base"]:
            out.append(f"{name} map: {len(m['branches']['off_base'])} evaluations of the sweep "
                       f"took another branch than the fixed point's ({m['branches']['base']})")
    if paper and paper["columns_failed"]:
        out.append(f"paper's protocol: columns failed: {paper['columns_failed']}")
    return out


def _accepted(maps: dict) -> str | None:
    """The map whose figures are the result: the stride map (the gait's period: a step of each
    leg) if its Newton converged and its eigenvalues plateau, else the step map if they do."""
    for name in ("stride", "step"):
        m = maps.get(name)
        if m and m["newton_converged"] and m.get("max_abs_eigenvalue") is not None:
            return name
    return None


def run_pre_impact(config, overrides, settings: PoincareSettings, jobs: int = 1,
                   progress: Callable[[str], None] | None = None,
                   scheduler: str | None = None) -> dict:
    """Both protocols on the pre-impact section; the JSON-able result (docs/analysis.md)."""
    say = progress or (lambda text: None)
    started = time.perf_counter()
    results = _walks(config, overrides, settings, jobs, scheduler, say)
    states = np.array([p["state"] for r in results for p in r["points"]]).reshape(-1, 10)
    summary = {
        "config": str(config), "overrides": list(overrides), "settings": dict(settings.__dict__),
        "section": f"pre_impact: the state just before each touchdown (a step ahead), from the "
                   f"{settings.skip_steps + 1}th touchdown on",
        "state_names": list(STATE_NAMES),
        "walks": [{"index": r["index"], "fell": r["fell"], "fall_reason": r["fall_reason"],
                   "section_points": len(r["points"])} for r in results],
        "walks_fallen": sum(1 for r in results if r["fell"]), "section_points": len(states)}
    if not len(states):
        summary.update(fixed_point=None, fixed_point_residual=None, eigenvalues=None,
                       max_abs_eigenvalue=None, stable=None, delta_sweep=[], branches=None,
                       warnings=[], wall_time_s=time.perf_counter() - started,
                       error="no section point was reached (every walk fell or was too short)")
        return summary
    mean, spread = states.mean(axis=0), states.std(axis=0)
    walk, point = _nearest(results, mean, spread)
    say(f"context: walk {walk}, touchdown {point['touchdown']} at t={point['time_s']:.4f} s")
    loop, context = context_at(config, overrides, settings, walk, point)
    try:
        evaluate_many = Evaluator(config, overrides, settings, loop, context, jobs)
        say(f"paper's protocol: Jacobian at the mean of {len(states)} section points "
            f"(delta = {settings.delta})")
        paper = paper_protocol(evaluate_many, mean, settings)
        maps = {MAP_NAMES[s]: analyse_map(evaluate_many, np.array(context.state), s, settings,
                                          say) for s in settings.maps}
    finally:
        loop.close()
    chosen = _accepted(maps)
    best = maps[chosen] if chosen else next(iter(maps.values()))
    summary.update(
        fixed_point_spread=spread.tolist(),
        context={"walk": walk, "touchdown": point["touchdown"], "time_s": point["time_s"],
                 "rerun_error": float(np.abs(np.array(context.state)
                                             - np.array(point["state"])).max())},
        paper_protocol=paper, maps=maps, accepted_map=chosen,
        fixed_point=best.get("fixed_point"), fixed_point_residual=best.get("fixed_point_residual"),
        delta_sweep=best.get("delta_sweep", []), eigenvalues=best.get("eigenvalues"),
        max_abs_eigenvalue=best.get("max_abs_eigenvalue") if chosen else None,
        stable=best.get("stable") if chosen else None, columns_failed=best.get("columns_failed"),
        branches=best.get("branches"), warnings=_warnings(settings, results, maps, paper),
        evaluations=evaluate_many.count)
    if chosen is None:
        summary["error"] = "no map gave a converged fixed point with a plateau of eigenvalues"
    summary["wall_time_s"] = time.perf_counter() - started
    return summary
