"""Burn-in needed at frames after the first, warm against cold starts.

gait2392's right leg (43 muscles, d = 43 in the full [0, 1] box, or a
radius box r = 0.1 around J_act), one warm-start segment over the frames of
a window (default 0.80-1.00 s, 17 frames), 64 chains of 100 draws each per
frame (thin: the walk's default). For each burn-in B in a grid the study
runs three starts at every frame after the first:

  warm        each chain from its last draw in the frame before
              (`warm_start = { burn_in = B }`; the first frame is cold
              with the default burn-in)
  chebyshev   every chain from the frame's Chebyshev centre (burn_in = B)
  dispersed   the default cold start, over-dispersed around the centre

and reads `diagnostics.csv`: the largest split-R-hat over muscles and over
the frames after the first. The burn-in needed is the smallest B of the
grid from which on every larger B keeps that R-hat <= 1.01. The chains are
long enough that a stationary start stays below 1.01 (per-chain ESS of a
few hundred); an R-hat above it is the start's transient, which split-R-hat
sees once it moves the first half-chain's mean by about 0.3 sd.

Run from the repository root after `cargo build --release --bin musclespace`:

    python3 benches/warm_start/study.py [--walk coordinate-hit-and-run|billiard]
        [--radius 0.1] [--out results/warm_start/<name>.csv]
"""

import argparse
import csv
import os
import sys
import re
import subprocess
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
import shared_fixtures  # noqa: E402  (the one fixture lookup)
BUNDLE = shared_fixtures.shared_dir() / "fixtures" / "gait2392_walk" / "bundle"
# Burn-in grids in sweeps of d steps (coordinate) or trajectories per
# dimension... in units the walk counts: steps = unit * d (coordinate),
# trajectories = unit (billiard).
GRID = {
    "coordinate-hit-and-run": [0, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000],
    "billiard": [0, 1, 2, 5, 10, 20, 50, 100, 200, 500, 860],
}
# Chains and draws per chain: long enough that a stationary start gives a
# split-R-hat well below 1.01 (per-chain bulk ESS of a few hundred for the
# slowest muscle), so that what is left above it is the start's transient.
CHAINS = 16
DRAWS_PER_CHAIN = {"coordinate-hit-and-run": 5000, "billiard": 1000}
RHAT_MAX = 1.01


def config(walk, radius, start_s, end_s, mode, burn_in, chains=CHAINS, draws=None, rounding=True):
    draws = draws or DRAWS_PER_CHAIN[walk]
    lines = [
        "schema_version = 1",
        "[inputs]",
        f'bundle = "{BUNDLE}"',
        "[frames]",
        f"start_s = {start_s}",
        f"end_s = {end_s}",
        "[problem]",
        'muscles = ["*_r"]',
        'exclude = ["ercspn_r", "intobl_r", "extobl_r"]',
        "[actuators]",
        "muscle_bounds = [0.0, 1.0]",
        "[sampling]",
        f'walk = "{walk}"',
        f"samples_per_frame = {chains * draws}",
        f"chains_per_frame = {chains}",
        "seed = 2026",
    ]
    if not rounding:
        lines.append("rounding = false")
    if radius is not None:
        lines.append(f"radius = {radius}")
    if mode == "warm":
        lines.append(f"warm_start = {{ segment_frames = 1000, burn_in = {burn_in} }}")
    else:
        lines.append(f"burn_in = {burn_in}")
        lines.append(f'start = "{mode}"')
    lines += ["[output]", "store_samples = false", "plots = false"]
    return "\n".join(lines) + "\n"


def run(binary, text, tmp):
    cfg = Path(tmp) / "study.toml"
    cfg.write_text(text)
    out = Path(tmp) / "out"
    t0 = time.perf_counter()
    p = subprocess.run(
        [binary, "run", str(cfg), "--out", str(out), "--force"],
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"musclespace run failed:\n{p.stderr}")
    dims = {int(m.group(1)) for m in re.finditer(r"d=\s*(\d+)", p.stdout + p.stderr)}
    rows = list(csv.DictReader(open(out / "diagnostics.csv")))
    starts = out / "starts.csv"
    fallbacks = 0
    if starts.exists():
        fallbacks = sum(1 for r in csv.DictReader(open(starts)) if r["start"].startswith("cold-fallback"))
    return rows, dims, wall, fallbacks


def later_frames_rhat(rows):
    """(max, median over frames of the max over muscles) of split-R-hat at
    the frames after the first, their count, and the min bulk ESS there."""
    frames = sorted({int(r["frame"]) for r in rows if r["rhat"] not in ("", "NaN")})
    later = set(frames[1:])
    per = {}
    ess = float("inf")
    for r in rows:
        f = int(r["frame"])
        if f in later and r["rhat"] not in ("", "NaN"):
            per[f] = max(per.get(f, 1.0), float(r["rhat"]))
            ess = min(ess, float(r["ess_bulk"]))
    vals = sorted(per.values())
    return max(vals), vals[len(vals) // 2], len(vals), ess


def needed(points):
    """Smallest grid value from which on every R-hat is <= RHAT_MAX."""
    ok = None
    for b, rh in reversed(points):
        if rh > RHAT_MAX:
            break
        ok = b
    return ok


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--binary", default=str(ROOT / "target" / "release" / "musclespace"))
    ap.add_argument("--walk", default="coordinate-hit-and-run", choices=sorted(GRID))
    ap.add_argument("--radius", type=float, default=None)
    ap.add_argument("--start-s", type=float, default=0.80)
    ap.add_argument("--end-s", type=float, default=0.92)
    ap.add_argument("--chains", type=int, default=CHAINS)
    ap.add_argument("--draws-per-chain", type=int, default=None)
    ap.add_argument("--modes", default="warm,chebyshev,dispersed")
    ap.add_argument("--no-rounding", action="store_true", help="coordinate walk without rounding")
    ap.add_argument("--grid", default=None, help="comma-separated burn-ins in the walk's units")
    ap.add_argument("--out", default=None, help="CSV of every point")
    a = ap.parse_args()
    grid = [int(v) for v in a.grid.split(",")] if a.grid else GRID[a.walk]
    modes = a.modes.split(",")
    d = None
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for mode in modes:
            for unit in grid:
                if d is None:
                    _, dims, _, _ = run(a.binary, config(a.walk, a.radius, a.start_s, a.start_s + 0.02, "dispersed", 0), tmp)
                    d = max(dims)
                steps = unit * d if a.walk == "coordinate-hit-and-run" else unit
                rows, _, wall, fb = run(
                    a.binary,
                    config(a.walk, a.radius, a.start_s, a.end_s, mode, steps, a.chains, a.draws_per_chain, not a.no_rounding),
                    tmp,
                )
                mx, med, n, ess = later_frames_rhat(rows)
                results.append((mode, unit, steps, mx, med, n, ess, fb, wall))
                print(f"{mode:10s} burn-in {unit:5d} ({steps:6d} steps): max R-hat {mx:.4f}  median {med:.4f} over {n} frames  min ESS bulk {ess:.0f}  fallback chains {fb}  {wall:.1f} s", flush=True)
    unit = "sweeps" if a.walk == "coordinate-hit-and-run" else "trajectories"
    draws = a.draws_per_chain or DRAWS_PER_CHAIN[a.walk]
    rounding = "" if a.walk != "coordinate-hit-and-run" else (", rounding off" if a.no_rounding else ", rounding on")
    print(f"\nwalk {a.walk}{rounding}, radius {a.radius}, d = {d}, {a.chains} chains x {draws} draws, frames {a.start_s}-{a.end_s} s")
    need = {}
    for mode in modes:
        pts = [(r[1], r[3]) for r in results if r[0] == mode]
        need[mode] = needed(pts)
        print(f"burn-in needed for max split-R-hat <= {RHAT_MAX} at every later frame, {mode}: {need[mode]} {unit}")
    if "warm" in need and need["warm"] is not None:
        for mode in modes:
            if mode != "warm" and need[mode] is not None:
                ratio = need[mode] / need["warm"] if need["warm"] > 0 else float("inf")
                print(f"  {mode} / warm: {ratio:.1f}x")
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        with open(a.out, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["walk", "rounding", "radius", "d", "start", f"burn_in_{unit}", "burn_in_steps", "max_rhat_later_frames",
                        "median_rhat_later_frames", "later_frames", "min_ess_bulk_later_frames", "fallback_chains", "wall_s"])
            for r in results:
                w.writerow([a.walk, not a.no_rounding, a.radius if a.radius is not None else "", d, *r[:3], f"{r[3]:.5f}",
                            f"{r[4]:.5f}", r[5], f"{r[6]:.0f}", r[7], f"{r[8]:.2f}"])


if __name__ == "__main__":
    main()
