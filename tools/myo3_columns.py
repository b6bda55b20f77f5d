"""The columns of the paper's tab:myo3 (mean log sigma, P11 / P10 / P01 at the 5% margin, E|mu|) and
the returns, from `bppo eval --json` results, one Markdown row per file.

    python3 tools/myo3_columns.py LABEL=EVAL.json [LABEL=EVAL.json ...]

Probabilities in percent, on the canonical evaluator's stochastic states; "realized" is the
fraction of executed stochastic action components within 5% of a bound (the check against P11).
Exit status 2 for an argument that is not LABEL=FILE or a file that is not an evaluation result.
"""

import json
import sys


def main(args) -> int:
    if not args:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    print("| condition | steps | mean log σ | P11 | P10 | P01 | E\\|μ\\| | realized | return (stoch.) | return (det.) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for arg in args:
        label, sep, path = arg.partition("=")
        if not sep:
            print(f"error: {arg!r}: expected LABEL=EVAL.json", file=sys.stderr)
            return 2
        try:
            with open(path) as f:
                r = json.load(f)
            g = r["geometry"]
            m = next(x for x in g["margins"] if abs(x["margin"] - 0.05) < 1e-12)
        except (OSError, ValueError, KeyError, StopIteration) as e:
            print(f"error: {path!r} is not a bppo eval result with a 5% margin row ({e})", file=sys.stderr)
            return 2
        s, d = r["stochastic"], r["deterministic"]
        print(
            f"| {label} | {r['checkpoint']['step']:,} | {g['mean_log_std']:+.3f} | {100 * m['p11']:.2f} | {100 * m['p10']:.2f} | "
            f"{100 * m['p01']:.2f} | {g['mean_abs_mu']:.3f} | {100 * s['near_boundary_realized']:.2f} | "
            f"{s['return_mean']:.1f} ± {s['return_sd']:.1f} | {d['return_mean']:.1f} ± {d['return_sd']:.1f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
