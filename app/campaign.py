"""`biped-cosim campaign`: the yardstick of issue 10, many seeded closed-loop runs in parallel.

Every run is one co-simulation, `biped_cosim.cosim.run_system` on a scenario config
(configs/*.toml) with overrides, i.e. exactly what `biped-cosim run CONFIG --set ...` does: one
closed loop, the same in a campaign as on the command line. Runs go to local processes
(`--jobs N`, spawn) or to a Dask cluster (`--scheduler ADDRESS`, or `local` for a LocalCluster);
a run depends only on its scenario, so the results are the same either way (they are sorted back
into scenario order before the table is written).

Output (DIR = --out):

- DIR/runs.jsonl: one JSON line per run as it finishes (a failing run is recorded with
  status "error" and its message; it never loses the others);
- DIR/runs/<family>/<run>/: the run's summary.json and run.json (results.csv only with
  --keep-results);
- DIR/campaign.md and DIR/campaign.json at the end: per family the strict success rate, a
  histogram of fall reasons, treads up/down, torso, CoP margin, solve-time median/p95.

Strict success (issue 10): no fall, every centre of pressure inside its foot at every macro step
(zmp_inside_fraction = 1), |u| <= 350 N m, torso within +-3 deg, COM horizontal velocity >= 0,
every tread reached (on flat ground: at least `MIN_FLAT_STEPS` steps), and the run completed.

Families (`FAMILIES`; --family picks some, --count N keeps the first N of each family's list,
--skip N drops its first N items before that, --quick a small preset; `--family random --skip 20
--count 20` is seeds 20-39, runs a screen was not tuned on):

- random: 100 seeded staircases (rise 0.05-0.30 m, run 0.25-0.45 m, 5 up, a 1 m landing, 5 down)
  x 2 first-riser positions;
- everyday (0.17/0.30, 6 up, 6 down), swapped (the paper's stairs swapped, 0.2/0.35, 3 up, 3
  down), down (down-only, rises 0.10, 0.15, 0.20, 0.25 m on 0.35 m runs, 3 down): each from 5
  first-riser positions in 0.6-1.2 m;
- push: flat ground, +-100 N m on the torso for 0.15 s at 20 start times in 2-6 s, each walk run
  until 4 s after the push and required to make a step every 2 s on average; push_sweep:
  150, 200, 300 N m (+-) at 5 of those times; the table gives the largest push impulse (N m s)
  survived per start phase (single / double support at the push's start, from results.csv);
- torso: +30 % torso mass and inertia (true plant), exact model, flat ground and the swapped
  stairs from 5 positions;
- backends: the same 10 random staircases on the hand and the Drake plants; the table says
  whether each pair has the same outcome (fell, fall category, steps, treads, strict) and
  the same but for the step count.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import statistics
import sys
import time
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path

from biped_cosim.cosim.interrupts import signal_label
from biped_cosim.cosim.parallel import map_tasks

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"

TORQUE_LIMIT_NM = 350.0
TORSO_LIMIT_DEG = 3.0
MIN_FLAT_STEPS = 10
FIRST_RISER_POSITIONS = (0.6, 0.75, 0.9, 1.05, 1.2)
RANDOM_POSITIONS = (0.8, 1.0)
PUSH_TIMES = tuple(round(2.0 + 4.0 * k / 19, 4) for k in range(20))
PUSH_SWEEP_TIMES = PUSH_TIMES[::4]
PUSH_SWEEP_TORQUES = (150.0, 200.0, 300.0)
PUSH_DURATION_S = 0.15
PUSH_AFTER_S = 4.0          # a pushed walk must go on this long after the push's end
DOWN_RISES = (0.10, 0.15, 0.20, 0.25)


MACRO_STEP_S = 0.03
TOUCHDOWN_FALL_S = MACRO_STEP_S  # a fall this soon after a touchdown is in the touchdown's step


def _whole_steps(stop_time: float) -> float:
    """The stop time rounded to whole 30 ms macro steps (the master requires them)."""
    return round(round(stop_time / MACRO_STEP_S) * MACRO_STEP_S, 2)


@dataclass(frozen=True)
class Scenario:
    """One run: a config with overrides ("instance.parameter" -> value) and what it must reach."""

    family: str
    name: str
    config: str
    overrides: dict
    stop_time: float
    treads_up: int = 0
    treads_down: int = 0
    min_steps: int = 0
    push_start: float | None = None
    pair: str | None = None         # backends family: the staircase both plants walk

    @property
    def run_id(self) -> str:
        return f"{self.family}/{self.name}"


def _stairs(rise: float, run: float, up: int, down: int, landing: float = 1.0) -> str:
    pairs = [f"{rise}:{run}"] * up + ([f"0:{landing}"] if landing and up and down else [])
    return ",".join(pairs + [f"{-rise}:{run}"] * down)


def _random(family: str, seed: int, x: float, extra: dict | None = None, pair=None) -> Scenario:
    return Scenario(family, f"seed{seed}@{x:g}" + (f"-{pair}" if pair else ""),
                    "random_stairs.toml", {"plant.random_stairs_seed": seed,
                                           "plant.stairs_start_x": x, **(extra or {})},
                    30.0, 5, 5, pair=f"seed{seed}@{x:g}" if pair else None)


def family_scenarios(family: str, count: int | None = None, quick: bool = False,
                     skip: int = 0) -> list[Scenario]:
    """The scenarios of one family, in a fixed order (`skip` drops the first N items of the
    family's list: staircases, positions, start times; `count` keeps the first N of the rest;
    `quick` a small preset)."""
    if skip < 0:
        raise ValueError(f"skip must be >= 0, got {skip}")

    def first(items, n_quick):
        items = list(items)[skip:]
        n = count if count is not None else (n_quick if quick else len(items))
        return items[:n]

    if family == "random":
        return [_random(family, seed, x) for seed in first(range(100), 5) for x in RANDOM_POSITIONS]
    if family == "everyday":
        return [Scenario(family, f"x{x:g}", "everyday_stairs.toml", {"plant.stairs_start_x": x},
                         30.0, 6, 6) for x in first(FIRST_RISER_POSITIONS, 2)]
    if family == "swapped":
        return [Scenario(family, f"x{x:g}", "paper_stairs_swapped.toml",
                         {"plant.stairs_start_x": x}, 20.01, 3, 3)
                for x in first(FIRST_RISER_POSITIONS, 2)]
    if family == "down":
        return [Scenario(family, f"rise{rise:g}@{x:g}", "flat_ground.toml",
                         {"plant.stairs": _stairs(rise, 0.35, 0, 3), "plant.stairs_start_x": x},
                         13.98, 0, 3)
                for rise in first(DOWN_RISES, 2) for x in first(FIRST_RISER_POSITIONS, 2)]
    if family in ("push", "push_sweep"):
        times = first(PUSH_TIMES, 4) if family == "push" else first(PUSH_SWEEP_TIMES, 2)
        torques = (100.0,) if family == "push" else PUSH_SWEEP_TORQUES[: (2 if quick else None)]
        return [Scenario(family, f"{sign * torque:+g}Nm@{t:g}s", "flat_ground.toml",
                         {"plant.push_torque": sign * torque, "plant.push_start": t,
                          "plant.push_duration": PUSH_DURATION_S},
                         _whole_steps(t + PUSH_DURATION_S + PUSH_AFTER_S),
                         min_steps=int(t + PUSH_DURATION_S + PUSH_AFTER_S) // 2, push_start=t)
                for torque in torques for t in times for sign in (1, -1)]
    if family == "torso":
        torso = {"plant.torso_mass_scale": 1.3, "plant.torso_inertia_scale": 1.3,
                 "controller.model": "exact"}
        return ([Scenario(family, "flat", "flat_ground.toml", torso, 18.0,
                          min_steps=MIN_FLAT_STEPS)]
                + [Scenario(family, f"swapped@{x:g}", "paper_stairs_swapped.toml",
                            {**torso, "plant.stairs_start_x": x}, 20.01, 3, 3)
                   for x in first(FIRST_RISER_POSITIONS, 1)])
    if family == "backends":
        return [_random(family, seed, RANDOM_POSITIONS[0], {"plant.backend": backend}, backend)
                for seed in first(range(10), 2) for backend in ("hand", "drake")]
    raise ValueError(f"unknown family {family!r} (known: {', '.join(FAMILIES)})")


FAMILIES = ("random", "everyday", "swapped", "down", "push", "push_sweep", "torso", "backends")


# -- one run (in a worker) ---------------------------------------------------------------------
def _columns(path: Path, names) -> dict[str, list[str]]:
    """Some columns of a results.csv as strings (missing columns: empty lists)."""
    with open(path, newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader)
        index = {name: header.index(name) for name in names if name in header}
        values = {name: [] for name in names}
        for row in reader:
            for name, i in index.items():
                values[name].append(row[i])
    return values


def touchdown_to_fall_s(event_log) -> float | None:
    """Seconds from the last touchdown to the fall in a plant event log (summary.json's
    `plant_event_log`, lines "t=T s KIND: detail"); None without a fall or a touchdown before it."""
    touchdown = None
    for line in event_log or ():
        stamp, _, rest = line.partition(" s ")
        kind = rest.split(":", 1)[0]
        if kind == "touchdown":
            touchdown = float(stamp.removeprefix("t="))
        elif kind == "fall":
            return None if touchdown is None else float(stamp.removeprefix("t=")) - touchdown
    return None


def fall_stage(scenario: Scenario, summary: dict) -> str:
    """Where a walk fell: "up" (a tread up not reached), "down" (every tread up reached, a tread
    down not), "after" (every tread reached), "flat" (a scenario without stairs)."""
    if scenario.treads_up == 0 and scenario.treads_down == 0:
        return "flat"
    if int(summary.get("stairs_ascended", 0)) < scenario.treads_up:
        return "up"
    if int(summary.get("stairs_descended", 0)) < scenario.treads_down:
        return "down"
    return "after"


def run_scenario(task) -> dict:
    """Run one scenario through the co-simulation master; never raises (errors are recorded)."""
    scenario, out_dir, extra_overrides, keep_results = task
    scenario = Scenario(**scenario) if isinstance(scenario, dict) else scenario
    directory = Path(out_dir) / "runs" / scenario.family / scenario.name
    record = {"family": scenario.family, "name": scenario.name, "scenario": asdict(scenario),
              "host": os.uname().nodename, "pid": os.getpid()}
    started = time.perf_counter()
    try:
        from biped_cosim.cosim.run import run_system
        overrides = {**scenario.overrides, **extra_overrides}
        result = run_system(CONFIGS / scenario.config, directory, overrides,
                            stop_time=scenario.stop_time, progress=False, plots=None)
        summary = result.summary
        columns = _columns(result.results_csv, ("time", "controller.solve_time_ms", "plant.phase"))
        solves = [float(v) for v in columns["controller.solve_time_ms"][1:] if v not in ("", "nan")]
        phase_at_push = None
        fell_before_push = (scenario.push_start is not None and bool(summary.get("fell"))
                            and float(summary.get("sim_time_s", 0.0)) <= scenario.push_start)
        if scenario.push_start is not None and columns["plant.phase"] and not fell_before_push:
            times = [float(v) for v in columns["time"]]
            k = min(range(len(times)), key=lambda i: abs(times[i] - scenario.push_start))
            phase_at_push = int(float(columns["plant.phase"][k]))
        if not keep_results:
            result.results_csv.unlink(missing_ok=True)
        record.update(status=summary.get("status", result.status),
                      error=(summary["error"] or {}).get("message")
                      if summary.get("error") else None,
                      summary={k: v for k, v in summary.items()
                               if k not in ("components", "plant_event_log")},
                      solve_ms=solves, phase_at_push=phase_at_push,
                      touchdown_to_fall_s=touchdown_to_fall_s(summary.get("plant_event_log")))
    except Exception as error:  # noqa: BLE001 - a failing run is recorded, never lost
        record.update(status="error", error=f"{type(error).__name__}: {error}",
                      traceback=traceback.format_exc(), summary={}, solve_ms=[],
                      phase_at_push=None)
    record["wall_s"] = round(time.perf_counter() - started, 2)
    record.update(judge(scenario, record))
    return record


# -- judging a run --------------------------------------------------------------------------
def fall_category(reason: str | None) -> str:
    """The histogram bin of a fall reason: the plant's class of it (components.plant.FALL_CODES)."""
    from biped_cosim.components.plant import fall_class
    return fall_class(reason or "")[1]


def judge(scenario: Scenario, record: dict) -> dict:
    """The strict criteria of issue 10 on one run's summary."""
    s = record.get("summary") or {}
    if record.get("status") == "error" or not s:
        return {"success": False, "fell": True, "fall_category": "error",
                "fall_reason": f"run error: {record.get('error')}"}
    fell = bool(s.get("fell"))
    checks = {
        "no_fall": not fell,
        "completed": s.get("status") in ("completed", "stopped") and not fell,
        "cop_inside": float(s.get("zmp_inside_fraction", 0.0)) >= 1.0,
        "torque": float(s.get("max_abs_torque_nm", math.inf)) <= TORQUE_LIMIT_NM + 1e-9,
        "torso": float(s.get("max_abs_torso_deg", math.inf)) <= TORSO_LIMIT_DEG + 1e-9,
        "com_vx": float(s.get("min_com_vx", -math.inf)) >= -1e-9,
        "treads": (int(s.get("stairs_ascended", 0)) >= scenario.treads_up
                   and int(s.get("stairs_descended", 0)) >= scenario.treads_down),
        "steps": int(s.get("steps", 0)) >= scenario.min_steps,
    }
    return {"success": all(checks.values()), "criteria": checks, "fell": fell,
            "fall_reason": s.get("fall_reason"),
            "fall_category": fall_category(s.get("fall_reason")) if fell else None}


# -- the table ------------------------------------------------------------------------------
def _median(values):
    """The median of a list (nan for an empty one)."""
    return statistics.median(values) if values else math.nan


def _fell_before_push(record) -> bool:
    """The run fell before its push started (its start phase says nothing then)."""
    return bool(record["fell"] and float(record["summary"].get("sim_time_s", 0.0))
                <= record["scenario"]["push_start"])


def _percentile(values, q):
    if not values:
        return math.nan
    ordered = sorted(values)
    k = (len(ordered) - 1) * q / 100.0
    lo, hi = math.floor(k), math.ceil(k)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (k - lo)


def family_table(family: str, records: list[dict]) -> dict:
    """The aggregate figures of one family."""
    n = len(records)
    ok = [r for r in records if r["success"]]
    fell = [r for r in records if r["fell"]]
    histogram: dict[str, int] = {}
    for r in fell:
        histogram[r["fall_category"]] = histogram.get(r["fall_category"], 0) + 1
    summaries = [r["summary"] for r in records if r["summary"]]
    up = sum(int(s.get("stairs_ascended", 0)) for s in summaries)
    down = sum(int(s.get("stairs_descended", 0)) for s in summaries)
    up_needed = sum(Scenario(**r["scenario"]).treads_up for r in records)
    down_needed = sum(Scenario(**r["scenario"]).treads_down for r in records)
    solves = [v for r in records for v in r["solve_ms"]]
    failed_criteria: dict[str, int] = {}
    for r in records:
        for name, passed in (r.get("criteria") or {}).items():
            if not passed:
                failed_criteria[name] = failed_criteria.get(name, 0) + 1
    table = {
        "family": family, "runs": n, "strict_successes": len(ok),
        "strict_success_rate": len(ok) / n if n else math.nan,
        "falls": len(fell), "fall_reasons": dict(sorted(histogram.items(), key=lambda kv: -kv[1])),
        "criteria_failed": failed_criteria,
        "treads_up": up, "treads_up_needed": up_needed,
        "treads_down": down, "treads_down_needed": down_needed,
        "max_abs_torso_deg_median": _median([s.get("max_abs_torso_deg", math.nan)
                                             for s in summaries]),
        "max_abs_torso_deg_max": max((s.get("max_abs_torso_deg", math.nan) for s in summaries),
                                     default=math.nan),
        "min_cop_margin_m_median": _median([s.get("min_zmp_margin_m", math.nan)
                                            for s in summaries]),
        "min_cop_margin_m_min": min((s.get("min_zmp_margin_m", math.nan) for s in summaries),
                                    default=math.nan),
        "solve_ms_median": _percentile(solves, 50), "solve_ms_p95": _percentile(solves, 95),
        "solves": len(solves),
        "wall_s_total": round(sum(r["wall_s"] for r in records), 1),
    }
    table.update(_fall_timing(fell))
    if family in ("push", "push_sweep"):
        best: dict[str, float] = {}
        for r in records:
            sc = Scenario(**r["scenario"])
            before = r["fell"] and float(r["summary"].get("sim_time_s", 0.0)) <= sc.push_start
            phase = ("fell before the push" if before or r.get("phase_at_push") is None
                     else {0: "single", 1: "double"}[r["phase_at_push"]])
            impulse = abs(float(sc.overrides["plant.push_torque"])) * PUSH_DURATION_S
            sign = "+" if float(sc.overrides["plant.push_torque"]) > 0 else "-"
            key = f"{phase}{sign}"
            best.setdefault(key, 0.0)
            if not r["fell"]:
                best[key] = max(best[key], impulse)
        table["largest_impulse_survived_nms"] = dict(sorted(best.items()))
        table["push_start_phases"] = {name: sum(1 for r in records if r.get("phase_at_push") == k
                                                and not _fell_before_push(r))
                                      for k, name in ((0, "single"), (1, "double"))}
    if family == "backends":
        pairs: dict[str, dict] = {}
        for r in records:
            sc = Scenario(**r["scenario"])
            s = r["summary"]
            pairs.setdefault(sc.pair, {})[sc.overrides.get("plant.backend")] = (
                r["fell"], r["fall_category"], s.get("steps"), s.get("stairs_ascended"),
                s.get("stairs_descended"), bool(r.get("success")))
        same = {k: (len(v) == 2 and v.get("hand") == v.get("drake")) for k, v in pairs.items()}
        table["same_outcome"] = sum(same.values())
        # the same but for the step count: a 1e-9 difference between the plants can move a
        # step's timing in a chaotic walk, and with it the number of steps in the same time
        without_steps = {k: len(v) == 2 and _without_steps(v.get("hand")) == _without_steps(
            v.get("drake")) for k, v in pairs.items()}
        table["same_result_but_steps"] = sum(without_steps.values())
        table["pairs"] = len(pairs)
        table["pair_outcomes"] = {k: {b: list(o) for b, o in v.items()} for k, v in pairs.items()}
    return table


def _without_steps(outcome):
    """A backends pair's outcome (fell, fall category, steps, treads up, treads down, strict)
    without its step count."""
    return None if outcome is None else outcome[:2] + outcome[3:]


def _fall_timing(fell: list[dict]) -> dict:
    """Where the falls happened (`fall_stage`) and how many came within TOUCHDOWN_FALL_S after a
    touchdown (records written before that field existed count as unknown)."""
    stages: dict[str, int] = {}
    for r in fell:
        stage = fall_stage(Scenario(**r["scenario"]), r["summary"])
        stages[stage] = stages.get(stage, 0) + 1
    delays = [r.get("touchdown_to_fall_s") for r in fell]
    return {"fall_stages": stages,
            "falls_in_a_touchdown_step": sum(1 for d in delays
                                             if d is not None and d <= TOUCHDOWN_FALL_S + 1e-9),
            "falls_touchdown_unknown": sum(1 for r in fell if "touchdown_to_fall_s" not in r)}


def _fmt(value, spec):
    missing = value is None or (isinstance(value, float) and math.isnan(value))
    return "-" if missing else format(value, spec)


def markdown(tables: list[dict], header: str = "") -> str:
    lines = ([header, ""] if header else []) + [
        "| family | runs | strict success | falls | fall reasons | treads up | treads down | "
        "max abs torso deg (median / max) | min CoP margin m (median / min) | solve ms median / "
        "p95 |",
        "|---|---|---|---|---|---|---|---|---|---|"]
    for t in tables:
        reasons = ", ".join(f"{k} {v}" for k, v in t["fall_reasons"].items()) or "-"
        lines.append(
            f"| {t['family']} | {t['runs']} | {t['strict_successes']}/{t['runs']} "
            f"({100 * t['strict_success_rate']:.0f} %) | {t['falls']} | {reasons} | "
            f"{t['treads_up']}/{t['treads_up_needed']} | "
            f"{t['treads_down']}/{t['treads_down_needed']} | "
            f"{_fmt(t['max_abs_torso_deg_median'], '.2f')} / "
            f"{_fmt(t['max_abs_torso_deg_max'], '.2f')} | "
            f"{_fmt(t['min_cop_margin_m_median'], '+.3f')} / "
            f"{_fmt(t['min_cop_margin_m_min'], '+.3f')} | "
            f"{_fmt(t['solve_ms_median'], '.1f')} / {_fmt(t['solve_ms_p95'], '.1f')} |")
    extra = []
    for t in tables:
        if "largest_impulse_survived_nms" in t:
            best = ", ".join(f"{k}: {v:g}" for k, v in t["largest_impulse_survived_nms"].items())
            extra.append(f"- {t['family']}: largest push impulse survived (N m s) by phase and "
                         f"sign at the push's start: {best}; starts {t['push_start_phases']}")
        if "same_outcome" in t:
            extra.append(f"- {t['family']}: same outcome on hand and Drake plants: "
                         f"{t['same_outcome']}/{t['pairs']} staircases (fall, fall category, "
                         f"steps, treads, strict); the same but for the step count: "
                         f"{t.get('same_result_but_steps', '-')}/{t['pairs']}")
        if t.get("fall_stages"):
            stages = ", ".join(f"{k} {v}" for k, v in sorted(t["fall_stages"].items()))
            known = t["falls"] - t["falls_touchdown_unknown"]
            extra.append(f"- {t['family']}: falls by stage: {stages}; within "
                         f"{1000 * TOUCHDOWN_FALL_S:.0f} ms after a touchdown: "
                         f"{t['falls_in_a_touchdown_step']} of the {known} falls recorded with "
                         f"their touchdown time")
        if t["criteria_failed"]:
            extra.append(f"- {t['family']}: runs failing each criterion: "
                         + ", ".join(f"{k} {v}" for k, v in sorted(t["criteria_failed"].items())))
    return "\n".join(lines + ([""] + extra if extra else [])) + "\n"


# -- running many -----------------------------------------------------------------------------
def _worker_failed(task, error: Exception) -> dict:
    """The record of a run whose worker died (run_scenario itself never raises)."""
    scenario = task[0]
    record = {"family": scenario.family, "name": scenario.name, "scenario": asdict(scenario),
              "status": "error", "error": f"worker failed: {type(error).__name__}: {error}",
              "summary": {}, "solve_ms": [], "phase_at_push": None, "wall_s": 0.0}
    record.update(judge(scenario, record))
    return record


def run_campaign(out_dir, families=FAMILIES, count: int | None = None, quick: bool = False,
                 jobs: int = 2, scheduler: str | None = None, overrides: dict | None = None,
                 keep_results: bool = False, say=None, skip: int = 0) -> dict:
    """Run the families' scenarios and write DIR/runs.jsonl, DIR/campaign.md, DIR/campaign.json."""
    say = say or (lambda text: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    overrides = dict(overrides or {})
    scenarios = [s for f in families for s in family_scenarios(f, count, quick, skip=skip)]
    order = {s.run_id: i for i, s in enumerate(scenarios)}
    tasks = [(s, str(out), overrides, keep_results) for s in scenarios]
    started = time.perf_counter()
    records = []
    say(f"campaign: {len(tasks)} runs ({', '.join(families)}) with "
        f"{'dask ' + scheduler if scheduler else f'{jobs} local processes'}; overrides {overrides}")
    # Ctrl-C (and SIGTERM / SIGHUP, which the command line turns into it): the workers are
    # stopped (map_tasks), the tables of the runs finished so far are written
    interrupted = None
    try:
        _collect_records(map_tasks(run_scenario, tasks, jobs, scheduler,
                                   on_failure=_worker_failed), out, records, len(tasks), say)
    except KeyboardInterrupt as interrupt:
        interrupted = interrupt
    records.sort(key=lambda r: order[f"{r['family']}/{r['name']}"])
    tables = [family_table(f, [r for r in records if r["family"] == f]) for f in families
              if any(r["family"] == f for r in records)]
    elapsed = time.perf_counter() - started
    header = (f"Campaign: {len(records)} runs, overrides {overrides or 'none'}, "
              f"{'quick' if quick else 'full'}{f', count {count}' if count else ''}"
              f"{f', skip {skip}' if skip else ''}; "
              f"{elapsed:.0f} s wall"
              + (f"; INTERRUPTED ({signal_label(getattr(interrupted, 'signal_name', None))}) "
                 f"after {len(records)} of {len(tasks)} runs" if interrupted else ""))
    document = {"overrides": overrides, "quick": quick, "count": count, "skip": skip,
                "families": list(families),
                "wall_time_s": elapsed, "tables": tables,
                "runs": [{k: v for k, v in r.items() if k not in ("solve_ms", "traceback")}
                         for r in records]}
    (out / "campaign.json").write_text(json.dumps(document, indent=1, default=float))
    (out / "campaign.md").write_text(markdown(tables, header))
    say(f"campaign: wrote {out / 'campaign.md'} and {out / 'campaign.json'} in {elapsed:.0f} s")
    if interrupted is not None:
        raise interrupted
    return document


def _collect_records(mapper, out: Path, records: list, total: int, say) -> None:
    """Append each finished run to `records` and DIR/runs.jsonl (flushed), with a progress line."""
    with open(out / "runs.jsonl", "w") as lines:
        for record in mapper:
            records.append(record)
            lines.write(json.dumps(record, default=float) + "\n")
            lines.flush()
            outcome = "ok  " if record["success"] else ("FELL" if record["fell"] else "FAIL")
            s = record["summary"]
            say(f"[{len(records)}/{total}] {record['family']}/{record['name']}: {outcome} "
                f"steps={s.get('steps', '-')} up={s.get('stairs_ascended', '-')} "
                f"down={s.get('stairs_descended', '-')} {record['wall_s']:.0f} s"
                + (f" {record['fall_category']}: {(record['fall_reason'] or '')[:70]}"
                   if record["fell"] else ""))


def retable(out_dir, header: str = "") -> dict:
    """Rewrite DIR/campaign.md and DIR/campaign.json from DIR/runs.jsonl (every run judged again:
    the same table as at the end of the campaign; after a change of the judging or the bins, or
    to merge the lines of several campaigns into one file)."""
    out = Path(out_dir)
    records = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines() if line]
    for record in records:
        record.update(judge(Scenario(**record["scenario"]), record))
    families = [f for f in FAMILIES if any(r["family"] == f for r in records)]
    order = {f: i for i, f in enumerate(FAMILIES)}
    records.sort(key=lambda r: (order[r["family"]], r["name"]))
    tables = [family_table(f, [r for r in records if r["family"] == f]) for f in families]
    document = {"families": families, "tables": tables,
                "runs": [{k: v for k, v in r.items() if k not in ("solve_ms", "traceback")}
                         for r in records]}
    (out / "campaign.json").write_text(json.dumps(document, indent=1, default=float))
    (out / "campaign.md").write_text(markdown(tables, header or f"Campaign: {len(records)} runs "
                                              f"(tables rebuilt from {out / 'runs.jsonl'})"))
    return document


def _parse_set(items) -> dict:
    from biped_cosim.cosim.config import parse_override
    result = {}
    for text in items:
        override = parse_override(text)
        result[f"{override.instance}.{override.parameter}"] = override.value
    return result


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument("--family", action="append", choices=FAMILIES, metavar="NAME",
                        help=f"run only this family (repeatable; {', '.join(FAMILIES)})")
    parser.add_argument("--count", type=int, metavar="N",
                        help="keep the first N items of each family (staircases, positions, times)")
    parser.add_argument("--skip", type=int, default=0, metavar="N",
                        help="drop the first N items of each family first (with --count: a "
                             "held-out slice, e.g. --skip 20 --count 20 = random seeds 20-39)")
    parser.add_argument("--quick", action="store_true", help="a small preset of every family")
    parser.add_argument("--jobs", type=int, default=2, help="local worker processes (default 2)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help='run on a Dask cluster at ADDRESS ("local": a LocalCluster of '
                             '--jobs workers)')
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="INSTANCE.PARAM=VALUE", help="override for every run (repeatable)")
    parser.add_argument("--retable", action="store_true",
                        help="run nothing: rebuild DIR/campaign.md and .json from DIR/runs.jsonl")
    parser.add_argument("--keep-results", action="store_true",
                        help="keep every run's results.csv (default: summary.json and run.json "
                             "only)")


def main(args) -> int:
    if args.retable:
        retable(args.out)
        print(Path(args.out, "campaign.md").read_text())
        return 0
    document = run_campaign(args.out, tuple(args.family or FAMILIES), args.count, args.quick,
                            args.jobs, args.scheduler, _parse_set(args.overrides),
                            args.keep_results, say=lambda text: print(text, file=sys.stderr,
                                                                      flush=True),
                            skip=args.skip)
    print(Path(args.out, "campaign.md").read_text())
    return 0 if all(r["status"] != "error" for r in document["runs"]) else 1
