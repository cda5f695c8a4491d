"""The burn-in each start needs at frames after the first, from the CSVs of
`cargo bench --bench warm_start` (transient_*.csv: max |z| of a 256-chain
ensemble against a long reference, needed: below 5 from there on) and of
`benches/warm_start/study.py` (<walk>_<box>.csv: max split-R-hat of 16
chains, needed: at most 1.01 from there on). Prints a Markdown table.

    python3 benches/warm_start/summary.py [results/warm_start]
"""

import csv
import sys
from pathlib import Path


def needed(points, ok):
    """Smallest grid value from which on `ok` holds (None if not at the end)."""
    need = None
    for b, v in sorted(points, reverse=True):
        if not ok(v):
            break
        need = b
    return need


def load(path, value, unit_key):
    rows = list(csv.DictReader(open(path)))
    by = {}
    for r in rows:
        by.setdefault(r["start"], []).append((int(r[unit_key]), float(r[value])))
    return by


def fmt(x):
    return "more than the grid" if x is None else str(x)


def main():
    d = Path(sys.argv[1] if len(sys.argv) > 1 else "results/warm_start")
    print("| walk | box | measure | unit | warm | Chebyshev centre | dispersed | Chebyshev / warm |")
    print("|---|---|---|---|---:|---:|---:|---:|")
    for walk, unit in (("coordinate", "sweeps"), ("billiard", "trajectories")):
        for box in ("full", "radius"):
            for kind, value, ok in (
                ("transient", "max_abs_z_later_frames", lambda v: v < 5.0),
                ("rhat", "max_rhat_later_frames", lambda v: v <= 1.01),
            ):
                name = f"transient_{walk}_{box}.csv" if kind == "transient" else f"{walk}_{box}.csv"
                p = d / name
                if not p.exists():
                    continue
                by = load(p, value, f"burn_in_{unit}")
                n = {k: needed(v, ok) for k, v in by.items()}
                w, c = n.get("warm"), n.get("chebyshev")
                if w is None or c is None:
                    ratio = "n/a"
                elif w == 0:
                    ratio = "warm needs none" if c > 0 else "neither needs any"
                else:
                    ratio = f"{c / w:.1f}x"
                measure = "ensemble max abs z < 5" if kind == "transient" else "split-R-hat <= 1.01"
                print(f"| {walk} | {box} | {measure} | {unit} | {fmt(w)} | {fmt(c)} | {fmt(n.get('dispersed'))} | {ratio} |")


if __name__ == "__main__":
    main()
