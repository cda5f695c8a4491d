"""Re-times the engine runs of a `peers.py` work folder with several builds,
interleaved, to compare builds whose CPU differs by less than one run's
noise (identical runs vary by 20-30 % on a shared 2-core machine).

    python benches/peers/retime.py --work target/peers/tau2 --walk auto --reps 5 \
        2=/tmp/ms-tau2 3=/tmp/ms-tau3 4=/tmp/ms-tau4

Each repeat runs every config of the walk once with every build, in turn,
with `--threads 1` as `peers.py` does, and records user + system CPU of the
run. Prints the minimum and the median per config and build. The ESS
comes from `peers.py` itself: the draws depend only on the config and the
build, not on the repeat.
"""
import argparse
import resource
import shutil
import statistics
import subprocess
import tempfile
from collections import defaultdict
from pathlib import Path


def cpu_of(cmd):
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(cmd, check=True, capture_output=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--work", type=Path, required=True, help="a peers.py --work folder")
    p.add_argument("--walk", default="auto")
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("builds", nargs="+", help="label=path of a musclespace binary")
    args = p.parse_args()
    builds = [b.split("=", 1) for b in args.builds]
    if any(len(b) != 2 or not Path(b[1]).is_file() for b in builds):
        p.error("every build is label=path to an existing binary")
    configs = sorted(args.work.glob(f"*/*/{args.walk}/config.toml"))
    if not configs:
        p.error(f"no {args.walk}/config.toml under {args.work}")
    cpu = defaultdict(list)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        for _ in range(args.reps):
            for conf in configs:
                for label, binary in builds:
                    shutil.rmtree(out, ignore_errors=True)
                    cpu[conf, label].append(cpu_of([binary, "--threads", "1", "--progress", "none",
                                                    "--force", "run", str(conf), "--out", str(out)]))
    print("| config | " + " | ".join(f"{label}: min (median) CPU s" for label, _ in builds) + " |")
    print("|---|" + "---:|" * len(builds))
    for conf in configs:
        cells = [f"{min(cpu[conf, label]):.3f} ({statistics.median(cpu[conf, label]):.3f})"
                 for label, _ in builds]
        print(f"| {conf.parent.parent.name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
