"""Coordinate hit-and-run's rounding rule (`sampling.rounding`,
`samplers::ROUND_MIN_SPREAD`) against both fixed choices.

Each frame runs three times with the coordinate walk at its defaults, 4
chains, `--draws` draws: never rotated (`rounding = false`), always rotated
(`rounding = true` on `--always-binary`, a build from before the rule:
`735313b`, whose draws are otherwise the same), and with the rule
(`rounding = true`). The rule's frame line says how many chains rotated and
the held-out spreads they read. The report lists per frame the min bulk
ESS per draw of the three and the rule's share of the better fixed choice.

Frames: the training set (the 11 frames the threshold was chosen on:
synthetic 5x43, 13x92, 30x300 from benches/peers, full box and radius
0.1; the middle frames of gait10dof18musc, gait2392 and Rajagopal's right
leg, full box and radius 0.1) and the held-out set (other seeds and sizes:
5x43 seed 7, 13x92 seed 8, 8x60 seed 9, 20x150 seeds 10 and 11; the real
frames at 10, 30, 70 and 90 % of each cycle).

Run from the repository root after `cargo build --release --bin musclespace`,
with the peers bench's interpreter (benches/peers/README.md):

    target/peersvenv/bin/python benches/rounding/rounding_rule.py --always-binary B [--draws 20000] [--set held-out|training|both] [--out F]
"""

import argparse
import csv
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benches" / "peers"))
import peers  # noqa: E402

NOTE = re.compile(r"rounded (\d+)/(\d+) \(held-out spread ([\d.]+)-([\d.]+)\)")


def cases(which, work, fixtures):
    """(set, label, base config) of every frame of `which`."""
    out = []
    synth = {"training": [(5, 43, 42 + 43), (13, 92, 42 + 92), (30, 300, 42 + 300)],
             "held-out": [(5, 43, 7), (13, 92, 8), (8, 60, 9), (20, 150, 10), (20, 150, 11)]}
    fracs = {"training": [0.5], "held-out": [0.1, 0.3, 0.7, 0.9]}
    for part in (["training", "held-out"] if which == "both" else [which]):
        for n, m, seed in synth[part]:
            for radius in (False, True):
                folder = work / f"syn{n}x{m}s{seed}{'r' if radius else 'f'}"
                peers.write_bundle(folder / "bundle", peers.instance(n, m, radius, seed))
                out.append((part, f"{n}x{m} seed {seed} {'radius' if radius else 'full'}",
                            peers.synthetic_config(folder / "bundle", radius)))
        for label, conf, fix, _joint in peers.REAL:
            base, _t = peers.real_config(conf, fixtures, fix)
            times = np.load(Path(base["inputs"]["bundle"]) / "times.npy")
            for frac in fracs[part]:
                t = float(times[int(round(frac * (len(times) - 1)))])
                for radius in (False, True):
                    c = json.loads(json.dumps(base))
                    c["frames"] = {"start_s": t, "end_s": t}
                    s = c.setdefault("sampling", {})
                    s.pop("radius", None)
                    if radius:
                        s["radius"] = 0.1
                    out.append((part, f"{label.split()[0]} t={t:.3f} {'radius' if radius else 'full'}", c))
    return out


def run(args, binary, base, rounding, folder):
    """(min bulk ESS per draw, frame-line rounding note match or None)."""
    cfg = peers.engine_config(base, "coordinate-hit-and-run", args.draws, args.seed)
    cfg["sampling"]["rounding"] = rounding
    cfg["output"] = {"store_samples": False, "plots": False}
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "c.toml").write_text(peers.toml_dumps(cfg))
    # Frame lines (progress "log") carry the rule's note.
    p = subprocess.run([str(binary), "--threads", "1", "--progress", "log", "--force", "run",
                        str(folder / "c.toml"), "--out", str(folder / "o")],
                       capture_output=True, text=True)
    if p.returncode not in (0, 4):
        raise SystemExit(f"{folder}: exit {p.returncode}\n{p.stderr[-2000:]}")
    rows = [r for r in csv.DictReader(open(folder / "o" / "diagnostics.csv"))
            if r["status"] in ("sampled", "not_converged")]
    return min(float(r["ess_bulk"]) for r in rows) / args.draws, NOTE.search(p.stdout + p.stderr)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--set", default="held-out", choices=["held-out", "training", "both"])
    ap.add_argument("--binary", type=Path, default=ROOT / "target" / "release" / "musclespace")
    ap.add_argument("--always-binary", type=Path, required=True,
                    help="a build from before the rule (it rotates every chain)")
    ap.add_argument("--fixtures", type=Path, default=peers.shared_fixtures.shared_dir() / "fixtures")
    ap.add_argument("--out", type=Path, default=ROOT / "target" / "rounding" / "rounding_rule.md")
    args = ap.parse_args()
    started = time.time()
    work = Path(tempfile.mkdtemp(prefix="ms-rounding-"))
    lines = ["| set | frame | held-out spread (chains) | never | always | rule | rule rotated | "
             "rule / better fixed |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    shares, right = [], 0
    for part, label, base in cases(args.set, work, args.fixtures):
        tag = re.sub(r"[^A-Za-z0-9]+", "_", label)
        never, _ = run(args, args.binary, base, False, work / tag / "never")
        always, _ = run(args, args.always_binary, base, True, work / tag / "always")
        rule, note = run(args, args.binary, base, True, work / tag / "rule")
        k, n, lo, hi = note.groups() if note else ("?", "?", "nan", "nan")
        share = rule / max(never, always)
        shares.append(share)
        right += share >= 0.97
        lines.append(f"| {part} | {label} | {lo}-{hi} | {never:.4f} | {always:.4f} | {rule:.4f} | "
                     f"{k}/{n} | {share:.2f} |")
        print(lines[-1], flush=True)
    head = ["# Coordinate hit-and-run: the rounding rule against never and always rotating", "",
            f"- command: `{' '.join([Path(sys.argv[0]).name] + sys.argv[1:])}`",
            f"- {time.strftime('%Y-%m-%d %H:%M')}, took {time.time() - started:.0f} s; "
            f"{args.draws} draws over 4 chains per run, seed {args.seed}", "",
            "Min bulk ESS per draw of each choice; the last column is the rule's over "
            "the better of never and always rotating.", "",
            f"The rule is within 3 % of the better fixed choice on {right} of {len(shares)} "
            f"frames; its share: min {min(shares):.2f}, median {float(np.median(shares)):.2f}.", ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(head + lines) + "\n")
    print("\n".join(head))


if __name__ == "__main__":
    main()
