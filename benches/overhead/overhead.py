"""Fixed per-run cost of `musclespace run` over `musclespace solve`.

One frame of gait2392's right leg (t = 1.2358 s, r = 0.1, 43 muscles,
d = 38), 300 draws over 4 chains, coordinate hit-and-run, burn-in 1 sweep,
no stored samples, --threads 1 (or --threads N): about 12 000 steps, a few
ms of sampling.
Each command runs `--reps` times; the script prints the minimum and median
wall and CPU (user + sys of the child) seconds of `solve`, of `run` with the
plots, of `run` with `output.plots = false` and of `shard run` of a campaign
of that one run in one shard (what a Slurm array task does; shards never
plot), and the differences to solve.

Run from the repository root after `cargo build --release --bin musclespace`:

    python3 benches/overhead/overhead.py [--reps 20] [--threads 1] [--binary target/release/musclespace]
"""

import argparse
import os
import sys
import resource
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
import shared_fixtures  # noqa: E402  (the one fixture lookup)
CONFIG = """schema_version = 1
[inputs]
bundle = "{bundle}"
[frames]
start_s = 1.2358
end_s = 1.2358
[problem]
muscles = ["*_r"]
exclude = ["ercspn_r", "intobl_r", "extobl_r"]
[actuators]
muscle_bounds = [0.0, 1.0]
[sampling]
walk = "coordinate-hit-and-run"
samples_per_frame = 300
chains_per_frame = 4
burn_in = 1
seed = 2026
radius = 0.1
[reduce]
joints = ["hip_r", "knee_r", "ankle_r"]
[output]
store_samples = false
plots = {plots}
"""


CAMPAIGN = """schema_version = 1
name = "overhead"
[[inputs]]
name = "gait2392"
bundle = "{bundle}"
[inputs.run.problem]
muscles = ["*_r"]
exclude = ["ercspn_r", "intobl_r", "extobl_r"]
[grid]
walk = ["coordinate-hit-and-run"]
radius = [0.1]
seed = [2026]
[shards]
frames = 1
chains = 4
[run.frames]
start_s = 1.2358
end_s = 1.2358
[run.actuators]
muscle_bounds = [0.0, 1.0]
[run.sampling]
samples_per_frame = 300
chains_per_frame = 4
burn_in = 1
[run.reduce]
joints = ["hip_r", "knee_r", "ankle_r"]
[run.output]
store_samples = false
"""


def timed(cmd):
    """Wall and child CPU seconds of one command (which must succeed)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, cmd))} failed ({p.returncode}): {p.stderr.strip()}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--binary", type=Path, default=ROOT / "target/release/musclespace")
    ap.add_argument("--fixtures", type=Path, default=shared_fixtures.shared_dir() / "fixtures")
    args = ap.parse_args()
    bundle = args.fixtures / "gait2392_walk/bundle"
    if not bundle.is_dir():
        # A fresh clone without the fixtures skips; CI must have them.
        if os.environ.get("CI") == "true":
            raise SystemExit(f"CI=true but {bundle} is missing (the shared fixtures)")
        print(f"SKIP overhead bench: {bundle} is missing (the shared fixtures)")
        return
    work = Path(tempfile.mkdtemp(prefix="ms-overhead-"))
    try:
        cases = {}
        for plots in ("true", "false"):
            f = work / f"plots_{plots}.toml"
            f.write_text(CONFIG.format(bundle=bundle, plots=plots))
            cases[plots] = f
        campaign = work / "campaign.toml"
        campaign.write_text(CAMPAIGN.format(bundle=bundle))
        planned = work / "campaign"
        timed([args.binary, "--progress", "none", "campaign", "plan", campaign, "--out", planned,
               "--no-calibrate"])
        threads = ["--threads", str(args.threads), "--progress", "none"]
        out = work / "out"
        runs = {
            "solve": (threads + ["solve", cases["true"], "--out", out], out),
            "run (plots)": (threads + ["run", cases["true"], "--out", out], out),
            "run (plots = false)": (threads + ["run", cases["false"], "--out", out], out),
            # The shard's folder goes, so that every repeat samples.
            "shard run": (threads + ["shard", "run", planned, "--index", "0"], planned / "shards"),
        }
        res = {k: [] for k in runs}
        for _ in range(args.reps):
            for name, (cmd, clean) in runs.items():
                shutil.rmtree(clean, ignore_errors=True)
                res[name].append(timed([args.binary] + cmd))
        print(f"{args.reps} repeats, --threads {args.threads}, load {os.getloadavg()[0]:.2f}; "
              "seconds (min / median)")
        print(f"{'command':24} {'wall':>17} {'CPU':>17}")
        stat = {}
        for name, v in res.items():
            w, c = [x[0] for x in v], [x[1] for x in v]
            stat[name] = (min(w), statistics.median(w), min(c), statistics.median(c))
            print(f"{name:24} {min(w):8.4f} {statistics.median(w):8.4f} "
                  f"{min(c):8.4f} {statistics.median(c):8.4f}")
        s = stat["solve"]
        for name in ("run (plots)", "run (plots = false)", "shard run"):
            r = stat[name]
            print(f"{name} - solve: wall {1e3 * (r[0] - s[0]):.1f} / {1e3 * (r[1] - s[1]):.1f} ms, "
                  f"CPU {1e3 * (r[2] - s[2]):.1f} / {1e3 * (r[3] - s[3]):.1f} ms")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
