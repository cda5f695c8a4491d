#!/usr/bin/env python3
"""Writes a constructed (NOT measured) knee contact-force trajectory for the
reduction demo: the shared fixtures have no instrumented-implant data.

It takes J_act's right-knee force from a `musclespace solve` joint-load run
and returns 0.85 * F_act + 150 N: a smooth curve near, but not on, the J_act
trajectory, so Met_close, J_met and RMSE/R^2 have something to find.

    python3 tools/make_constructed_knee_force.py results/joint_load/right/contact_forces.csv \
        results/gait2392_sampling/constructed_knee_force.csv
"""
import csv
import sys

src, dst = sys.argv[1], sys.argv[2]
rows = [r for r in csv.DictReader(open(src)) if r["solution"] == "j_act" and r["joint"] == "knee_r"]
with open(dst, "w") as f:
    f.write("time,force\n")
    for r in rows:
        f.write(f"{float(r['time'])!r},{0.85 * float(r['magnitude_n']) + 150.0!r}\n")
