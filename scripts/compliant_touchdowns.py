"""Every touchdown of a walk, replayed on Drake's compliant contact: does the rear foot stay down?

    .venv/bin/python scripts/compliant_touchdowns.py [--config configs/everyday_stairs.toml]
        [--stop-time 30] [--set plant.impact_duration_s=0.005 ...] [--json FILE]

The walk runs on the hand-derived plant; each touchdown's pre-impact state and held torques are
recorded. Each is then replayed by drake_ref/compliant_touchdown.py at contact stiffnesses from
1e5 to 1e8 N/m (critically damped for a 10 kg effective mass), and the outcome (the rear foot's
normal force reaching zero or not) compared with the plant's rule at SAP's own impact duration:
the rear foot stays down where P_rear + duration * F_rear- >= 0 (core/plant_checks.py,
`resolve_impact`), at the quarter period (pi / 2) sqrt(m / k) of the stiffness under the landing
ankle's effective mass (the plant's `contact_stiffness_npm`), and with the instant impact
(duration 0, the rigid limit). Prints one row per stiffness; --json writes every touchdown.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from biped_cosim.core.biped_model import BipedModel
from biped_cosim.core.hybrid_plant import HandDerivedBackend
from biped_cosim.core.plant_checks import CheckSettings, effective_mass_z
from biped_cosim.cosim import run_system
from biped_cosim.drake_ref.compliant_touchdown import compliant_touchdown
from biped_cosim.drake_ref.floating import DrakeFloatingBiped

ROOT = Path(__file__).resolve().parents[1]
#: N/m; 4.86e5 is what Drake's MultibodyPlant gives this robot by default: its weight over the
#: default penetration allowance (MultibodyPlantConfig.penetration_allowance, 1 mm)
STIFFNESSES_NPM = (1e5, 4.86e5, 1e6, 1e7, 1e8)
EFFECTIVE_MASS_KG = 10.0


def record_touchdowns(config: str, stop_time: float | None, overrides: list[str]) -> list[dict]:
    """Run the walk; each touchdown's (theta, theta_dot-, held torques u) (rad, rad/s, N m)."""
    touchdowns, held = [], {}
    set_inputs, impact = HandDerivedBackend._set_inputs, HandDerivedBackend._impact

    def remember_inputs(self, u, torso_torque):
        held[id(self)] = [float(x) for x in u]
        return set_inputs(self, u, torso_torque)

    def remember_impact(self, theta, theta_dot_minus, released_foot="rear foot"):
        if released_foot == "rear foot":
            touchdowns.append({"theta": [float(x) for x in theta],
                               "theta_dot": [float(x) for x in theta_dot_minus],
                               "u": held.get(id(self))})
        return impact(self, theta, theta_dot_minus, released_foot)

    HandDerivedBackend._set_inputs, HandDerivedBackend._impact = remember_inputs, remember_impact
    try:
        with tempfile.TemporaryDirectory() as out:
            run_system(config, out, overrides=overrides, stop_time=stop_time, progress=False)
    finally:
        HandDerivedBackend._set_inputs, HandDerivedBackend._impact = set_inputs, impact
    return touchdowns


def replay(touchdown: dict, floating: DrakeFloatingBiped) -> dict:
    """The touchdown at every stiffness, with the rule's predictions."""
    theta, theta_dot = np.array(touchdown["theta"]), np.array(touchdown["theta_dot"])
    rear_pinned = floating.impact(theta, theta_dot, rear_pinned=True)[2]
    model = BipedModel()
    landing_mass = effective_mass_z(model.mass_matrix(theta), model.swing_ankle_jacobian(theta))
    cases = []
    for stiffness in STIFFNESSES_NPM:
        dissipation = 2.0 * np.sqrt(EFFECTIVE_MASS_KG / stiffness)
        step = 1e-4 if stiffness < 1e8 else 2e-5
        case = compliant_touchdown(theta, theta_dot, stiffness, dissipation, step,
                                   u=touchdown["u"])
        duration = case["impact_duration_s"] or 0.0
        case["rule_stays"] = bool(rear_pinned[1] + duration * case["rear_load_n"][1] >= 0.0)
        quarter = CheckSettings(contact_stiffness_npm=stiffness).impact_duration(landing_mass)
        case["quarter_period_s"] = quarter
        case["quarter_rule_stays"] = bool(rear_pinned[1] + quarter * case["rear_load_n"][1] >= 0.0)
        cases.append(case)
    return {**touchdown, "rear_impulse_pinned_ns": rear_pinned.tolist(),
            "landing_effective_mass_kg": landing_mass,
            "rigid_stays": bool(rear_pinned[1] >= 0.0), "cases": cases}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(ROOT / "configs" / "everyday_stairs.toml"))
    parser.add_argument("--stop-time", type=float, default=None)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args(argv)
    touchdowns = record_touchdowns(args.config, args.stop_time, args.overrides)
    floating = DrakeFloatingBiped()
    results = [replay(t, floating) for t in touchdowns]
    pulls = [r["rear_impulse_pinned_ns"][1] for r in results]
    print(f"{len(results)} touchdowns; pinned rear impulse P_z from {min(pulls):.3g} to "
          f"{max(pulls):.3g} N s; the instant impact keeps the rear foot down at "
          f"{sum(r['rigid_stays'] for r in results)}")
    print("stiffness N/m | impact ms (median) | quarter period / SAP's (median, range) | SAP: "
          "rear stays | rule at SAP's duration agrees | rule at the quarter period agrees")
    for k, stiffness in enumerate(STIFFNESSES_NPM):
        cases = [r["cases"][k] for r in results]
        durations = [1e3 * (c["impact_duration_s"] or 0.0) for c in cases]
        stays = sum(not c["rear_left"] for c in cases)
        agree = sum(c["rule_stays"] == (not c["rear_left"]) for c in cases)
        agree_quarter = sum(c["quarter_rule_stays"] == (not c["rear_left"]) for c in cases)
        ratios = [c["quarter_period_s"] / c["impact_duration_s"] for c in cases
                  if c["impact_duration_s"]]
        print(f"{stiffness:13.0e} | {np.median(durations):18.2f} | {np.median(ratios):.2f} "
              f"({min(ratios):.2f}-{max(ratios):.2f}) | {stays:3d} of {len(cases):3d} "
              f"| {agree:3d} of {len(cases)} | {agree_quarter:3d} of {len(cases)}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
