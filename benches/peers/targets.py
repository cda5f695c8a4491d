"""The second performance round's targets from a peers.py CSV, as a
markdown table on stdout: the default walk (`auto`) and the coordinate walk
against hopsy CHRR (unrounded, its sampling CPU; volesti, the fastest C++
sampler we know, is not installable here, so these proxy its walks), with
both ESS estimators; and the tilted walks against hopsy's Gaussian samplers.

    target/peersvenv/bin/python benches/peers/targets.py results/bench/2026-12-24/peers_1e5.csv
"""
import csv
import sys

rows = list(csv.DictReader(open(sys.argv[1])))
cell = {(r["instance"], r["sampler"]): r for r in rows}
insts = list(dict.fromkeys(r["instance"] for r in rows))
def v(i, s, k):
    r = cell.get((i, s))
    try:
        return float(r[k])
    except (TypeError, ValueError, KeyError):
        return float("nan")
T = {"43": (12, 1.5), "92": (24, 2.5)}
print("| instance (d) | auto / hopsy CHRR: bulk (Geyer) | target | coordinate HR / hopsy CHRR: bulk (Geyer) | target | auto / hopsy CHRR rounded (set-up counted) |")
print("|---|---:|---:|---:|---:|---:|")
for i in insts:
    # Targets are set for the synthetic instances (n×m in the label).
    m = next((k for k in T if f"×{k} " in i), None)
    d = next((r["d"] for r in rows if r["instance"] == i and r.get("d")), "")
    a = lambda s, k: v(i, s, k)
    auto_b = a("engine auto", "min_ess_per_cpu_s") / a("hopsy chrr", "min_ess_per_cpu_s")
    auto_g = a("engine auto", "min_ess_geyer_per_cpu_s") / a("hopsy chrr", "min_ess_geyer_per_cpu_s")
    co_b = a("engine coordinate-hit-and-run", "min_ess_per_cpu_s") / a("hopsy chrr", "min_ess_per_cpu_s")
    co_g = a("engine coordinate-hit-and-run", "min_ess_geyer_per_cpu_s") / a("hopsy chrr", "min_ess_geyer_per_cpu_s")
    rnd = a("engine auto", "min_ess_per_cpu_s") / a("hopsy chrr rounded", "min_ess_per_total_cpu_s")
    t = [f"{x}x" for x in T[m]] if m else ["-", "-"]
    print(f"| {i} ({d}) | {auto_b:.1f}x ({auto_g:.1f}x) | {t[0]} | {co_b:.2f}x ({co_g:.2f}x) "
          f"| {t[1]} | {rnd:.1f}x |")
print()
print("| instance | beta | engine exact-hmc | hopsy truncated-gaussian | ratio | engine coordinate HR tilted | hopsy gaussian-chrr | ratio |")
print("|---|---:|---:|---:|---:|---:|---:|---:|")
for i in insts:
    for b in ("10", "100"):
        e = v(i, f"engine exact-hmc tilt {b}", "min_ess_per_cpu_s")
        h = v(i, f"hopsy truncated-gaussian tilt {b}", "min_ess_per_cpu_s")
        c = v(i, f"engine coordinate-hit-and-run tilt {b}", "min_ess_per_cpu_s")
        g = v(i, f"hopsy gaussian-chrr tilt {b}", "min_ess_per_cpu_s")
        if h != h and g != g:  # no hopsy row (real frames)
            continue
        print(f"| {i} | {b} | {e:.4g} | {h:.4g} | {e / h:.2f}x | {c:.4g} | {g:.4g} | {c / g:.2f}x |")
