"""The README's picture: the four cells of one state-dimension pair on a tanh map, drawn by bppo.

    .venv/bin/python tools/four_cells_picture.py [--mu 1.6] [--sigma 0.8] [--out docs/img/four-cells.png]

Each panel is the density of the executed action a = tanh(u), u ~ N(mean, sigma^2), for one cell:
the policy's own mean and sigma (P11), its mean with sigma 0 (P10, a point mass), the centred mean
with its sigma (P01) and neither (P00). The shaded bands are the 5% margin (|a| >= 0.9), and every
probability printed is `bppo.four_cells` (the evaluator's computation), not this script's.
Exit status 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mu", type=float, default=1.6, help="the latent mean")
    p.add_argument("--sigma", type=float, default=0.8, help="the latent standard deviation")
    p.add_argument("--out", default="docs/img/four-cells.png")
    args = p.parse_args()
    if not (math.isfinite(args.mu) and math.isfinite(args.sigma) and args.sigma > 0):
        print(f"error: --mu {args.mu} / --sigma {args.sigma}: expected a finite mean and a sigma > 0", file=sys.stderr)
        return 2

    import bppo
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    margin = 0.05
    report = bppo.four_cells(np.array([[args.mu]]), np.array([math.log(args.sigma)]), map="tanh11", margins=[margin])
    cells = report.cells
    edge = 1 - 2 * margin
    a = np.linspace(-0.9995, 0.9995, 4001)
    u = np.arctanh(a)

    def density(mean: float, sigma: float) -> np.ndarray:
        z = (u - mean) / sigma
        return np.exp(-0.5 * z * z) / (sigma * math.sqrt(2 * math.pi)) / (1 - a * a)

    panels = [
        ("P11", "mean and sigma as learned", args.mu, args.sigma, cells.p11),
        ("P10", "the mean alone (sigma = 0)", args.mu, 0.0, cells.p10),
        ("P01", "sigma alone (mean centred)", 0.0, args.sigma, cells.p01),
        ("P00", "neither", 0.0, 0.0, cells.p00),
    ]
    fig = Figure(figsize=(9.0, 5.6), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    top = max(float(density(args.mu, args.sigma).max()), float(density(0.0, args.sigma).max())) * 1.1
    for ax, (name, what, mean, sigma, value) in zip(axes.flat, panels):
        for lo, hi in ((-1, -edge), (edge, 1)):
            ax.axvspan(lo, hi, color="tab:red", alpha=0.12, lw=0)
        if sigma > 0:
            d = density(mean, sigma)
            ax.plot(a, d, color="tab:blue")
            near = np.abs(a) >= edge
            ax.fill_between(a, 0, d, where=near, color="tab:red", alpha=0.5)
        else:
            ax.annotate("", xy=(math.tanh(mean), top * 0.9), xytext=(math.tanh(mean), 0),
                        arrowprops={"arrowstyle": "-|>", "color": "tab:blue", "lw": 2})
        ax.set_ylim(0, top)
        ax.set_title(f"{name} = {100 * value:.1f}%: {what}", fontsize=10)
        ax.set_yticks([])
    for ax in axes[1]:
        ax.set_xlabel("executed action a = tanh(u)")
    fig.suptitle(
        f"Four cells of one state-dimension pair on a tanh map (mean {args.mu:g}, sigma {args.sigma:g}, "
        f"5% margin: |a| >= {edge:g}, shaded)\n"
        f"interaction = P11 - P10 - P01 + P00 = {100 * cells.interaction:+.1f} points: the mean and the "
        "dispersion are redundant causes",
        fontsize=10,
    )
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    fig.savefig(args.out, dpi=110, metadata={"Software": None})
    print(f"{args.out}: P11 {cells.p11:.4f}, P10 {cells.p10:.4f}, P01 {cells.p01:.4f}, P00 {cells.p00:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
