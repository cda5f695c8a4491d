#!/usr/bin/env python3
"""Checks a generated coupler case from its files alone (numpy, no OpenSim): the test the
Rust integration test repeats.

    python3 tools/coupler_case/check_case.py OUTDIR

* reads model.osim (couplers: dependent, independent, scale_factor, function XML) and
  evaluates f' with coupler_functions.py (the reference evaluator),
* reads ik.mot (degrees -> radians), id.sto and reference.json,
* projects: tau_ind = id_ind + scale * f'(q_ind) * id_dep for every coupler, the other
  independent coordinates unchanged,
* compares with reference.json tau_constrained (OpenSim forward dynamics),
* checks the constraint in the ID inputs (id_kinematics.sto: beta = s f, beta_dot = s f' q_dot,
  beta_ddot = s (f'' q_dot^2 + f' q_ddot)) and ik.mot against them,
* checks the numpy evaluator against OpenSim's values in functions.json.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import coupler_functions as CF  # noqa: E402


def read_sto(path: Path):
    lines = path.read_text().splitlines()
    end = next(i for i, ln in enumerate(lines) if ln.strip().lower() == "endheader")
    head = lines[:end]
    in_deg = any(ln.replace(" ", "").lower() == "indegrees=yes" for ln in head)
    labels = lines[end + 1].split("\t")
    data = np.array([[float(v) for v in ln.split()] for ln in lines[end + 2:] if ln.strip()])
    return labels, data, in_deg


def check(out) -> dict:
    out = Path(out)
    ref = json.loads((out / "reference.json").read_text())
    cpl = CF.model_couplers(out / "model.osim")
    ik_l, ik, ik_deg = read_sto(out / "ik.mot")
    id_l, idd, _ = read_sto(out / "id.sto")
    times = np.array(ref["times"])
    assert ik_deg, "ik.mot must say inDegrees=yes"
    assert np.allclose(ik[:, 0], times, atol=1e-12, rtol=0)
    assert np.allclose(idd[:, 0], times, atol=1e-12, rtol=0)

    def id_col(c):
        for suf in ("_moment", "_force"):
            if c + suf in id_l:
                return idd[:, id_l.index(c + suf)]
        raise KeyError(c)

    free = ref["coordinates"]
    tau_ref = np.array(ref["tau_constrained"])
    proj = np.column_stack([id_col(c) for c in free])
    for name, dep, ind, scale, f in cpl:
        (i,) = ind
        q = np.radians(ik[:, ik_l.index(i)])  # the knee is rotational
        d1 = np.array([f.deriv(float(v), 1) for v in q])
        proj[:, free.index(i)] += scale * d1 * id_col(dep)
    diff = np.abs(proj - tau_ref)
    res = {
        "max_abs_tau_constrained_minus_projection": float(diff.max()),
        "max_rel_tau_constrained_minus_projection": float(
            (diff / np.maximum(np.abs(tau_ref), 1e-300)).max()),
        "max_rel_to_frame_max": float((diff / np.abs(tau_ref).max(axis=1, keepdims=True)).max()),
        "worst": None,
    }
    k, j = np.unravel_index(int(diff.argmax()), diff.shape)
    res["worst"] = {"time": float(times[k]), "coordinate": free[j], "tau_constrained":
                    float(tau_ref[k, j]), "projection": float(proj[k, j])}
    # per coupled (independent) coordinate, the size of the projected term
    res["coupled"] = {}
    for name, dep, ind, scale, f in cpl:
        (i,) = ind
        jj = free.index(i)
        qv = np.radians(ik[:, ik_l.index(i)])
        d1v = np.array([f.deriv(float(v), 1) for v in qv])
        res["coupled"][i] = {
            "tau_constrained": tau_ref[:, jj].tolist(),
            "id_independent": id_col(i).tolist(),
            "id_dependent": id_col(dep).tolist(),
            "f_prime": d1v.tolist(),
            "max_abs_error_if_scale_ignored": float(np.abs(
                id_col(i) + d1v * id_col(dep) - tau_ref[:, jj]).max()),
            "max_abs_error_if_dependent_force_dropped": float(np.abs(
                id_col(i) - tau_ref[:, jj]).max()),
            "dependent": dep, "scale": scale, "function": type(f).__name__,
            "max_abs_diff": float(diff[:, jj].max()),
            "max_rel_diff": float((diff[:, jj] / np.abs(tau_ref[:, jj])).max()),
            "max_abs_id_dep": float(np.abs(id_col(dep)).max()),
            "max_abs_tau_constrained": float(np.abs(tau_ref[:, jj]).max()),
            "max_abs_error_if_linear_identity_assumed": float(np.abs(
                id_col(i) + id_col(dep) - tau_ref[:, jj]).max()),
        }
    # constraint in the ID inputs
    kl, kin, kdeg = read_sto(out / "id_kinematics.sto")
    assert not kdeg
    err_q = err_u = err_a = 0.0
    for name, dep, ind, scale, f in cpl:
        (i,) = ind
        qi, ui, ai = (kin[:, kl.index(i + sfx)] for sfx in ("", "_u", "_udot"))
        qd, ud, ad = (kin[:, kl.index(dep + sfx)] for sfx in ("", "_u", "_udot"))
        for k in range(len(times)):
            v, d1, d2 = f.value(qi[k]), f.deriv(qi[k], 1), f.deriv(qi[k], 2)
            err_q = max(err_q, abs(qd[k] - scale * v))
            err_u = max(err_u, abs(ud[k] - scale * d1 * ui[k]))
            err_a = max(err_a, abs(ad[k] - scale * (d2 * ui[k] ** 2 + d1 * ai[k])))
    res["id_inputs_constraint_error"] = {"q": err_q, "u": err_u, "udot": err_a}
    # ik.mot vs the ID input q
    worst_ik = 0.0
    for c in ik_l[1:]:
        v = ik[:, ik_l.index(c)]
        qk = kin[:, kl.index(c)]
        if not np.allclose(v, qk, rtol=0, atol=1e-12):  # rotational: degrees
            v = np.radians(v)
        worst_ik = max(worst_ik, float(np.abs(v - qk).max()))
    res["ik_mot_vs_id_inputs_max_abs"] = worst_ik
    # moment-arm files: one per muscle DoF, one row per frame
    ma = sorted((out / "moment_arms").glob("*_MuscleAnalysis_MomentArm_*.sto"))
    res["moment_arm_files"] = len(ma)
    for p in ma:
        labs, d, _ = read_sto(p)
        assert np.allclose(d[:, 0], times, atol=1e-12, rtol=0), p
    # the numpy evaluator against OpenSim (functions.json)
    fj = json.loads((out / "functions.json").read_text())
    fres = {}
    for fn in fj["functions"]:
        f = CF.parse_function_xml(fn["xml"])
        ev = ed = e2 = 0.0
        for p in fn["points"]:
            ev = max(ev, abs(f.value(p["x"]) - p["value"]) / max(1.0, abs(p["value"])))
            ed = max(ed, abs(f.deriv(p["x"], 1) - p["d1"]) / max(1.0, abs(p["d1"])))
            e2 = max(e2, abs(f.deriv(p["x"], 2) - p["d2"]) / max(1.0, abs(p["d2"])))
        fres[fn["key"]] = {"value": ev, "d1": ed, "d2": e2}
    res["functions_numpy_vs_opensim_max_rel"] = fres
    res["functions_numpy_vs_opensim_worst"] = max(max(v["value"], v["d1"])
                                                  for v in fres.values())
    res["functions_numpy_vs_opensim_worst_d2"] = max(v["d2"] for v in fres.values())
    return res


if __name__ == "__main__":
    r = check(sys.argv[1])
    print(json.dumps(r, indent=1))
    ok = r["max_rel_to_frame_max"] < 1e-6 and r["functions_numpy_vs_opensim_worst"] < 1e-9
    sys.exit(0 if ok else 1)
