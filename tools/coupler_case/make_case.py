#!/usr/bin/env python3
"""Builds a test case with NONLINEAR CoordinateCouplerConstraints, with OpenSim 4.6 as the
reference. See README.md in this folder.

    python3 tools/coupler_case/make_case.py \\
        --fixture ../shared/fixtures/rajagopal2016_gait2392motion --out OUTDIR [--frames K]

Model: the fixture's opensim/so_model.osim with both patella couplers
(patellofemoral_knee_angle_{r,l}_con) turned into a SimmSpline
beta = scale * f(knee), f(x) ~ x + 0.15 sin(2x), scale 1 (right) and 0.9 (left).
Kinematics: the fixture's frames (bundle q, qdot, qddot of the independent coordinates),
with beta, beta_dot, beta_ddot rebuilt from the spline (chain rule, OpenSim's own calcValue
and calcDerivative), so the q/u/udot fed to inverse dynamics satisfy the constraint at
position, velocity and acceleration level.

Writes OUTDIR/model.osim, ik.mot, id.sto, moment_arms/case_MuscleAnalysis_MomentArm_<c>.sto,
reference.json, functions.json, check.json (the numpy check of check_case.py).
Nothing from the fixture is copied into the repository; the fixture is read at run time.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

# The nonlinear coupler: beta = scale * f(knee), f a SimmSpline through these knots. OpenSim
# prints SimmSpline <x>/<y> with 6 significant digits, so the knots are chosen with at most 6
# significant digits and y is rounded to 6 as well: the spline in memory, in model.osim and in
# any reader of model.osim is then the same function.
KNOTS = [-0.2, 0.0, 0.2, 0.45, 0.7, 1.0, 1.3, 1.6, 1.9, 2.2]  # rad; knee range is 0..2.0944


def coupler_f(x: float) -> float:
    return float("%.6g" % (x + 0.15 * math.sin(2.0 * x)))


COUPLERS = {  # constraint name -> scale_factor
    "patellofemoral_knee_angle_r_con": 1.0,
    "patellofemoral_knee_angle_l_con": 0.9,
}
CASE_NAME = "case"
FD_STEP = 100.0  # N*m (N) per unit column of the udot(T) Jacobian; the map is affine


def log(msg):
    print(msg, file=sys.stderr, flush=True)


def import_opensim():
    import opensim as osim

    osim.Logger.removeFileSink()
    osim.Logger.setLevelString("error")
    return osim


def fmt(v: float) -> str:
    """Round-trip exact decimal (17 significant digits at most)."""
    if v == 0.0:
        return "0"
    return repr(float(v))


# ---------------------------------------------------------------------------------------
# Model
# ---------------------------------------------------------------------------------------

def write_case_model(osim, src: Path, dst: Path):
    model = osim.Model(str(src))
    cons = model.getConstraintSet()
    keep = []
    for name, scale in COUPLERS.items():
        c = osim.CoordinateCouplerConstraint.safeDownCast(cons.get(name))
        if c is None:
            raise SystemExit(f"{src}: no CoordinateCouplerConstraint {name}")
        sp = osim.SimmSpline()
        for x in KNOTS:
            sp.addPoint(float(x), coupler_f(x))
        c.setFunction(sp)
        osim.PropertyHelper.setValueDouble(float(scale), c.updPropertyByName("scale_factor"))
        keep.append(sp)
    model.printToXML(str(dst))


def coordinate_info(osim, model, state):
    cs = model.getCoordinateSet()
    coords = [cs.get(j) for j in range(cs.getSize())]
    names = [c.getName() for c in coords]
    motion = {1: "rotational", 2: "translational", 3: "coupled"}
    mtype = [motion[int(c.getMotionType())] for c in coords]
    locked = [bool(c.get_locked()) for c in coords]
    # mobility (u) index of each coordinate, by probing
    uidx = []
    for c in coords:
        state.updU().setToZero()
        c.setSpeedValue(state, 1.0)
        u = state.getU()
        hits = [k for k in range(state.getNU()) if u.get(k) != 0.0]
        assert len(hits) == 1, c.getName()
        uidx.append(hits[0])
    state.updU().setToZero()
    return coords, names, mtype, locked, uidx


def couplers_of(osim, model):
    out = []
    cons = model.getConstraintSet()
    for name in COUPLERS:
        c = osim.CoordinateCouplerConstraint.safeDownCast(cons.get(name))
        ind = c.getIndependentCoordinateNames()
        assert ind.getSize() == 1
        out.append({
            "name": name,
            "dependent": c.getDependentCoordinateName(),
            "independent": ind.get(0),
            "scale": osim.PropertyHelper.getValueDouble(c.getPropertyByName("scale_factor")),
            "function": c.getFunction(),
            "function_type": c.getFunction().getConcreteClassName(),
        })
    return out


def fun_eval(osim, f, x):
    v = osim.Vector(1, float(x))
    d1 = osim.StdVectorInt()
    d1.append(0)
    d2 = osim.StdVectorInt()
    d2.append(0)
    d2.append(0)
    return f.calcValue(v), f.calcDerivative(d1, v), f.calcDerivative(d2, v)


# ---------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------

def write_table(path: Path, title: str, labels, times, data, in_degrees: bool, extra=""):
    with open(path, "w") as f:
        f.write(f"{title}\nversion=1\nnRows={len(times)}\nnColumns={len(labels) + 1}\n"
                f"inDegrees={'yes' if in_degrees else 'no'}\n")
        if extra:
            f.write("\n" + extra + "\n")
        f.write("endheader\n")
        f.write("\t".join(["time"] + list(labels)) + "\n")
        for t, row in zip(times, data):
            f.write("\t".join([fmt(t)] + [fmt(v) for v in row]) + "\n")


MA_HEADER = (
    "This analysis gathers basic information about muscles during a simulation (e.g., forces, "
    "tendon lengths, moment arms, etc).\nUnits are S.I. units (second, meters, Newtons, ...)\n"
    "If the header above contains a line with 'inDegrees', this indicates whether rotational "
    "values are in degrees (yes) or radians (no).\n")
IK_HEADER = (
    "Units are S.I. units (second, meters, Newtons, ...)\n"
    "If the header above contains a line with 'inDegrees', this indicates whether rotational "
    "values are in degrees (yes) or radians (no).\n")


# ---------------------------------------------------------------------------------------
# functions.json
# ---------------------------------------------------------------------------------------

def small_model_template(osim, path: Path, fn=None):
    """A two-pendulum model holding one CoordinateCouplerConstraint qb = scale * f(qa)."""
    m = osim.Model()
    m.setName("coupler_function_probe")
    for nm in ("a", "b"):
        b = osim.Body(nm, 1.0, osim.Vec3(0), osim.Inertia(1, 1, 1))
        j = osim.PinJoint("j" + nm, m.getGround(), osim.Vec3(0), osim.Vec3(0), b,
                          osim.Vec3(0), osim.Vec3(0))
        j.updCoordinate().setName("q" + nm)
        m.addBody(b)
        m.addJoint(j)
    c = osim.CoordinateCouplerConstraint()
    c.setName("probe_con")
    a = osim.ArrayStr()
    a.append("qa")
    c.setIndependentCoordinateNames(a)
    c.setDependentCoordinateName("qb")
    c.setFunction(osim.LinearFunction(1.0, 0.0) if fn is None else fn)
    m.addConstraint(c)
    m.finalizeConnections()
    m.printToXML(str(path))
    return path.read_text()


def function_cases():
    """(key, description, input XML, scale). Input XML is what a user might write; the
    recorded 'xml' is what OpenSim 4.6 prints for it inside <coupled_coordinates_function>."""
    kx = [math.radians(d) for d in (-10, 5, 20, 35, 50, 70, 90, 105, 120, 130)]
    ky = [x + 0.15 * math.sin(2 * x) for x in kx]
    j = lambda v: " ".join(repr(float(t)) for t in v)  # noqa: E731
    gx = [-0.2, 0.0, 0.2, 0.45, 0.7, 1.0, 1.3, 1.6, 1.9, 2.2]
    gy = [x + 0.15 * math.sin(2 * x) for x in gx]
    simm = f"<SimmSpline name=\"f\"><x>{j(kx)}</x><y>{j(ky)}</y></SimmSpline>"
    cases = [
        ("LinearFunction", "slope 0.7, intercept 1/3 (printed with 6 digits)",
         f"<LinearFunction><coefficients>0.7 {1 / 3!r}</coefficients></LinearFunction>", 1.0),
        ("Constant", "0.35", "<Constant><value>0.35</value></Constant>", 1.0),
        ("SimmSpline", "10 knots -10..130 deg (rad, full precision in, 6 digits out), "
         "y = x + 0.15 sin 2x", simm, 1.0),
        ("SimmSpline_scale0.9", "the same SimmSpline with scale_factor 0.9 (checks the "
         "constraint convention qb = scale*f(qa))", simm, 0.9),
        ("SimmSpline_n2", "2 knots (straight line)",
         "<SimmSpline><x>0 1.5</x><y>0.1 1.2</y></SimmSpline>", 1.0),
        ("SimmSpline_n3", "3 knots (special end conditions)",
         "<SimmSpline><x>0 0.8 2</x><y>0 0.9 1.7</y></SimmSpline>", 1.0),
        ("NaturalCubicSpline", "input <NaturalCubicSpline>: OpenSim 4.6 reads and prints it "
         "as <SimmSpline> (renamed type)",
         f"<NaturalCubicSpline name=\"f\"><x>{j(kx)}</x><y>{j(ky)}</y></NaturalCubicSpline>",
         1.0),
    ]
    for deg in (1, 3, 5, 7):
        cases.append((f"GCVSpline_degree{deg}", f"half_order {(deg + 1) // 2}, 10 knots, "
                      "error_variance 0 (interpolating)",
                      f"<GCVSpline name=\"f\"><half_order>{(deg + 1) // 2}</half_order>"
                      f"<error_variance>0</error_variance><x>{j(gx)}</x><y>{j(gy)}</y>"
                      "</GCVSpline>", 1.0))
    def gcv_api(osim):  # GCVSpline as OpenSim builds it (GCVSplineSet of a Storage)
        st = osim.Storage()
        lab = osim.ArrayStr()
        lab.append("time")
        lab.append("f")
        st.setColumnLabels(lab)
        for x, y in zip(gx, gy):
            st.append(float(x), osim.Vector(1, float(y)))
        gs = osim.GCVSplineSet(5, st)
        return gs.get(0), gs, st

    cases.append(("GCVSpline_degree5_from_GCVSplineSet", "degree 5 built by OpenSim "
                  "(GCVSplineSet(5, Storage)) and set with the API: the printed XML then also "
                  "holds <weights> and <coefficients>, which OpenSim ignores on read",
                  gcv_api, 1.0))
    cases += [
        ("PiecewiseLinearFunction", "6 points",
         "<PiecewiseLinearFunction><x>-0.1 0.3 0.6 1.0 1.5 2.1</x>"
         "<y>-0.12 0.35 0.7 1.12 1.5 1.95</y></PiecewiseLinearFunction>", 1.0),
        ("PolynomialFunction", "coefficients 0.05 -0.1 1.1 0.02 (highest order first): "
         "0.05x^3 - 0.1x^2 + 1.1x + 0.02",
         f"<PolynomialFunction><coefficients>0.05 -0.1 1.1 0.02 </coefficients>"
         "</PolynomialFunction>", 1.0),
        ("MultiplierFunction_SimmSpline", "0.8 * the SimmSpline above",
         f"<MultiplierFunction><function>{simm}</function><scale>0.8</scale>"
         "</MultiplierFunction>", 1.0),
        ("MultiplierFunction_LinearFunction", "1.5 * (2x + 1)",
         "<MultiplierFunction><function><LinearFunction><coefficients>2 1</coefficients>"
         "</LinearFunction></function><scale>1.5</scale></MultiplierFunction>", 1.0),
    ]
    return cases


def probe_points(knots):
    if knots:
        k = sorted(knots)
        pts = list(k)
        pts += [0.5 * (a + b) for a, b in zip(k[:-1], k[1:])]
        pts += [k[0] + 0.3 * (k[1] - k[0]), k[-1] - 0.3 * (k[-1] - k[-2])]
        pts += [k[0] - 0.1, k[0] - 1e-3, k[-1] + 1e-3, k[-1] + 0.1]
    else:
        pts = list(np.linspace(-0.5, 2.5, 25))
    return sorted(set(float(p) for p in pts))


def extract_function_xml(text: str) -> str:
    a = text.index("<coupled_coordinates_function>") + len("<coupled_coordinates_function>")
    b = text.index("</coupled_coordinates_function>")
    return text[a:b].strip("\n").rstrip()


def dedent_xml(s: str) -> str:
    lines = s.split("\n")
    ind = min(len(ln) - len(ln.lstrip("\t")) for ln in lines if ln.strip())
    return "\n".join(ln[ind:] for ln in lines)


def build_functions_json(osim, out_path: Path, work: Path):
    import xml.etree.ElementTree as ET

    import coupler_functions as CF

    template = small_model_template(osim, work / "probe_template.osim")
    lin = extract_function_xml(template)
    results = []
    worst_numpy = 0.0
    for key, desc, xml_in, scale in function_cases():
        p1, p2, p3 = (work / f"fn_{key}_{i}.osim" for i in (1, 2, 3))
        if callable(xml_in):  # built with the API, printed by OpenSim
            keep = xml_in(osim)
            small_model_template(osim, p2, keep[0])
            xml_in = None
        else:
            t = template.replace(lin, xml_in, 1)
            if scale != 1.0:  # the default scale_factor is not printed: insert it
                tag = "<dependent_coordinate_name>qb</dependent_coordinate_name>"
                assert tag in t
                t = t.replace(tag, tag + f"<scale_factor>{scale!r}</scale_factor>", 1)
            p1.write_text(t)
            m1 = osim.Model(str(p1))
            m1.printToXML(str(p2))  # OpenSim's serialization
        printed = p2.read_text()
        m2 = osim.Model(str(p2))  # evaluate what is in the printed file
        m2.printToXML(str(p3))
        stable = p3.read_text() == printed
        s = m2.initSystem()
        con = osim.CoordinateCouplerConstraint.safeDownCast(m2.getConstraintSet().get(0))
        f = con.getFunction()
        fxml = dedent_xml(extract_function_xml(printed))
        el = ET.fromstring(fxml)
        knots = None
        src = el
        if src.tag == "MultiplierFunction":
            src = list(src.find("function"))[0]
        if src.find("x") is not None:
            knots = [float(v) for v in src.find("x").text.split()]
        pts = probe_points(knots)
        qa = m2.getCoordinateSet().get("qa")
        qb = m2.getCoordinateSet().get("qb")
        rows = []
        cons_err = 0.0
        ref = CF.parse_function(el)
        for x in pts:
            v, d1, d2 = fun_eval(osim, f, x)
            # what the constraint itself enforces: position error scale*f(qa) - qb at qb = 0,
            # velocity error scale*f'(qa)*ua - ub at ua = 1, ub = 0
            qa.setValue(s, x, False)
            qb.setValue(s, 0.0, False)
            s.updU().setToZero()
            qa.setSpeedValue(s, 1.0)
            m2.realizeVelocity(s)
            perr, verr = s.getQErr().get(0), s.getUErr().get(0)
            cons_err = max(cons_err, abs(perr - scale * v), abs(verr - scale * d1))
            row = {"x": x, "value": v, "d1": d1, "d2": d2}
            rows.append(row)
            nv, nd1 = ref.value(x), ref.deriv(x, 1)
            worst_numpy = max(worst_numpy, abs(nv - v) / max(1.0, abs(v)),
                              abs(nd1 - d1) / max(1.0, abs(d1)))
        results.append({
            "key": key,
            "type": el.tag,
            "description": desc,
            "scale_factor": scale,
            "input_xml": xml_in,
            "xml": fxml,
            "reprint_identical": stable,
            "points": rows,
            "constraint_check_max_abs": cons_err,
        })
        if el.tag == "Constant":
            results[-1]["opensim_constraint_note"] = (
                "OpenSim 4.6 quirk: a CoordinateCouplerConstraint holding a Constant c does NOT "
                "enforce qb = scale*c. Its position error is scale*c - qa (independent of qb) "
                "and its velocity error -ua, so it holds the INDEPENDENT coordinate at scale*c "
                "and leaves the dependent one free; Model::assemble moves qa to scale*c. "
                "(Constant::createSimTKFunction makes a SimTK::Function::Constant with argument "
                "size 0.) calcValue/calcDerivative themselves are c and 0.")
    doc = {
        "about": "OpenSim 4.6 coupler functions: 'xml' is the element exactly as OpenSim prints "
                 "it inside <coupled_coordinates_function> (model.printToXML of a model read from "
                 "'input_xml'); the points are OpenSim's Function::calcValue (value), "
                 "calcDerivative({0}) (d1) and calcDerivative({0,0}) (d2) of the function read "
                 "back from that printed XML. constraint_check_max_abs: max |QErr - scale*value|, "
                 "|UErr - scale*d1| of the CoordinateCouplerConstraint holding it (qb = 0, "
                 "ua = 1, ub = 0), i.e. the constraint enforces qb = scale*f(qa).",
        "opensim_version": osim.__version__ if hasattr(osim, "__version__") else "4.6",
        "functions": results,
    }
    out_path.write_text(json.dumps(doc, indent=1) + "\n")
    return {"n_functions": len(results),
            "constraint_check_max_abs_except_Constant": max(
                r["constraint_check_max_abs"] for r in results if r["type"] != "Constant"),
            "constraint_check_Constant": [r["constraint_check_max_abs"] for r in results
                                          if r["type"] == "Constant"],
            "reprint_identical": all(r["reprint_identical"] for r in results),
            "numpy_evaluator_max_rel_err": worst_numpy}


# ---------------------------------------------------------------------------------------
# Main
# ---------------------------------------------------------------------------------------

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fixture", required=True, help="rajagopal2016_gait2392motion directory")
    ap.add_argument("--out", required=True)
    ap.add_argument("--frames", type=int, default=5, help="K frames out of the fixture's 21")
    ap.add_argument("--check-tools", action="store_true",
                    help="also run OpenSim's MuscleAnalysis and InverseDynamicsTool as "
                         "cross-checks (slower)")
    args = ap.parse_args(argv)
    t_start = time.time()
    osim = import_opensim()
    fix = Path(args.fixture).resolve()
    out = Path(args.out)
    (out / "moment_arms").mkdir(parents=True, exist_ok=True)
    meta = json.loads((fix / "bundle/meta.json").read_text())
    times_all = np.load(fix / "bundle/times.npy")
    q_all = np.load(fix / "bundle/q.npy")
    qd_all = np.load(fix / "bundle/qdot.npy")
    qdd_all = np.load(fix / "bundle/qddot.npy")
    T_all = len(times_all)
    K = args.frames
    if not 1 <= K <= T_all:
        raise SystemExit(f"--frames must be in 1..{T_all}")
    fidx = sorted(set(int(round(v)) for v in np.linspace(0, T_all - 1, K)))
    times = times_all[fidx]
    K = len(fidx)

    # 1. model.osim
    write_case_model(osim, fix / "opensim/so_model.osim", out / "model.osim")

    # 2. analysis model = model.osim as written + the fixture's GRF + T actuators
    model = osim.Model(str(out / "model.osim"))
    el = osim.ExternalLoads(str(fix / "opensim/external_loads.xml"), True)
    df = Path(el.getDataFileName())
    if not df.is_absolute():
        df = (fix / "opensim" / df).resolve()
    el.setDataFileName(str(df))
    model.addModelComponent(el)
    cs0 = model.getCoordinateSet()
    names0 = [cs0.get(j).getName() for j in range(cs0.getSize())]
    dep_names = set()
    for name in COUPLERS:
        c = osim.CoordinateCouplerConstraint.safeDownCast(model.getConstraintSet().get(name))
        dep_names.add(c.getDependentCoordinateName())
    free = [nm for nm in names0 if nm not in dep_names and not cs0.get(nm).get_locked()]
    T_act = []
    for nm in free:
        a = osim.CoordinateActuator(nm)
        a.setName(f"__case_T_{nm}")
        a.setOptimalForce(1.0)
        a.setMinControl(-math.inf)
        a.setMaxControl(math.inf)
        model.addForce(a)
        T_act.append(a.getName())
    s = model.initSystem()
    coords, names, mtype, locked, uidx = coordinate_info(osim, model, s)
    assert names == names0
    n = len(coords)
    cpl = couplers_of(osim, model)
    dep = [names.index(c["dependent"]) for c in cpl]
    indc = [names.index(c["independent"]) for c in cpl]
    free_idx = [names.index(nm) for nm in free]
    fs = model.getForceSet()
    muscles, zeroed, T_objs = [], [], {}
    for k in range(fs.getSize()):
        f = fs.get(k)
        mus = osim.Muscle.safeDownCast(f)
        if mus is not None:
            muscles.append(mus)
        if f.getName() in T_act:
            T_objs[f.getName()] = osim.CoordinateActuator.safeDownCast(f)
            continue
        act = osim.ScalarActuator.safeDownCast(f)
        if act is not None:
            zeroed.append(act)
    T_objs = [T_objs[nm] for nm in T_act]
    # The ID tool excludes the muscles (passive force included); the model's other actuators
    # have zero control. Here every actuator (muscles included) is overridden to 0, which is
    # the same force; the T actuators carry the unknown generalized forces.
    for a in zeroed + T_objs:
        a.overrideActuation(s, True)
        a.setOverrideActuation(s, 0.0)
    other_forces = [fs.get(k).getConcreteClassName() for k in range(fs.getSize())
                    if osim.ScalarActuator.safeDownCast(fs.get(k)) is None]
    muscle_names = [mm.getName() for mm in muscles]
    mdofs = meta["muscle_dof_names"]
    assert meta["coord_names"] == names, "fixture coordinate order differs from the model"

    # 3. kinematics at the frames, betas from the spline (chain rule)
    Q = q_all[fidx].copy()
    U = qd_all[fidx].copy()
    UD = qdd_all[fidx].copy()
    for c, d, i in zip(cpl, dep, indc):
        for k in range(K):
            v, d1, d2 = fun_eval(osim, c["function"], Q[k, i])
            sc = c["scale"]
            Q[k, d] = sc * v
            U[k, d] = sc * d1 * U[k, i]
            UD[k, d] = sc * (d2 * U[k, i] ** 2 + d1 * UD[k, i])
    for j in range(n):
        if locked[j]:
            assert np.all(Q[:, j] == 0) and np.all(U[:, j] == 0) and np.all(UD[:, j] == 0)

    # 4. per frame: ID (ignoring constraints, as the ID tool), moment arms, forward dynamics
    solver = osim.InverseDynamicsSolver(model)
    nu = s.getNU()
    udot = osim.Vector(nu, 0.0)
    tau = np.zeros((K, n))
    B = {c: np.zeros((K, len(muscles))) for c in mdofs}
    Tsol = np.zeros((K, len(free)))
    checks = {"qerr_max": 0.0, "uerr_max": 0.0, "fd_udot_residual_max": 0.0,
              "fd_udot_residual_dependent_max": 0.0, "fd_udot_locked_max": 0.0,
              "fd_jacobian_cond_max": 0.0, "ma_vs_constrained_fd_max_abs": 0.0,
              "ma_knee_vs_projected_unit_force_max_abs": 0.0,
              "ma_knee_coupling_term_max_abs": 0.0, "ma_knee_coupling_term_where": ""}
    fd_hist = []

    def set_state(k):
        s.setTime(float(times[k]))
        for j, c in enumerate(coords):
            c.setValue(s, float(Q[k, j]), False)
        for j, c in enumerate(coords):
            c.setSpeedValue(s, float(U[k, j]))

    def set_T(Tv):
        for a, v in zip(T_objs, Tv):
            a.setOverrideActuation(s, float(v))

    def udot_of(Tv):
        set_T(Tv)
        model.realizeAcceleration(s)
        ud = s.getUDot()
        return np.array([ud.get(uidx[j]) for j in range(n)])

    for k in range(K):
        set_state(k)
        set_T(np.zeros(len(free)))
        model.realizeVelocity(s)
        qe = s.getQErr()
        ue = s.getUErr()
        checks["qerr_max"] = max(checks["qerr_max"],
                                 max([abs(qe.get(i)) for i in range(qe.size())] + [0.0]))
        checks["uerr_max"] = max(checks["uerr_max"],
                                 max([abs(ue.get(i)) for i in range(ue.size())] + [0.0]))
        # inverse dynamics, as InverseDynamicsTool: residual mobility forces ignoring
        # constraints, gravity + GRF + passive (non-actuator) forces applied
        for j in range(n):
            udot.set(uidx[j], float(UD[k, j]))
        r = solver.solve(s, udot)
        tau[k] = [r.get(uidx[j]) for j in range(n)]
        # moment arms (Muscle::computeMomentArm: moment arm with the constraints enforced)
        for c in mdofs:
            co = coords[names.index(c)]
            for i, mm in enumerate(muscles):
                B[c][k, i] = mm.computeMomentArm(s, co)
        # forward dynamics with all constraints enforced: udot_free(T) is affine in T
        target = UD[k, free_idx]
        a0 = udot_of(np.zeros(len(free)))
        J = np.zeros((len(free), len(free)))
        for col in range(len(free)):
            e = np.zeros(len(free))
            e[col] = FD_STEP
            J[:, col] = (udot_of(e)[free_idx] - a0[free_idx]) / FD_STEP
        Tv = np.linalg.solve(J, target - a0[free_idx])
        hist = []
        for _ in range(3):  # refinement on the true (OpenSim) residual
            res = target - udot_of(Tv)[free_idx]
            hist.append(float(np.abs(res).max()))
            Tv = Tv + np.linalg.solve(J, res)
        ud_final = udot_of(Tv)
        res = ud_final[free_idx] - target
        hist.append(float(np.abs(res).max()))
        fd_hist.append(hist)
        checks["fd_residual_as_generalized_force_max"] = max(
            checks.get("fd_residual_as_generalized_force_max", 0.0),
            float(np.abs(np.linalg.solve(J, res)).max()))
        checks["fd_udot_residual_max"] = max(checks["fd_udot_residual_max"],
                                             float(np.abs(res).max()))
        checks["fd_udot_residual_dependent_max"] = max(
            checks["fd_udot_residual_dependent_max"],
            float(np.abs(ud_final[dep] - UD[k, dep]).max()))
        lk = [j for j in range(n) if locked[j]]
        checks["fd_udot_locked_max"] = max(checks["fd_udot_locked_max"],
                                           float(np.abs(ud_final[lk]).max()) if lk else 0.0)
        checks["fd_jacobian_cond_max"] = max(checks["fd_jacobian_cond_max"],
                                             float(np.linalg.cond(J)))
        Tsol[k] = Tv
        set_T(np.zeros(len(free)))
        # moment-arm checks, per muscle i with a unit tension (override 1 N, all else as above):
        # (a) constrained forward dynamics: T(F) = tau_c - B F, i.e. a unit tension acts as
        #     T = B_i, so B_i = J^-1 (udot_free(0, e_i) - a0) (same Jacobian) must equal
        #     computeMomentArm on the muscle DoFs (no projection formula);
        # (b) unconstrained ID: dr = r(e_i) - r(0) = -(moment arms ignoring the coupler), so
        #     computeMomentArm(knee) = -dr_knee - scale f'(knee) dr_beta: the knee moment arm
        #     includes the patella's coupled motion (the dr_beta term).
        for i, mm in enumerate(muscles):
            mm.setOverrideActuation(s, 1.0)
            ai = udot_of(np.zeros(len(free)))
            ri = solver.solve(s, udot)
            mm.setOverrideActuation(s, 0.0)
            dT = np.linalg.solve(J, ai[free_idx] - a0[free_idx])
            dr = np.array([ri.get(uidx[j]) - r.get(uidx[j]) for j in range(n)])
            for c in mdofs:
                e = abs(dT[free.index(c)] - B[c][k, i])
                if e > checks["ma_vs_constrained_fd_max_abs"]:
                    checks["ma_vs_constrained_fd_max_abs"] = float(e)
                    checks["ma_vs_constrained_fd_where"] = (
                        f"{muscle_names[i]} / {c} at t={times[k]:.5f}: {float(B[c][k, i])!r} vs "
                        f"{float(dT[free.index(c)])!r}")
            for c, d, ii in zip(cpl, dep, indc):
                d1 = fun_eval(osim, c["function"], Q[k, ii])[1]
                bk = B[names[ii]][k, i]
                e = abs(bk - (-dr[ii] - c["scale"] * d1 * dr[d]))
                checks["ma_knee_vs_projected_unit_force_max_abs"] = max(
                    checks["ma_knee_vs_projected_unit_force_max_abs"], float(e))
                eff = abs(c["scale"] * d1 * dr[d])
                if eff > checks["ma_knee_coupling_term_max_abs"]:
                    checks["ma_knee_coupling_term_max_abs"] = float(eff)
                    checks["ma_knee_coupling_term_where"] = (
                        f"{muscle_names[i]} / {names[ii]} at t={times[k]:.5f}: moment arm "
                        f"{bk:.6f} m, without the patella term {-dr[ii]:.6f} m")

    # projection (the engine's formula), for reference.json only
    proj = tau[:, free_idx].copy()
    for c, d, i in zip(cpl, dep, indc):
        for k in range(K):
            d1 = fun_eval(osim, c["function"], Q[k, i])[1]
            proj[k, free.index(names[i])] += c["scale"] * d1 * tau[k, d]
    diff = np.abs(Tsol - proj)
    checks["tau_constrained_minus_projection_max_abs"] = float(diff.max())
    checks["tau_constrained_minus_projection_max_rel"] = float(
        (diff / np.maximum(np.abs(Tsol), 1e-300)).max())
    checks["tau_constrained_minus_projection_max_rel_to_frame_max"] = float(
        (diff / np.abs(Tsol).max(axis=1, keepdims=True)).max())
    checks["fd_refinement_residual_history"] = fd_hist

    # 5. files
    # ik.mot: every coordinate but the dependent betas (locked ones at 0), degrees for
    # rotational coordinates, metres for translational
    ik_cols = [j for j in range(n) if j not in dep]
    ik = Q[:, ik_cols].copy()
    for c, j in enumerate(ik_cols):
        if mtype[j] == "rotational":
            ik[:, c] = np.degrees(ik[:, c])
    write_table(out / "ik.mot", "Coordinates", [names[j] for j in ik_cols], times, ik, True,
                IK_HEADER)
    # id.sto: InverseDynamicsTool layout (mobility order, <coord>_moment for rotational,
    # <coord>_force otherwise, a coupled coordinate included)
    order = sorted(range(n), key=lambda j: uidx[j])
    labels = [names[j] + ("_moment" if mtype[j] == "rotational" else "_force") for j in order]
    write_table(out / "id.sto", "Inverse Dynamics Generalized Forces", labels, times,
                tau[:, order], False)
    # id_kinematics.sto: the q, u, udot fed to inverse dynamics (radians, every coordinate)
    klab, kdat = [], []
    for j in range(n):
        klab += [names[j], names[j] + "_u", names[j] + "_udot"]
        kdat += [Q[:, j], U[:, j], UD[:, j]]
    write_table(out / "id_kinematics.sto", "ID input kinematics (q rad|m, u, udot)", klab,
                times, np.column_stack(kdat), False)
    for c in mdofs:
        write_table(out / "moment_arms" / f"{CASE_NAME}_MuscleAnalysis_MomentArm_{c}.sto",
                    f"MomentArm_{c}", muscle_names, times, B[c], False, MA_HEADER)

    # 6. numpy-free cross-checks with OpenSim readers
    st = osim.Storage(str(out / "ik.mot"))
    model.getSimbodyEngine().convertDegreesToRadians(st)
    lab = st.getColumnLabels()
    ik_rt = 0.0
    for r_ in range(st.getSize()):
        sv = st.getStateVector(r_)
        data = sv.getData()
        for ci in range(1, lab.getSize()):
            j = names.index(lab.get(ci))
            ik_rt = max(ik_rt, abs(data.get(ci - 1) - Q[r_, j]))
    checks["ik_mot_opensim_readback_max_abs_rad"] = ik_rt

    with tempfile.TemporaryDirectory(prefix="coupler_case_") as tmp:
        fsum = build_functions_json(osim, out / "functions.json", Path(tmp))
        if args.check_tools:
            checks["tools"] = run_tool_checks(osim, fix, out, Path(tmp), times_all, q_all, qd_all,
                                              qdd_all, cpl, names, mtype, fidx, B, mdofs,
                                              muscle_names)

    ref = {
        "times": [float(t) for t in times],
        "frame_indices_in_fixture": fidx,
        "coordinates": free,
        "tau_constrained": Tsol.tolist(),
        "units": "N*m for rotational coordinates, N for translational (pelvis_tx/ty/tz)",
        "method": (
            "OpenSim 4.6 forward dynamics with every constraint enforced (both "
            "CoordinateCouplerConstraints and the locked coordinates) on model.osim plus the "
            "fixture's ExternalLoads (GRF) and gravity; every actuator, muscles included, "
            "overridden to zero force, as the InverseDynamicsTool excludes muscles (no passive "
            "muscle force) and the model's CoordinateActuators have zero control; non-actuator "
            f"forces of the model: {sorted(set(other_forces)) or 'none'}. Generalized forces T "
            "are applied only on the listed independent, unlocked coordinates (CoordinateActuator "
            "per coordinate, optimal force 1, actuation overridden), zero on the dependent betas "
            "and locked coordinates. State q, u from the fixture frames with beta = scale*f(knee) "
            "and beta_dot = scale*f'(knee)*knee_dot. udot_free(T) (Model::realizeAcceleration, "
            "State::getUDot) is affine in T: its Jacobian from 1 + n unit evaluations (step "
            f"{FD_STEP}), T solves udot_free(T) = the prescribed qddot of the independent "
            "coordinates, then 3 refinement steps on OpenSim's residual. The projection formula "
            "is not used."),
        "fd_udot_residual_max": checks["fd_udot_residual_max"],
        "fd_udot_residual_units": "rad/s^2 (m/s^2 for pelvis translations)",
        "fd_residual_as_generalized_force_max": checks["fd_residual_as_generalized_force_max"],
        "fd_residual_as_generalized_force_units": "N*m or N: J^-1 times the final udot residual",
        "couplers": [{k: v for k, v in c.items() if k != "function"} for c in cpl],
        "checks": checks,
        "functions_json": fsum,
        "muscle_dof_names": mdofs,
        "muscles": muscle_names,
        "fixture": str(fix),
        "generator_seconds": None,
    }
    ref["generator_seconds"] = round(time.time() - t_start, 2)
    (out / "reference.json").write_text(json.dumps(ref, indent=1) + "\n")

    import check_case

    res = check_case.check(out)
    (out / "check.json").write_text(json.dumps(res, indent=1) + "\n")
    log(f"wrote {out} in {time.time() - t_start:.1f} s")
    log(json.dumps({k: res[k] for k in res if not isinstance(res[k], (list, dict))}, indent=1))
    bad = []
    if not res["max_rel_to_frame_max"] < 1e-9:
        bad.append("tau_constrained vs projection")
    if not checks["fd_udot_residual_max"] < 1e-8:
        bad.append("forward-dynamics residual")
    if not res["functions_numpy_vs_opensim_worst"] < 1e-9:
        bad.append("numpy evaluator vs OpenSim")
    if not checks["ma_vs_constrained_fd_max_abs"] < 1e-9:
        bad.append("moment arms vs constrained forward dynamics")
    if bad:
        log("CHECK FAILED: " + ", ".join(bad))
        return 1
    return 0


# ---------------------------------------------------------------------------------------
# Optional cross-checks with OpenSim's own tools (--check-tools)
# ---------------------------------------------------------------------------------------

def run_tool_checks(osim, fix, out, tmp, times_all, q_all, qd_all, qdd_all, cpl, names, mtype,
                    fidx, B, mdofs, muscle_names):
    res = {}
    # (a) MuscleAnalysis (AnalyzeTool) on all fixture frames, coordinates in radians with the
    # betas from the spline (a 'coupled' coordinate is not converted from degrees)
    Qa = q_all.copy()
    for c in cpl:
        i, d = names.index(c["independent"]), names.index(c["dependent"])
        Qa[:, d] = [c["scale"] * fun_eval(osim, c["function"], v)[0] for v in Qa[:, i]]
    write_table(tmp / "ma_coords.sto", "coordinates", names, times_all, Qa, False)
    t0, t1 = repr(float(times_all[0])), repr(float(times_all[-1]))
    setup = f"""<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
<AnalyzeTool name="ma">
<model_file>{(out / 'model.osim').resolve()}</model_file>
<replace_force_set>false</replace_force_set><force_set_files></force_set_files>
<results_directory>{tmp / 'ma'}</results_directory>
<output_precision>16</output_precision>
<initial_time>{t0}</initial_time><final_time>{t1}</final_time>
<solve_for_equilibrium_for_auxiliary_states>false</solve_for_equilibrium_for_auxiliary_states>
<AnalysisSet name="Analyses"><objects>
<MuscleAnalysis name="MuscleAnalysis"><on>true</on>
<start_time>{t0}</start_time><end_time>{t1}</end_time><step_interval>1</step_interval>
<in_degrees>false</in_degrees><muscle_list>all</muscle_list>
<moment_arm_coordinate_list>{' '.join(mdofs)}</moment_arm_coordinate_list>
<compute_moments>true</compute_moments>
</MuscleAnalysis></objects><groups /></AnalysisSet>
<ControllerSet name="Controllers"><objects /><groups /></ControllerSet>
<external_loads_file></external_loads_file>
<coordinates_file>{tmp / 'ma_coords.sto'}</coordinates_file>
<lowpass_cutoff_frequency_for_coordinates>-1</lowpass_cutoff_frequency_for_coordinates>
</AnalyzeTool>
</OpenSimDocument>
"""
    (tmp / "setup_ma.xml").write_text(setup)
    t = time.time()
    if not osim.AnalyzeTool(str(tmp / "setup_ma.xml")).run():
        raise SystemExit("MuscleAnalysis failed")
    worst = 0.0
    for c in mdofs:
        tab = osim.TimeSeriesTable(str(tmp / "ma" / f"ma_MuscleAnalysis_MomentArm_{c}.sto"))
        tt = np.array(tab.getIndependentColumn())
        for k, fi in enumerate(fidx):
            r = int(np.argmin(np.abs(tt - times_all[fi])))
            assert abs(tt[r] - times_all[fi]) < 1e-9
            row = tab.getRowAtIndex(r)
            labs = list(tab.getColumnLabels())
            for i, mn in enumerate(muscle_names):
                worst = max(worst, abs(row[labs.index(mn)] - B[c][k, i]))
    res["muscle_analysis_vs_moment_arm_files_max_abs_m"] = worst
    res["muscle_analysis_seconds"] = round(time.time() - t, 2)

    # (b) InverseDynamicsTool on the fixture's 1 kHz input (radians, betas = scale*f(knee)
    # sampled per row), compared with the InverseDynamicsSolver path of this script at the
    # tool's own row times, where q/u/udot of the independent coordinates come from the same
    # GCV splines the tool fits (GCVSplineSet degree 5) and the betas from the chain rule.
    # The only difference is the tool's spline of the sampled beta(t).
    src = fix / "opensim" / "subject01_walk1_Kinematics_rajagopal.sto"
    m0 = osim.Model(str(out / "model.osim"))
    m0.initSystem()
    sto = osim.Storage(str(src))
    m0.getSimbodyEngine().convertDegreesToRadians(sto)
    labs = [sto.getColumnLabels().get(i) for i in range(sto.getColumnLabels().getSize())]
    rows = [sto.getStateVector(i) for i in range(sto.getSize())]
    tt = np.array([r.getTime() for r in rows])
    data = np.array([[r.getData().get(j) for j in range(r.getSize())] for r in rows])
    lo, hi = times_all[fidx[0]] - 0.03, times_all[fidx[-1]] + 0.03
    extra_l, extra = [], []
    for c in cpl:
        i = labs.index(c["independent"]) - 1
        extra_l.append(c["dependent"])
        extra.append([c["scale"] * fun_eval(osim, c["function"], v)[0] for v in data[:, i]])
    data2 = np.column_stack([data] + [np.array(e) for e in extra])
    write_table(tmp / "id_coords.sto", "coordinates", labs[1:] + extra_l, tt, data2, False)
    el = osim.ExternalLoads(str(fix / "opensim/external_loads.xml"), True)
    el.setDataFileName(str((fix / "opensim" / el.getDataFileName()).resolve()))
    xml = str(tmp / "external_loads.xml")
    el.printToXML(xml)
    tool = osim.InverseDynamicsTool()
    tool.setModelFileName(str((out / "model.osim").resolve()))
    tool.setCoordinatesFileName(str(tmp / "id_coords.sto"))
    tool.setLowpassCutoffFrequency(-1)
    tool.setExternalLoadsFileName(str(xml))
    tool.setStartTime(float(lo))
    tool.setEndTime(float(hi))
    tool.setResultsDir(str(tmp))
    tool.setOutputGenForceFileName("id_tool.sto")
    exs = osim.ArrayStr()
    exs.append("Muscles")
    tool.setExcludedForces(exs)
    t = time.time()
    tool.run()
    res["id_tool_seconds"] = round(time.time() - t, 2)
    tab = osim.TimeSeriesTable(str(tmp / "id_tool.sto"))
    tl = list(tab.getColumnLabels())
    ttool = np.array(tab.getIndependentColumn())
    # our path at the tool's row times
    model = osim.Model(str(out / "model.osim"))
    el = osim.ExternalLoads(str(xml), True)
    model.addModelComponent(el)
    fs = model.getForceSet()
    s = model.initSystem()
    for k in range(fs.getSize()):
        a = osim.ScalarActuator.safeDownCast(fs.get(k))
        if a is not None:
            a.overrideActuation(s, True)
            a.setOverrideActuation(s, 0.0)
    coords, names2, mt2, locked2, uidx = coordinate_info(osim, model, s)
    cplm = couplers_of(osim, model)
    # the tool's kinematics: GCVSplineSet(5) of the (radian) coordinates file, no filter
    gss = osim.GCVSplineSet(5, osim.Storage(str(tmp / "id_coords.sto")))
    by = {gss.get(i).getName(): gss.get(i) for i in range(gss.getSize())}
    q = np.zeros((len(ttool), len(coords)))
    qd, qdd = np.zeros_like(q), np.zeros_like(q)
    d1v, d2v = osim.StdVectorInt(), osim.StdVectorInt()
    d1v.append(0)
    d2v.append(0)
    d2v.append(0)
    for j, nm in enumerate(names2):
        if nm not in by:
            q[:, j] = coords[j].getDefaultValue()
            continue
        for k, tk in enumerate(ttool):
            x = osim.Vector(1, float(tk))
            q[k, j] = by[nm].calcValue(x)
            qd[k, j] = by[nm].calcDerivative(d1v, x)
            qdd[k, j] = by[nm].calcDerivative(d2v, x)
    q_tool, qd_tool, qdd_tool = q.copy(), qd.copy(), qdd.copy()  # betas: the tool's splines
    beta_diff = {"q": 0.0, "u": 0.0, "udot": 0.0}
    for c in cplm:
        i, d = names2.index(c["independent"]), names2.index(c["dependent"])
        for k in range(len(ttool)):
            v, d1, d2 = fun_eval(osim, c["function"], q[k, i])
            q[k, d], qd[k, d] = c["scale"] * v, c["scale"] * d1 * qd[k, i]
            qdd[k, d] = c["scale"] * (d2 * qd[k, i] ** 2 + d1 * qdd[k, i])
        beta_diff["q"] = max(beta_diff["q"], float(np.abs(q[:, d] - q_tool[:, d]).max()))
        beta_diff["u"] = max(beta_diff["u"], float(np.abs(qd[:, d] - qd_tool[:, d]).max()))
        beta_diff["udot"] = max(beta_diff["udot"],
                                float(np.abs(qdd[:, d] - qdd_tool[:, d]).max()))
    solver = osim.InverseDynamicsSolver(model)
    udot = osim.Vector(s.getNU(), 0.0)

    def compare(qq, uu, aa):
        worst, worst_lab = 0.0, ""
        for k in range(len(ttool)):
            s.setTime(float(ttool[k]))
            for j, c in enumerate(coords):
                c.setValue(s, float(qq[k, j]), False)
            for j, c in enumerate(coords):
                c.setSpeedValue(s, float(uu[k, j]))
            for j in range(len(coords)):
                udot.set(uidx[j], float(aa[k, j]))
            model.realizeVelocity(s)
            r = solver.solve(s, udot)
            row = tab.getRowAtIndex(k)
            for j, nm in enumerate(names2):
                lab = nm + ("_moment" if mt2[j] == "rotational" else "_force")
                e = abs(r.get(uidx[j]) - row[tl.index(lab)])
                if e > worst:
                    worst, worst_lab = e, lab
        return worst, worst_lab

    res["id_tool_rows_compared"] = len(ttool)
    w, lab = compare(q_tool, qd_tool, qdd_tool)
    res["id_tool_vs_solver_betas_from_tool_splines_max_abs"] = w
    res["id_tool_vs_solver_betas_from_tool_splines_worst_column"] = lab
    w, lab = compare(q, qd, qdd)
    res["id_tool_vs_solver_betas_chain_rule_max_abs"] = w
    res["id_tool_vs_solver_betas_chain_rule_worst_column"] = lab
    res["tool_beta_spline_minus_chain_rule_max_abs"] = beta_diff
    return res


if __name__ == "__main__":
    sys.exit(main())
