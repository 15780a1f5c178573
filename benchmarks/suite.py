"""The benchmark suite behind `biped-cosim bench --json FILE [--quick] [--only NAME ...]`.

Five benchmarks (docs/benchmarks.md says what each measures and gives the figures of a full run):

  model   one evaluation of D, H theta_dot, G and the swing-ankle Jacobian, hand-derived (CasADi)
          next to Drake; and the single-support acceleration (the plant's hot path)
  plant   wall time of one 30 ms Plant.do_step along the reference walk, hand vs drake backend
  master  the co-simulation master's own cost per macro step (two trivial components)
  fmu     a macro step natively, as FMUs under FMPy, and under libcosim
  nmpc    the Controller's solve time per step on a short closed loop with the plant, for each
          solver the settings offer (configs/flat_ground.toml, read through cosim.load_system)

The variants of one comparison are interleaved (A B A B ..., per call, per step or per repeat)
so that the load of other jobs falls on all of them alike; every figure is a median with its
min / max (and p95 where each sample is one call or one step), every ratio is between variants
measured side by side in this run. The JSON is rewritten after each benchmark, so a failing or
interrupted benchmark never loses the others' results. Progress goes to stderr.
"""

from __future__ import annotations

import gc
import importlib.metadata
import importlib.util
import json
import os
import platform
import statistics
import subprocess
import sys
import time
import traceback
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FORMAT = 1

#: per benchmark: the sizes of a --quick run and of a full run
SIZES = {
    "model": {"quick": {"repeats": 3, "calls": 200}, "full": {"repeats": 5, "calls": 3000}},
    "plant": {"quick": {"repeats": 2, "duration_s": 0.9},
              "full": {"repeats": 5, "duration_s": 8.0}},
    "master": {"quick": {"repeats": 3, "steps": 2000}, "full": {"repeats": 7, "steps": 20000}},
    "fmu": {"quick": {"repeats": 2, "steps": 100, "systems": ["relay_loop", "reference_walker"]},
            "full": {"repeats": 5, "steps": 1000,
                     "systems": ["relay_loop", "oscillator_pd", "reference_walker"]}},
    "nmpc": {"quick": {"repeats": 1, "steps": 33}, "full": {"repeats": 5, "steps": 66}},
}

NOISE_NOTE = ("Wall-clock figures on a shared machine: other jobs may run on the same cores. "
              "Variants of one comparison are interleaved so that load falls on all of them "
              "alike; compare ratios within this run rather than absolute figures across runs, "
              "and read min/max (and repeat_medians) as the spread.")


class Skipped(Exception):
    """A benchmark that cannot run here (a tool is missing); the message is the reason."""


# -- statistics ------------------------------------------------------------------------------
def summarize(per_repeat: list[list[float]], unit: str, sample: str, per_call: bool = True) -> dict:
    """Median, min, max (and p95 when a sample is one call or one step) over all samples of all
    repeats, with each repeat's median so that the spread between repeats shows."""
    values = [v for repeat in per_repeat for v in repeat]
    result = {"unit": unit, "sample": sample, "repeats": len(per_repeat), "n": len(values),
              "median": float(statistics.median(values)) if values else None}
    if per_call:
        result["p95"] = float(np.percentile(values, 95)) if values else None
    result.update({"min": float(min(values)) if values else None,
                   "max": float(max(values)) if values else None,
                   "repeat_medians": [float(statistics.median(r)) if r else None
                                      for r in per_repeat]})
    return result


def ratio(variants: dict, numerator: str, denominator: str) -> dict | None:
    """numerator's median over denominator's, and the same ratio within each repeat (the two were
    measured side by side in it), so its spread is visible. None if either has no samples."""
    a, b = variants.get(numerator), variants.get(denominator)
    if not a or not b or not a.get("median") or not b.get("median"):
        return None
    paired = [x / y for x, y in zip(a.get("repeat_medians", []), b.get("repeat_medians", []))
              if x is not None and y]
    result = {"numerator": numerator, "denominator": denominator, "of": "median",
              "value": a["median"] / b["median"]}
    if paired:
        result["per_repeat"] = {"median": float(statistics.median(paired)),
                                "min": float(min(paired)), "max": float(max(paired))}
    return result


def ratios(variants: dict, pairs: list[tuple[str, str]]) -> dict:
    table = {}
    for numerator, denominator in pairs:
        value = ratio(variants, numerator, denominator)
        if value is not None:
            table[f"{numerator} / {denominator}"] = value
    return table


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}g}"


def describe_variants(variants: dict) -> list[str]:
    """One progress line per variant: median [min..max] unit."""
    lines = []
    for name, figures in variants.items():
        if figures.get("median") is None:
            lines.append(f"    {name:34s} no samples")
            continue
        p95 = f"  p95 {_fmt(figures['p95'])}" if "p95" in figures else ""
        lines.append(f"    {name:34s} median {_fmt(figures['median']):>7s} {figures['unit']}{p95}"
                     f"  [{_fmt(figures['min'])}..{_fmt(figures['max'])}]")
    return lines


# -- the machine -----------------------------------------------------------------------------
def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(distribution: str) -> str | None:
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def _git() -> dict:
    def git(*args) -> str:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
    try:
        return {"commit": git("rev-parse", "HEAD"), "dirty": bool(git("status", "--porcelain"))}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def machine() -> dict:
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "cpu_model": _cpu_model(),
        "cores": os.cpu_count(),
        "cores_usable": usable,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "versions": {name: _version(name) for name in
                     ("numpy", "scipy", "casadi", "drake", "fmpy", "pythonfmu", "libcosimpy")},
        # as found, never set here (OPENBLAS_CORETYPE is set on some processors on purpose)
        "environment": {name: os.environ.get(name) for name in
                        ("OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")},
    }


def _load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


# -- model -----------------------------------------------------------------------------------
MODEL_PAIRS = [("terms.drake", "terms.hand"), ("terms.hand_fused", "terms.hand"),
               ("ssp_acceleration.drake", "ssp_acceleration.hand"),
               ("ssp_acceleration.plant_rhs", "ssp_acceleration.hand"),
               ("ssp_acceleration.drake", "ssp_acceleration.plant_rhs")]


def _model_variants(hand, drake, rhs) -> dict:
    """{name: (function(theta, theta_dot, u, x), preparation outside the timed call, what it
    measures)} of the model benchmark."""
    symbolic, p = hand.symbolic, hand.p

    def terms_hand(theta, theta_dot, u, x):
        return (hand.mass_matrix(theta), hand.coriolis_matrix(theta, theta_dot) @ theta_dot,
                hand.gravity_vector(theta), hand.swing_ankle_jacobian(theta))

    def terms_hand_fused(theta, theta_dot, u, x):
        return [m.full() for m in symbolic.dynamics_terms(theta, theta_dot, p)]

    def terms_drake(theta, theta_dot, u, x):
        return (drake.mass_matrix(theta), drake.coriolis_times_velocity(theta, theta_dot),
                drake.gravity_vector(theta), drake.swing_ankle_jacobian(theta))

    return {
        "terms.hand": (terms_hand, None,
                       "BipedModel.mass_matrix + coriolis_matrix @ theta_dot + gravity_vector + "
                       "swing_ankle_jacobian (4 CasADi calls through the numpy wrappers)"),
        "terms.hand_fused": (terms_hand_fused, None,
                             "SymbolicBiped.dynamics_terms: D, H theta_dot + G, J, J_dot v, J_com, "
                             "J_com_dot v in one CasADi call (more than the four terms)"),
        "terms.drake": (terms_drake, None,
                        "DrakeBiped.mass_matrix + coriolis_times_velocity + gravity_vector + "
                        "swing_ankle_jacobian (MultibodyPlant, theta coordinates)"),
        "ssp_acceleration.hand": (lambda theta, theta_dot, u, x:
                                  hand.ssp_acceleration(theta, theta_dot, u), None,
                                  "BipedModel.ssp_acceleration (dynamics_terms + numpy solve)"),
        "ssp_acceleration.plant_rhs": (lambda theta, theta_dot, u, x: rhs(x),
                                       lambda theta, theta_dot, u, x: rhs.set(1, u),
                                       "the hand-derived plant's single-support ODE right-hand "
                                       "side (one buffered CasADi call incl. the 5x5 solve; u set "
                                       "before the timed call, as once per macro step)"),
        "ssp_acceleration.drake": (lambda theta, theta_dot, u, x:
                                   drake.ssp_acceleration(theta, theta_dot, u), None,
                                   "DrakeBiped.ssp_acceleration (CalcTimeDerivatives)"),
    }


def _call(variant, state) -> float:
    """One timed call (us), its preparation outside the timing."""
    function, prepare, _ = variant
    if prepare:
        prepare(*state)
    start = time.perf_counter()
    function(*state)
    return (time.perf_counter() - start) * 1e6


def _pass(variant, states) -> float:
    """The mean time (us) per call of one pass of back-to-back calls over all states."""
    function, prepare, _ = variant
    if prepare:
        prepare(*states[0])
    start = time.perf_counter()
    for state in states:
        function(*state)
    return (time.perf_counter() - start) * 1e6 / len(states)


def _time_interleaved(variants: dict, states: list, size: dict) -> tuple[dict, dict]:
    """(per-call samples, back-to-back samples) of every variant, interleaved call by call (order
    alternated), GC disabled while timing (as timeit), after one warm-up pass."""
    names = list(variants)
    samples = {name: [] for name in names}
    hot = {name: [] for name in names}
    enabled = gc.isenabled()
    gc.disable()
    try:
        for name in names:  # warm-up
            for state in states[:8]:
                _call(variants[name], state)
        for _ in range(size["repeats"]):
            times = {name: [] for name in names}
            for i in range(size["calls"]):
                for name in (names if i % 2 == 0 else names[::-1]):
                    times[name].append(_call(variants[name], states[i % len(states)]))
            passes = {name: [] for name in names}
            for i in range(max(1, size["calls"] // len(states))):
                for name in (names if i % 2 == 0 else names[::-1]):
                    passes[name].append(_pass(variants[name], states))
            for name in names:
                samples[name].append(times[name])
                hot[name].append(passes[name])
    finally:
        if enabled:
            gc.enable()
    return samples, hot


def bench_model(size: dict, say: Callable[[str], None]) -> dict:
    from biped_cosim.core.biped_model import BipedModel
    from biped_cosim.core.hybrid_plant import _Buffered, _functions
    from biped_cosim.core.robot import table2_limits_rad
    from biped_cosim.drake_ref.reference import DrakeBiped

    hand, drake = BipedModel(), DrakeBiped()
    # the plant's single-support right-hand side as the hand-derived plant calls it from solve_ivp:
    # one buffered CasADi call on x = (theta, theta_dot); u and p are set once per macro step
    rhs = _Buffered(_functions()[0])
    rhs.set(3, hand.p)
    rng = np.random.default_rng(0)
    low, high = table2_limits_rad()
    # (theta, theta_dot, u, x = theta and theta_dot stacked as the ODE solver holds them)
    states = []
    for _ in range(64):
        theta, theta_dot = rng.uniform(low, high), rng.uniform(-2.0, 2.0, 5)
        states.append((theta, theta_dot, rng.uniform(-100.0, 100.0, 5),
                       np.concatenate([theta, theta_dot])))
    variants = _model_variants(hand, drake, rhs)
    theta, theta_dot, u, x = states[0]
    rhs.set(1, u)
    agreement = {
        "mass_matrix_max_abs_diff": float(np.max(np.abs(hand.mass_matrix(theta)
                                                        - drake.mass_matrix(theta)))),
        "ssp_acceleration_hand_vs_drake": float(np.max(np.abs(
            hand.ssp_acceleration(theta, theta_dot, u)
            - drake.ssp_acceleration(theta, theta_dot, u)))),
        "ssp_acceleration_hand_vs_plant_rhs": float(np.max(np.abs(
            hand.ssp_acceleration(theta, theta_dot, u) - rhs(x)[5:]))),
    }
    samples, hot = _time_interleaved(variants, states, size)
    figures = {name: {"measures": variants[name][2],
                      **summarize(samples[name], "us", "one call"),
                      "back_to_back": summarize(hot[name], "us", f"mean per call over "
                                                f"{len(states)} calls in a row", per_call=False)}
               for name in variants}
    hot_figures = {name: figures[name]["back_to_back"] for name in variants}
    return {
        "measures": "one evaluation of the model's dynamics terms (mass matrix D, bias H "
                    "theta_dot, gravity G, swing-ankle Jacobian J) and of the single-support "
                    "acceleration, hand-derived (biped_cosim.core.biped_model, CasADi) vs Drake "
                    "(biped_cosim.drake_ref.reference.DrakeBiped), at 64 seeded random states "
                    "inside Table 2",
        "method": "per-call perf_counter, variants interleaved call by call (order alternated), "
                  "GC disabled while timing, one warm-up pass; `back_to_back`: the same variant "
                  "called over all states in a row (warm caches, as in a tight loop), those "
                  "passes interleaved variant by variant",
        "settings": dict(size),
        "variants": figures,
        "ratios": ratios(figures, MODEL_PAIRS),
        "back_to_back_ratios": ratios(hot_figures, MODEL_PAIRS),
        "agreement": agreement,
    }


# -- plant -----------------------------------------------------------------------------------
def bench_plant(size: dict, say: Callable[[str], None]) -> dict:
    from biped_cosim.benchmarks.plant_step import measure_backends

    samples = {"hand": [], "drake": []}
    walks = {"hand": [], "drake": []}
    for repeat in range(size["repeats"]):
        result = measure_backends(size["duration_s"], keep_samples=True)
        for backend in samples:
            samples[backend].append(result[backend]["samples_ms"])
            walks[backend].append({key: result[backend][key]
                                   for key in ("macro_steps", "touchdowns", "fallen")})
        say(f"    repeat {repeat + 1}/{size['repeats']}: drake / hand "
            f"{result['drake_over_hand_median']:.2f}")
    figures = {backend: {"measures": f"Plant(backend={backend!r}).do_step",
                         **summarize(samples[backend], "ms", "one 30 ms macro step"),
                         "walks": walks[backend]} for backend in samples}
    return {
        "measures": "wall time of one 30 ms Plant.do_step (the plant alone, the walker's time "
                    "excluded) along a flat-ground walk of the computed-torque reference walker",
        "method": "benchmarks/plant_step.py measure_backends per repeat (hand walk, then drake "
                  "walk, each after a 2-step warm-up), repeated: interleaved walk by walk",
        "settings": dict(size),
        "variants": figures,
        "ratios": ratios(figures, [("drake", "hand")]),
    }


# -- master ----------------------------------------------------------------------------------
def bench_master(size: dict, say: Callable[[str], None]) -> dict:
    from biped_cosim.benchmarks.master_overhead import measure

    result = measure(size["steps"], size["repeats"])
    descriptions = {
        "bare": "the components' calls made by hand in a loop (no master)",
        "master_gauss_seidel": "Master.step(), Gauss-Seidel",
        "master_jacobi": "Master.step(), Jacobi",
        "run_system_gauss_seidel": "the whole run_system: master + results.csv row + stop checks",
    }
    figures = {name: {"measures": text,
                      **summarize([[v] for v in result[name]["samples_us"]], "us",
                                  f"mean per macro step over one run of {size['steps']} steps",
                                  per_call=False)}
               for name, text in descriptions.items()}
    return {
        "measures": "the co-simulation master's own cost per macro step: two Relay components in a "
                    "loop (two transfers, two do_step, two get_outputs per step)",
        "method": "benchmarks/master_overhead.py measure: the cases interleaved run by run after "
                  "one warm-up run each; one sample is a run's mean (no per-step samples, no p95)",
        "settings": dict(size),
        "variants": figures,
        "derived_us": {"master_overhead_gauss_seidel": result["overhead_gauss_seidel_us"],
                       "recording": result["recording_us"]},
        "ratios": ratios(figures, [("master_gauss_seidel", "bare"), ("master_jacobi", "bare"),
                                   ("run_system_gauss_seidel", "master_gauss_seidel")]),
    }


# -- fmu -------------------------------------------------------------------------------------
FMU_TOOLS = (("FMPy", "fmpy"), ("PythonFMU", "pythonfmu"), ("libcosim", "libcosimpy"))


def bench_fmu(size: dict, say: Callable[[str], None]) -> dict:
    missing = [f"{tool} (python module {module})" for tool, module in FMU_TOOLS
               if importlib.util.find_spec(module) is None]
    if missing:
        raise Skipped(f"not installed: {', '.join(missing)}")
    from biped_cosim.benchmarks.fmu_overhead import measure
    from biped_cosim.cosim.run import EngineNotAvailableError
    from biped_cosim.fmus.build import default_cache_dir

    figures, pairs, steps_per_run = {}, [], {}
    for system in size["systems"]:
        say(f"    {system}")
        try:
            result = measure(system, size["steps"], size["repeats"], default_cache_dir(),
                             keep_samples=True)
        except EngineNotAvailableError as error:
            raise Skipped(f"libcosim engine not available: {error}") from None
        steps_per_run[system] = result["steps_per_run"]
        for variant in ("native", "fmpy", "libcosim"):
            figures[f"{system}.{variant}"] = {
                "measures": f"{system}, {variant}",
                **summarize(result[variant]["samples_us"], "us",
                            "one macro step (between two communication points)")}
        pairs += [(f"{system}.fmpy", f"{system}.native"),
                  (f"{system}.libcosim", f"{system}.native")]
    overheads = {f"{num} - {den}": figures[num]["median"] - figures[den]["median"]
                 for num, den in pairs if figures[num]["median"] is not None
                 and figures[den]["median"] is not None}
    return {
        "measures": "wall time of one macro step of the same system run natively (Python "
                    "components, native master, Jacobi), as FMUs through FMPy in the native "
                    "master, and as FMUs under libcosim; set-up excluded",
        "method": "benchmarks/fmu_overhead.py measure: whole run_system runs, the three variants "
                  "interleaved run by run after one warm-up run each; FMUs from the FMU cache",
        "settings": dict(size),
        "steps_per_run": steps_per_run,
        "variants": figures,
        "overhead_over_native_us": overheads,
        "ratios": ratios(figures, pairs),
    }


# -- nmpc ------------------------------------------------------------------------------------
NMPC_CONFIG = ROOT / "configs" / "flat_ground.toml"


class _ClosedLoop:
    """The scenario's plant and controller under the native master (one solver), stepped one
    macro step at a time; records the controller's solve time and the wall time of its do_step."""

    def __init__(self, system):
        from biped_cosim.cosim import Master
        self.system = system
        self.solve_ms: list[float] = []
        self.do_step_ms: list[float] = []
        self.error: str | None = None
        self.fall_reason: str | None = None
        self.done = False
        start = time.perf_counter()
        self.master = Master(system)
        self.master.instantiate()
        controller = self.master.components["controller"]
        inner = controller.do_step

        def timed_do_step(current_time, step_size):
            begin = time.perf_counter()
            try:
                inner(current_time, step_size)
            finally:
                self.do_step_ms.append((time.perf_counter() - begin) * 1e3)

        controller.do_step = timed_do_step  # this instance only; the master calls it as usual
        try:
            self.master.initialize()
        except BaseException:
            self.master.terminate()
            raise
        self.setup_s = time.perf_counter() - start

    def step(self) -> None:
        if self.done:
            return
        try:
            self.master.step()
        except Exception as error:  # noqa: BLE001 - recorded; the other variants go on
            self.error = f"{type(error).__name__}: {error}"
            self.done = True
            return
        self.solve_ms.append(float(self.master.value("controller", "solve_time_ms")))
        if self.master.value("plant", "fallen"):
            self.fall_reason = str(self.master.value("plant", "fall_reason"))
            self.done = True
        elif self.master.tick >= self.system.stop_ticks:
            self.done = True

    def record(self) -> dict:
        value = self.master.value
        return {"setup_s": self.setup_s, "steps": len(self.solve_ms),
                "first_step_ms": self.do_step_ms[0] if self.do_step_ms else None,
                "sim_time_s": self.master.steps_taken * self.system.step_ticks / 1e9,
                "touchdowns": value("plant", "step_count"),
                "solver_failures": value("controller", "solver_failures"),
                "fell": self.fall_reason is not None, "fall_reason": self.fall_reason,
                "error": self.error}


def bench_nmpc(size: dict, say: Callable[[str], None]) -> dict:
    from biped_cosim.components.controller.settings import SOLVERS
    from biped_cosim.cosim import load_system

    # every solver with the exact model, the default solver with the RBF predictor, and with
    # qpOASES's own defaults for its QPs (qp_options = "library"; the default is "mpc")
    variants = {solver: {"controller.solver": solver} for solver in SOLVERS}
    variants["sqp, model=rbf"] = {"controller.solver": "sqp", "controller.model": "rbf"}
    variants["sqp, qp_options=library"] = {"controller.solver": "sqp",
                                           "controller.qp_options": "library"}

    base = load_system(NMPC_CONFIG)
    stop_time = round(size["steps"] * base.step_ticks / 1e9, 9)
    default_solver = base.instances["controller"].all_parameters["solver"]
    solve = {name: [] for name in variants}
    do_step = {name: [] for name in variants}
    runs = {name: [] for name in variants}
    for repeat in range(size["repeats"]):
        loops = {}
        for solver, overrides in variants.items():
            try:
                system = load_system(NMPC_CONFIG, overrides, stop_time)
                loops[solver] = _ClosedLoop(system)
            except Exception as error:  # noqa: BLE001 - recorded; the other solvers go on
                runs[solver].append({"error": f"{type(error).__name__}: {error}", "steps": 0})
                solve[solver].append([])  # keeps repeat r at index r for the paired ratios
                do_step[solver].append([])
        # lockstep: macro step k of every solver's loop before step k + 1, order alternated
        order = [name for name in variants if name in loops]
        k = 0
        while not all(loop.done for loop in loops.values()):
            for solver in (order if k % 2 == 0 else order[::-1]):
                loops[solver].step()
            k += 1
        for solver, loop in loops.items():
            solve[solver].append(loop.solve_ms)
            do_step[solver].append(loop.do_step_ms)
            runs[solver].append(loop.record())
            try:
                loop.master.terminate()
            except Exception:  # noqa: BLE001 - a benchmark, not a run: nothing to report
                pass
        say("    repeat {}/{}: median solve {}".format(repeat + 1, size["repeats"], ", ".join(
            f"{s} {statistics.median(loop.solve_ms):.1f} ms" if loop.solve_ms else f"{s} -"
            for s, loop in loops.items())))
    figures = {}
    for solver, overrides in variants.items():
        solve_figures = summarize(solve[solver], "ms", "one control step (solve_time_ms output)")
        errors = [r["error"] for r in runs[solver] if r.get("error")]
        settings_text = ", ".join(f"{k.split('.')[1]}={v!r}" for k, v in overrides.items())
        figures[solver] = {
            "measures": f"Controller({settings_text}) in "
                        "closed loop with the plant",
            **solve_figures,
            "do_step_ms": summarize(do_step[solver], "ms", "one Controller.do_step (wall)"),
            # the controller's own work around the solve (parameters, plan, fallback logic)
            "outside_solve_ms": summarize(
                [[d - s for d, s in zip(steps, solves)]
                 for steps, solves in zip(do_step[solver], solve[solver])],
                "ms", "one step's do_step wall time minus its solve_time_ms"),
            "runs": runs[solver],
            "errors": errors,
        }
    names = list(variants)
    pairs = [(a, b) for i, b in enumerate(names) for a in names[i + 1:]]
    return {
        "measures": "the NMPC Controller's solve time per 30 ms control step (its solve_time_ms "
                    "output, as summary.json's nmpc_solve_ms) and the wall time of its do_step, "
                    f"in closed loop with the plant from the default start, {stop_time:g} s of "
                    f"{NMPC_CONFIG.relative_to(ROOT)} (read through cosim.load_system) per solver",
        "method": "one native master per solver, stepped in lockstep (step k of each before step "
                  "k + 1, order alternated); each loop ends at the stop time, a fall or a "
                  "controller error (recorded). The loops diverge after the first step, so the "
                  "solvers see similar but not identical problems (benchmarks/nmpc_solve.py "
                  "replays identical ones)",
        "settings": {**size, "config": str(NMPC_CONFIG.relative_to(ROOT)),
                     "stop_time_s": stop_time, "solvers": list(SOLVERS),
                     "variants": {name: dict(o) for name, o in variants.items()},
                     "config_solver": default_solver},
        "variants": figures,
        "ratios": ratios(figures, pairs),
    }


BENCHMARKS: dict[str, Callable[[dict, Callable[[str], None]], dict]] = {
    "model": bench_model,
    "plant": bench_plant,
    "master": bench_master,
    "fmu": bench_fmu,
    "nmpc": bench_nmpc,
}


# -- the suite -------------------------------------------------------------------------------
def select(only: list[str] | None) -> list[str]:
    """The benchmarks to run, in the suite's order; ValueError names an unknown one."""
    if not only:
        return list(BENCHMARKS)
    unknown = [name for name in only if name not in BENCHMARKS]
    if unknown:
        raise ValueError(f"unknown benchmark{'s' if len(unknown) > 1 else ''} "
                         f"{', '.join(repr(n) for n in unknown)}; valid names: "
                         f"{', '.join(BENCHMARKS)}")
    return [name for name in BENCHMARKS if name in only]


def _write(path: Path, document: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(path.name + ".tmp")
    temporary.write_text(json.dumps(document, indent=2) + "\n")
    os.replace(temporary, path)


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def run_suite(json_path: str | Path, quick: bool = False, only: list[str] | None = None,
              say: Callable[[str], None] = _stderr) -> dict:
    """Run the selected benchmarks, rewriting `json_path` after each; return the document.

    Each entry of `benchmarks` has `status` ok / skipped (with `reason`) / error (with `error`
    and `traceback`) / interrupted, and `wall_s`. A KeyboardInterrupt is recorded, then re-raised.
    """
    names = select(only)
    path = Path(json_path)
    mode = "quick" if quick else "full"
    document = {
        "suite": "biped-cosim bench", "format": FORMAT, "mode": mode, "selected": names,
        "started": datetime.now(timezone.utc).isoformat(timespec="seconds"), "finished": None,
        "machine": machine(), "git": _git(), "noise": NOISE_NOTE, "benchmarks": {},
    }
    _write(path, document)
    say(f"bench: {mode} run of {', '.join(names)} -> {path}")
    for index, name in enumerate(names, 1):
        size = SIZES[name][mode]
        sizes = ", ".join(f"{k}={v}" for k, v in size.items())
        say(f"bench: [{index}/{len(names)}] {name} ({sizes})")
        load_before = _load_average()
        start = time.perf_counter()
        try:
            entry = {"status": "ok", **BENCHMARKS[name](size, say)}
        except Skipped as skip:
            entry = {"status": "skipped", "reason": str(skip)}
        except KeyboardInterrupt:
            entry = {"status": "interrupted"}
            document["benchmarks"][name] = {**entry, "wall_s": time.perf_counter() - start}
            _write(path, document)
            raise
        except Exception as error:  # noqa: BLE001 - recorded; the other benchmarks go on
            entry = {"status": "error", "error": f"{type(error).__name__}: {error}",
                     "traceback": traceback.format_exc()}
        if entry["status"] == "ok" and any(v.get("errors")
                                           for v in entry.get("variants", {}).values()):
            entry["status"] = "partial"
        entry["wall_s"] = time.perf_counter() - start
        entry["load_average"] = {"before": load_before, "after": _load_average()}
        document["benchmarks"][name] = entry
        _write(path, document)
        _report(name, entry, say)
    document["finished"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    _write(path, document)
    return document


def _report(name: str, entry: dict, say: Callable[[str], None]) -> None:
    status = entry["status"]
    if status == "skipped":
        say(f"bench: {name} skipped: {entry['reason']}")
        return
    if status == "error":
        say(f"bench: {name} FAILED: {entry['error']}")
        return
    say(f"bench: {name} {status} in {entry['wall_s']:.1f} s")
    for line in describe_variants(entry.get("variants", {})):
        say(line)
    for label, value in entry.get("ratios", {}).items():
        spread = value.get("per_repeat")
        extra = f"  (per repeat {spread['min']:.3g}..{spread['max']:.3g})" if spread else ""
        say(f"    ratio {label:44s} {value['value']:.3g}{extra}")
    for variant, figures in entry.get("variants", {}).items():
        for error in figures.get("errors", []):
            say(f"    {variant}: error: {error}")
