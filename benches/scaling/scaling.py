"""Thread scaling and fixed cost of `musclespace run`.

For each case the same config runs with `--threads 1` and `--threads 2`
(`--reps` times each, alternating); the script reports the median wall
seconds, the engine's own min bulk ESS over the run's frames and muscles
(`diagnostics.csv`, identical for both thread counts by construction: the
script checks that the two `diagnostics.csv` files are equal byte for byte),
the min-ESS per wall-second and the speed-up of 2 threads over 1.

Cases:
- `one frame, 4 chains`: a synthetic 13x92 instance (benches/peers'
  distribution, full box), the default walk, `--draws` draws: the chains of
  the one frame are the only parallel work;
- `many small frames`: the built-in example (gait10dof18musc, 18 muscles,
  every frame of the cycle) at its defaults: frames and chains in parallel.
  The sum over frames of their min bulk ESS per wall-second is reported;
- for the example, the fixed cost: `solve` alone (inputs, static
  optimization, the muscles' LP ranges: serial set-up before sampling) and
  the same run with `output.plots = false`, as shares of the default run's
  wall time at 1 thread.

Run from the repository root after `cargo build --release --bin musclespace`,
with the peers bench's interpreter (it reuses its synthetic instances:
benches/peers/README.md sets it up):

    target/peersvenv/bin/python benches/scaling/scaling.py [--reps 3] [--draws 200000] [--out results/bench/scaling.md]
"""

import argparse
import csv
import datetime
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benches" / "peers"))
import peers  # noqa: E402  (the synthetic instances and bundle writer)


def timed(cmd):
    """Wall seconds of cmd; raises with its stderr if it fails (exit 4,
    not converged, still counts: the run wrote everything)."""
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode not in (0, 4):
        raise SystemExit(f"{' '.join(cmd)}: exit {p.returncode}\n{p.stderr}")
    return wall


def min_ess(diag):
    """(min bulk ESS over every frame and muscle, sum over frames of each
    frame's min) from diagnostics.csv."""
    per_frame = {}
    with open(diag) as f:
        for r in csv.DictReader(f):
            e = float(r["ess_bulk"])
            per_frame[r["frame"]] = min(per_frame.get(r["frame"], e), e)
    return min(per_frame.values()), sum(per_frame.values())


def run_case(args, name, conf, work):
    """Median wall per thread count over --reps alternating runs, and the
    ESS figures; checks the diagnostics are the same for both counts."""
    walls = {1: [], 2: []}
    work = work / conf.stem
    for rep in range(args.reps):
        for t in (1, 2):
            out = work / f"t{t}"
            walls[t].append(timed([str(args.binary), "--threads", str(t), "--progress", "none",
                                   "--force", "run", str(conf), "--out", str(out)]))
    d1 = (work / "t1" / "diagnostics.csv").read_bytes()
    d2 = (work / "t2" / "diagnostics.csv").read_bytes()
    if d1 != d2:
        raise SystemExit(f"{name}: diagnostics.csv differs between 1 and 2 threads")
    lo, total = min_ess(work / "t1" / "diagnostics.csv")
    med = {t: statistics.median(w) for t, w in walls.items()}
    return {"case": name, "wall_1": med[1], "wall_2": med[2], "min_ess": lo,
            "sum_frame_min_ess": total, "speedup": med[1] / med[2],
            "walls": {t: [round(w, 3) for w in v] for t, v in walls.items()}}


def synthetic(args, work):
    """13x92 full box, one frame, the default walk, --draws draws."""
    folder = work / "synthetic"
    inst = peers.instance(13, 92, False, 42 + 92)
    peers.write_bundle(folder / "bundle", inst)
    cfg = peers.synthetic_config(folder / "bundle", False)
    cfg = peers.engine_config(cfg, "auto", args.draws, 2026)
    cfg["output"] = {"store_samples": False}
    conf = folder / "config.toml"
    conf.write_text(peers.toml_dumps(cfg))
    return conf


def cpu(cmd):
    """CPU seconds (user + sys) of cmd, which must succeed (0 or 4)."""
    secs, p = peers.cpu_run(cmd)
    if p.returncode not in (0, 4):
        raise SystemExit(f"{' '.join(cmd)}: exit {p.returncode}\n{p.stderr}")
    return secs


def fixed_cost(args, work, example):
    """CPU seconds of solve, of the example run, and of the run without
    plots, at 1 thread, interleaved (--reps times): (median, min) of each.
    CPU, not wall: on a shared machine it is the steadier measure of work."""
    noplots = work / "example_noplots.toml"
    noplots.write_text(example.read_text() + "[output]\nplots = false\n")
    base = [str(args.binary), "--threads", "1", "--progress", "none", "--force"]
    walls = {"solve": [], "run": [], "noplots": []}
    for _ in range(args.reps):
        walls["solve"].append(cpu(base + ["solve", str(example), "--out", str(work / "s")]))
        walls["run"].append(cpu(base + ["run", str(example), "--out", str(work / "r")]))
        walls["noplots"].append(cpu(base + ["run", str(noplots), "--out", str(work / "n")]))
    with open(work / "r" / "diagnostics.csv") as f:
        frames = len({r["frame"] for r in csv.DictReader(f)})
    return {k: (statistics.median(v), min(v)) for k, v in walls.items()}, frames


def report(args, rows, fixed, started):
    walls, n_frames = fixed
    lines = ["# Thread scaling and fixed cost of `musclespace run`", "",
             f"- command: `{' '.join([Path(sys.argv[0]).name] + sys.argv[1:])}`",
             f"- date: {started:%Y-%m-%d %H:%M} (took {time.time() - started.timestamp():.0f} s); "
             f"load at end {os.getloadavg()[0]:.2f}; {os.cpu_count()} cores",
             f"- median of {args.reps} alternating runs per thread count; ESS = the engine's "
             "min bulk ESS (`diagnostics.csv`, identical on 1 and 2 threads: checked)", "",
             "| case | wall 1 thread (s) | wall 2 threads (s) | min ESS | min-ESS per wall-s, 1 | "
             "min-ESS per wall-s, 2 | speed-up |", "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        ess = r["sum_frame_min_ess"] if r["case"].startswith("many") else r["min_ess"]
        lines.append(f"| {r['case']} | {r['wall_1']:.3f} | {r['wall_2']:.3f} | {ess:.0f} | "
                     f"{ess / r['wall_1']:.4g} | {ess / r['wall_2']:.4g} | {r['speedup']:.2f}x |")
    (run, run_min), (solve, solve_min) = walls["run"], walls["solve"]
    (plain, plain_min) = walls["noplots"]
    parts = [("`solve` alone (inputs, static optimization, LP ranges)", solve, solve_min),
             ("plots (run minus run with `output.plots = false`)", run - plain, run_min - plain_min),
             ("sampling, diagnostics, tables (run without plots minus solve)", plain - solve,
              plain_min - solve_min)]
    lines += ["", "(many small frames: ESS is the sum over frames of each frame's min bulk ESS.)",
              "", f"## Fixed cost of the default example run ({n_frames} frames, 1 thread)", "",
              f"Interleaved, {args.reps} times each; median (min) CPU seconds (user + sys).", "",
              "| part | CPU (s) | per frame (ms) | share of the run |", "|---|---:|---:|---:|",
              f"| whole run (plots on) | {run:.3f} ({run_min:.3f}) | {1e3 * run / n_frames:.1f} | 100% |"]
    for name, med, lo in parts:
        lines.append(f"| {name} | {med:.3f} ({lo:.3f}) | {1e3 * med / n_frames:.1f} | "
                     f"{100 * med / run:.1f}% |")
    lines += ["", "Raw walls (s): " + "; ".join(f"{r['case']}: {r['walls']}" for r in rows)
              + f"; fixed cost: {walls}"]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--draws", type=int, default=200_000,
                   help="draws of the one-frame case over 4 chains (200000)")
    p.add_argument("--binary", type=Path, default=ROOT / "target" / "release" / "musclespace")
    p.add_argument("--out", type=Path, default=ROOT / "target" / "scaling" / "scaling.md")
    args = p.parse_args()
    if not args.binary.is_file():
        sys.exit(f"{args.binary} not found: cargo build --release --bin musclespace")
    started = datetime.datetime.now()
    work = Path(tempfile.mkdtemp(prefix="ms-scaling-"))
    try:
        example = work / "example.toml"
        example.write_text((ROOT / "configs" / "example.toml").read_text())
        rows = [run_case(args, "one frame, 4 chains (13x92 full, default walk)",
                         synthetic(args, work), work),
                run_case(args, "many small frames (built-in example, defaults)", example, work)]
        report(args, rows, fixed_cost(args, work, example), started)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
