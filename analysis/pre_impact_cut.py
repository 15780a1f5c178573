"""A cut through the pre-impact Poincare map: P(x* + s e_i) for s on a grid (docs/analysis.md).

    .venv/bin/python -m biped_cosim.analysis.pre_impact_cut RESULT.json --state "theta_dot[1]" \
        [--span 0.004] [--points 17] [--map step]

RESULT.json is what `biped-cosim analyze poincare` wrote (its config, overrides, settings,
context and the map's fixed point). Prints one line per s: s (rad or rad/s), the evaluation's
decisions, P(x* + s e_i) - P(x* - span e_i) (rad, rad/s). A smooth map gives lines that change
linearly with s; jumps between neighbours are the map's discontinuities.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from biped_cosim.analysis.closed_loop import STATE_NAMES, PoincareSettings
from biped_cosim.analysis.pre_impact import evaluate
from biped_cosim.analysis.pre_impact_protocols import context_at, section_walk


def cut(result: dict, state: str, span: float, points: int, map_name: str = "step") -> list:
    """[(s, signature, P(x* + s e_i) or None)] in the analysis' context."""
    settings = PoincareSettings(**{k: tuple(v) if isinstance(v, list) else v
                                   for k, v in result["settings"].items()})
    config, overrides = result["config"], tuple(result["overrides"])
    walk, touchdown = result["context"]["walk"], result["context"]["touchdown"]
    walked = section_walk((config, overrides, settings, walk))
    point = next(p for p in walked["points"] if p["touchdown"] == touchdown)
    loop, context = context_at(config, overrides, settings, walk, point)
    m = result["maps"][map_name]
    x_star, steps, i = np.array(m["fixed_point"]), int(m["steps"]), STATE_NAMES.index(state)
    rows = []
    try:
        for s in np.linspace(-span, span, points):
            x = x_star.copy()
            x[i] += s
            e = evaluate(loop, context, x, steps, settings.step_s)
            rows.append((float(s), e.signature, e.image))
    finally:
        loop.close()
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("result")
    parser.add_argument("--state", required=True, choices=STATE_NAMES)
    parser.add_argument("--span", type=float, default=0.004)
    parser.add_argument("--points", type=int, default=17)
    parser.add_argument("--map", default="step", choices=("step", "stride"))
    args = parser.parse_args(argv)
    with open(args.result) as handle:
        result = json.load(handle)
    rows = cut(result, args.state, args.span, args.points, args.map)
    first = next((image for _, _, image in rows if image is not None), None)
    print("s " + " ".join(f"d{name}" for name in STATE_NAMES))
    for s, signature, image in rows:
        values = ("fell or failed" if image is None or first is None
                  else " ".join(f"{v:+.5f}" for v in image - first))
        print(f"{s:+.5f} [{signature}] {values}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
