"""The eigenvalues of a Poincare analysis and the unit circle (matplotlib, Agg backend).

    plot_eigenvalues(result, path)   result: what `biped-cosim analyze poincare` writes
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: the paper's eigenvalues (64) ascending and (65) descending (re, im)
PAPER_ASCENDING = [(-0.7254, 0.0), (-0.5464, 0.0), (-0.0264, 0.0804), (-0.0264, -0.0804),
                   (0.4710, 0.3619), (0.4710, -0.3619), (0.9353, 0.0), (0.7099, 0.0562),
                   (0.7099, -0.0562), (0.5956, 0.0)]
PAPER_DESCENDING = [(-0.6319, 0.2820), (-0.6319, -0.2820), (-0.0112, 0.0756), (-0.0112, -0.0756),
                    (0.6549, 0.3766), (0.6549, -0.3766), (0.7273, 0.0), (0.6032, 0.0735),
                    (0.6032, -0.0735), (0.5540, 0.0)]


def _series(result: dict) -> list[tuple[str, list[dict]]]:
    """(label, eigenvalues) to draw: the paper's protocol, and each map's smallest-Delta and
    accepted estimates."""
    series = []
    paper = result.get("paper_protocol") or {}
    if paper.get("eigenvalues"):
        series.append((f"paper's protocol (mean of walks, Delta {paper['delta']})",
                       paper["eigenvalues"]))
    for name, m in (result.get("maps") or {}).items():
        for row in m.get("delta_sweep") or []:
            if row.get("eigenvalues") and row["delta"] == min(r["delta"] for r in m["delta_sweep"]):
                series.append((f"{name} map at its Newton point, Delta {row['delta']}",
                               row["eigenvalues"]))
    if not series and result.get("eigenvalues"):
        series.append(("eigenvalues", result["eigenvalues"]))
    return series


def plot_eigenvalues(result: dict, path: str | Path, title: str = "") -> Path:
    """Write a PNG of the eigenvalues (complex plane) with the unit circle and the paper's."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 6.0))
    angle = np.linspace(0.0, 2.0 * np.pi, 361)
    ax.plot(np.cos(angle), np.sin(angle), color="0.5", lw=1.0, label="unit circle")
    for values, label, marker in ((PAPER_ASCENDING, "paper (64), ascending", "+"),
                                  (PAPER_DESCENDING, "paper (65), descending", "x")):
        ax.scatter(*zip(*values), marker=marker, color="0.3", label=label)
    for (label, values), marker in zip(_series(result), "osD^v<>"):
        ax.scatter([e["re"] for e in values], [e["im"] for e in values], marker=marker,
                   facecolors="none", edgecolors=f"C{len(ax.collections) % 10}", label=label)
    limit = max(1.1, *(abs(e["re"]) + 0.1 for _, v in _series(result) for e in v),
                *(abs(e["im"]) + 0.1 for _, v in _series(result) for e in v))
    ax.set_xlim(-limit, limit)
    ax.set_ylim(-limit, limit)
    ax.set_aspect("equal")
    ax.axhline(0.0, color="0.85", lw=0.5)
    ax.axvline(0.0, color="0.85", lw=0.5)
    ax.set_xlabel("Re lambda")
    ax.set_ylabel("Im lambda")
    ax.set_title(title or str(result.get("config", "")), fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
