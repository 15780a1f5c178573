"""Why every touchdown of this robot releases the rear foot: the rear ankle's impulse under the
pinned impact map (4) is P_rear = A P_front (`BipedModel.rear_impulse_gain`). The rear foot stays
pushed for some landing inside the front foot's friction cone only where A_zz + mu |A_zx| > 0.

Samples double-support postures a walk can touch down in (the front ankle 0.15-0.6 m ahead and
within 0.3 m in height of the rear one, the hip 0.8-1.02 m above the higher ankle, the torso
within 3 deg of upright), seeded, and prints the distribution of A_zz and the fraction of postures
where some landing keeps the rear foot pushed.

    .venv/bin/python scripts/rear_impulse_scan.py [--samples N] [--mu 0.8] [--seed 0]
"""

from __future__ import annotations

import argparse

import numpy as np

from biped_cosim.core.biped_model import BipedModel


def touchdown_postures(model: BipedModel, samples: int, seed: int) -> np.ndarray:
    """Absolute angles theta (rad) of accepted double-support postures (rejection sampling)."""
    rng = np.random.default_rng(seed)
    accepted = []
    while len(accepted) < samples:
        theta = rng.uniform(-0.9, 0.9, 5)
        theta[2] = np.deg2rad(rng.uniform(-3.0, 3.0))
        points = model.points(theta)
        front, hip = points["ankle_swing"], points["hip"]
        if (0.15 <= front[0] <= 0.6 and abs(front[1]) <= 0.3
                and 0.8 <= hip[1] - max(0.0, front[1]) <= 1.02):
            accepted.append(theta)
    return np.array(accepted)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--mu", type=float, default=0.8, help="friction coefficient")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    model = BipedModel()
    gains = np.array([model.rear_impulse_gain(t) for t in touchdown_postures(
        model, args.samples, args.seed)])
    a_zz, a_zx = gains[:, 1, 1], gains[:, 1, 0]
    kept = a_zz + args.mu * np.abs(a_zx) > 0.0
    print(f"{len(gains)} postures: A_zz median {np.median(a_zz):.3f}, "
          f"10/90 % {np.percentile(a_zz, 10):.3f} / {np.percentile(a_zz, 90):.3f}; "
          f"A_zz < 0 in {100 * np.mean(a_zz < 0):.1f} %")
    print(f"some landing inside the friction cone (mu {args.mu}) keeps the rear foot pushed in "
          f"{100 * np.mean(kept):.1f} % of them")


if __name__ == "__main__":
    main()
