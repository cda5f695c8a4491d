"""The knee band at beta = 100 against gamma, next to J_act, J_FK, J_Fmatch
and the reference forces: prints the README's table (markdown) from the
committed runs (python3 results/gait2392_two_term/band_table.py)."""
import csv
from pathlib import Path

HERE = Path(__file__).resolve().parent
RES = HERE.parent
BANDS = [(g, HERE / f"run_beta100_gamma{g}/reduced/joint_force_knee_r.csv")
         for g in ("0", "10", "30", "100")]


def rows(p):
    with open(p) as f:
        return list(csv.DictReader(f))


def series(path, col):
    return {round(float(r["time"]), 6): float(r[col]) for r in rows(path)}


contact = rows(HERE / "run_beta100_gamma30/contact_forces.csv")
bw = float(contact[0]["magnitude_n"]) / float(contact[0]["magnitude_bw"])
sol = {s: {round(float(r["time"]), 6): float(r["magnitude_n"]) / bw
           for r in contact if r["solution"] == s and r["joint"] == "knee_r"}
       for s in ("j_act", "j_f_knee_r", "j_fmatch")}
refs = {"constructed": series(RES / "gait2392_sampling/constructed_knee_force.csv", "force"),
        "simulated (100, 30)": series(
            HERE / "simulated/simulated_knee_r_gait2392_right_leg_tilt_beta100_gamma30_seed2027.csv",
            "force")}
refs = {k: {t: v / bw for t, v in s.items()} for k, s in refs.items()}
head = ("| gamma | mean q05 / median / q95 (BW) | peak median (BW) | band below J_act "
        "| J_act in band | J_FK in band | J_Fmatch in band | constructed in band "
        "| simulated (100, 30) in band |")
print(head)
print("|---:|---|---:|---:|---:|---:|---:|---:|---:|")
for g, path in BANDS:
    band = rows(path)
    n = len(band)
    q = [(round(float(r["time"]), 6), float(r["q05_bw"]), float(r["q50_bw"]), float(r["q95_bw"]))
         for r in band]
    inside = lambda s: sum(lo <= s[t] <= hi for t, lo, _, hi in q if t in s)
    below = sum(hi < sol["j_act"][t] for t, _, _, hi in q)
    m = [sum(v[k] for v in q) / n for k in (1, 2, 3)]
    print(f"| {g} | {m[0]:.2f} / {m[1]:.2f} / {m[2]:.2f} | {max(v[2] for v in q):.2f} "
          f"| {below}/{n} | {inside(sol['j_act'])}/{n} | {inside(sol['j_f_knee_r'])}/{n} "
          f"| {inside(sol['j_fmatch'])}/{n} | {inside(refs['constructed'])}/{n} "
          f"| {inside(refs['simulated (100, 30)'])}/{n} |")
mean = lambda s: sum(s.values()) / len(s)
print()
print("| force | mean over frames (BW) | peak (BW) |")
print("|---|---:|---:|")
for name, s in [("J_act", sol["j_act"]), ("J_FK (minimal knee load)", sol["j_f_knee_r"]),
                ("J_Fmatch (matching the constructed force)", sol["j_fmatch"]),
                ("constructed reference", refs["constructed"]),
                ("simulated reference at (100, 30)", refs["simulated (100, 30)"])]:
    print(f"| {name} | {mean(s):.2f} | {max(s.values()):.2f} |")
