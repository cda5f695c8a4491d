#!/usr/bin/env python3
"""Export an OpenSim gait simulation as a musclespace bundle.

A bundle is a directory with ``meta.json`` plus float64 C-order ``.npy``
arrays: per frame the coordinates and their derivatives, the moment arms B
(``Muscle::computeMomentArm``), the inverse-dynamics generalized forces tau
(muscles excluded), the max isometric forces and, for the chosen joints, the
affine joint-reaction maps ``reaction = f0 + G @ F``. See README.md beside
this file for the format and the conventions.

Kinematics are processed as OpenSim's InverseDynamicsTool does: the
coordinates are padded (``Storage.pad(n/2)``), low-passed
(``Storage.lowpassIIR``), converted from degrees to radians and splined with
quintic GCV splines (``GCVSplineSet(5, ...)``); q, qdot and qddot are the
spline values and derivatives at the frame times.

Constrained models: locked coordinates are held at their locked value, and the
dependent coordinate of each CoordinateCouplerConstraint is rebuilt from the
coupler function (chain rule); tau is projected onto the independent
coordinates by virtual work. Other enforced constraint types are rejected.

Self-checks (prescribed-acceleration error, B against the unit-force inverse
dynamics, constraint errors, state read-back, finite values) fail the export
when they exceed their tolerances (see --tol): exit status 3, and nothing is
written under --out (the bundle is written to a temporary directory beside it
and renamed at the end).

Example::

    python3 -m musclespace.opensim \\
        --model subject01.osim --coords subject01_walk_IK.mot \\
        --external-loads subject01_walk_grf.xml --cutoff 6 \\
        --t0 0.6183 --t1 1.8533 --n-frames 101 \\
        --joints knee_r hip_r ankle_r knee_l hip_l ankle_l \\
        --out out/bundle

This module is musclespace.opensim.export (``pip install 'musclespace[opensim]'``);
``python3 -m tools.opensim_export`` in a source checkout runs the same file.
``import opensim`` happens only when an export runs.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

FORMAT = "opensim_export bundle v1 (see README.md)"
PROG = "python3 -m musclespace.opensim"
# A coordinate counts as crossed by a muscle when some |B| exceeds this (m).
MUSCLE_DOF_TOL = 1e-5
# Default reserve optimal forces written to meta.static_optimization.reserves.
WEAK_RESERVE = 1.0
STRONG_RESERVE = 1000.0

# Self-checks. Each value is a max abs over all frames (coordinates, muscles). An export
# whose check exceeds its tolerance fails (exit status 3) and writes nothing under --out.
# Full runs of the fixtures reach (gait10dof18musc_walk / gait2392_walk /
# rajagopal2016_gait2392motion): udot 2.86e-12 / 1.15e-11 / 4.72e-12, B 2.27e-13 on all
# three; the constraint and read-back checks are exactly 0. The tolerances leave a margin
# of about 100 (udot) and 400 (B) on the worst fixture value, and are far below the size of
# a real error (a coupler left unhandled gives udot errors of 58 rad/s^2, B errors of 0.05 m).
# --tol CHECK=VALUE overrides one; meta.validation.tolerances records the ones used.
TOLERANCES = {
    "udot_error_max": 1e-9,
    "B_vs_unit_force_ID_max_abs": 1e-10,
    "constraint_position_error_max": 1e-10,
    "constraint_velocity_error_max": 1e-10,
    "state_readback_max_abs": 1e-12,
}
EXIT_CHECK_FAILED = 3  # exit status of a failed self-check
CHECK_DOC = {
    "udot_error_max": "prescribed-acceleration error: forward-dynamics udot with the ID forces "
                      "applied (constraints enforced) minus the prescribed qddot, rad/s^2 or m/s^2",
    "B_vs_unit_force_ID_max_abs": "max |(ID(F=0) - ID(F=e_i)) projected onto the independent "
                                  "coordinates - B[:, :, i]| over all coordinates but the "
                                  "dependent ones, m",
    "constraint_position_error_max": "Simbody position-constraint errors (couplers, locks) of the "
                                     "frame states, rad or m",
    "constraint_velocity_error_max": "Simbody velocity-constraint errors of the frame states, "
                                     "rad/s or m/s",
    "state_readback_max_abs": "coordinate values and speeds read back from the OpenSim state "
                              "minus q/qdot of the bundle",
}

REACTION_CONVENTION = (
    "reaction_f0/reaction_G: the force and moment that the parent body exerts on "
    "the child body through the joint (OpenSim JointReaction 'on child'), "
    "[Fx,Fy,Fz] in N and [Mx,My,Mz] in N*m about the child joint-frame origin "
    "(joints[k].point_in_child_body), all expressed in the child BODY frame; "
    "reaction = f0 + G @ F with F the muscle tensions in N (ideal force generators); "
    "kinematics prescribed (q, qdot, qddot of this bundle), external loads applied."
)

ARRAY_DOC = {
    "times.npy": "(T,) s",
    "q.npy": "(T,n) generalized coordinates, rad or m (filtered, splined)",
    "qdot.npy": "(T,n) first derivative",
    "qddot.npy": "(T,n) second derivative",
    "B.npy": "(T,n,m) moment arms Muscle::computeMomentArm, m (N*m per N; N per N for translations)",
    "tau.npy": "(T,n) inverse-dynamics generalized forces (N*m or N) the muscles+reserves must supply; "
    "gravity, external loads and non-actuator model forces included, muscle forces excluded",
    "Fmax.npy": "(m,) max isometric force, N",
    "lmt.npy": "(T,m) musculotendon length, m",
    "reaction_f0.npy": "(T,J,6) joint reaction on child body with zero muscle force; [Fx,Fy,Fz] N, "
    "[Mx,My,Mz] N*m about the child joint-frame origin; expressed in child body frame",
    "reaction_G.npy": "(T,J,6,m) d(reaction)/d(muscle tension); reaction = f0 + G @ F (F in N)",
}


def _import_opensim():
    try:
        import opensim  # noqa: F401
    except ImportError as e:  # pragma: no cover - environment dependent
        raise SystemExit(
            f"cannot import the opensim package ({e}); install it with "
            "`pip install 'musclespace[opensim]'` (or, in a source checkout, "
            "`pip install -r tools/requirements.txt`)"
        )
    # OpenSim logs to ./opensim.log by default; keep the working directory clean.
    opensim.Logger.removeFileSink()
    return opensim


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ---------------------------------------------------------------------------
# Kinematics
# ---------------------------------------------------------------------------

def _coord_label(label: str) -> tuple[str, str]:
    """Map a column label to (coordinate name, kind) with kind value/speed."""
    if label.startswith("/"):
        parts = [p for p in label.split("/") if p]
        if len(parts) >= 2 and parts[-1] in ("value", "speed"):
            return parts[-2], parts[-1]
        return parts[-1], "value"
    return label, "value"


def load_coordinates(osim, model, coords_path: Path, cutoff_hz: float | None):
    """Read coordinates as the InverseDynamicsTool does and return splines.

    Returns (splines by coordinate name, file times before filtering,
    in_degrees flag).
    """
    sto = osim.Storage(str(coords_path))
    labels = sto.getColumnLabels()
    # Rename full-path labels (/jointset/j/c/value) to coordinate names; speed
    # columns are renamed to something that matches no coordinate.
    new = osim.ArrayStr()
    renamed = False
    for i in range(labels.getSize()):
        lab = labels.get(i)
        if i == 0:
            new.append(lab)
            continue
        name, kind = _coord_label(lab)
        if kind == "speed":
            name = name + "__speed"
        renamed |= name != lab
        new.append(name)
    if renamed:
        sto.setColumnLabels(new)
    file_times = np.array([sto.getStateVector(i).getTime() for i in range(sto.getSize())])
    in_degrees = bool(sto.isInDegrees())
    if cutoff_hz is not None and cutoff_hz > 0:
        sto.pad(sto.getSize() // 2)
        sto.lowpassIIR(float(cutoff_hz))
    if sto.isInDegrees():
        model.getSimbodyEngine().convertDegreesToRadians(sto)
    splines = osim.GCVSplineSet(5, sto)
    by_name = {}
    for i in range(splines.getSize()):
        f = splines.get(i)
        by_name[f.getName()] = f
    return splines, by_name, file_times, in_degrees


def eval_splines(osim, by_name, coord_names, defaults, times):
    T, n = len(times), len(coord_names)
    q = np.zeros((T, n))
    qd = np.zeros((T, n))
    qdd = np.zeros((T, n))
    d1 = osim.StdVectorInt()
    d1.append(0)
    d2 = osim.StdVectorInt()
    d2.append(0)
    d2.append(0)
    missing = []
    for j, name in enumerate(coord_names):
        f = by_name.get(name)
        if f is None:
            missing.append(name)
            q[:, j] = defaults[j]
            continue
        for i, t in enumerate(times):
            x = osim.Vector(1, float(t))
            q[i, j] = f.calcValue(x)
            qd[i, j] = f.calcDerivative(d1, x)
            qdd[i, j] = f.calcDerivative(d2, x)
    return q, qd, qdd, missing


def frame_times(args, file_times: np.ndarray) -> np.ndarray:
    if args.times:
        return np.array(args.times, dtype=float)
    if args.times_file:
        p = Path(args.times_file)
        return np.load(p).astype(float).ravel() if p.suffix == ".npy" else np.loadtxt(p).ravel()
    t0 = file_times[0] if args.t0 is None else args.t0
    t1 = file_times[-1] if args.t1 is None else args.t1
    if args.n_frames:
        return np.linspace(t0, t1, args.n_frames)
    stride = args.stride or 1
    eps = 1e-9
    sel = file_times[(file_times >= t0 - eps) & (file_times <= t1 + eps)]
    return sel[::stride].copy()


# ---------------------------------------------------------------------------
# Model
# ---------------------------------------------------------------------------

def build_model(osim, model_path: Path, loads_xml: Path | None, grf_path: Path | None):
    """Model + ExternalLoads + a CoordinateActuator 'reserve' on every coordinate.

    The reserves exist only to prescribe the accelerations in the reaction
    solves; they are overridden per evaluation.
    """
    model = osim.Model(str(model_path))
    loads_info = None
    if loads_xml is not None:
        el = osim.ExternalLoads(str(loads_xml), True)
        data = grf_path
        if data is None:
            df = el.getDataFileName()
            if not df or df == "Unassigned":
                raise SystemExit(f"{loads_xml}: no <datafile>; pass --grf")
            data = Path(df)
            if not data.is_absolute():
                data = loads_xml.parent / data
        data = Path(data).resolve()
        if not data.exists():
            raise SystemExit(f"GRF data file not found: {data}")
        el.setDataFileName(str(data))
        model.addModelComponent(el)
        loads_info = {"xml": loads_xml.resolve(), "data": data}
    cs = model.getCoordinateSet()
    reserve_names = []
    for j in range(cs.getSize()):
        c = cs.get(j)
        a = osim.CoordinateActuator(c.getName())
        a.setName(f"__export_reserve_{c.getName()}")
        a.setOptimalForce(1.0)
        a.setMinControl(-math.inf)
        a.setMaxControl(math.inf)
        model.addForce(a)
        reserve_names.append(a.getName())
    state = model.initSystem()
    return model, state, reserve_names, loads_info


def coord_u_index(osim, model, state, coords):
    """System mobility (u) index of each coordinate, found by probing."""
    idx = []
    nu = state.getNU()
    for c in coords:
        state.updU().setToZero()
        c.setSpeedValue(state, 1.0)
        u = state.getU()
        hits = [k for k in range(nu) if u.get(k) != 0.0]
        if len(hits) != 1:
            raise SystemExit(f"coordinate {c.getName()}: cannot map it to one mobility")
        idx.append(hits[0])
    state.updU().setToZero()
    return idx


def base_frame_name(frame) -> str:
    return frame.findBaseFrame().getName()


# ---------------------------------------------------------------------------
# Constraints
# ---------------------------------------------------------------------------

class ExportCheckError(Exception):
    """A self-check exceeded its tolerance; the bundle was not written."""


def _coupler_function_calls(osim, func):
    """(value, first derivative, second derivative) of a one-argument OpenSim Function."""
    d1 = osim.StdVectorInt()
    d1.append(0)
    d2 = osim.StdVectorInt()
    d2.append(0)
    d2.append(0)

    def calc(x):
        v = osim.Vector(1, float(x))
        return func.calcValue(v), func.calcDerivative(d1, v), func.calcDerivative(d2, v)

    return calc


def analyze_constraints(osim, model, state, coords, coord_names):
    """Sort the model's constraints into the ones the exporter handles.

    Returns (couplers, ignored): couplers is a list of dicts (independent index,
    dependent index, scale, function, evaluator); ignored lists the constraints of
    the ConstraintSet that are not enforced (they have no effect on the dynamics).
    Coordinate locks are handled through Coordinate.locked, not here. Any other
    enforced constraint, and prescribed coordinates, are errors.
    """
    index = {nm: j for j, nm in enumerate(coord_names)}
    couplers, ignored = [], []
    cons = model.getConstraintSet()
    for k in range(cons.getSize()):
        cn = cons.get(k)
        cls = cn.getConcreteClassName()
        if not cn.isEnforced(state):
            ignored.append(cn.getName())
            continue
        cc = osim.CoordinateCouplerConstraint.safeDownCast(cn)
        if cc is None:
            raise SystemExit(
                f"constraint {cn.getName()!r} ({cls}) is enforced but not supported: the exporter "
                "handles CoordinateCouplerConstraints and locked coordinates only (set "
                "<isEnforced>false</isEnforced> if it does not matter for the motion)")
        ind = cc.getIndependentCoordinateNames()
        ind = [ind.get(i) for i in range(ind.getSize())]
        dep = cc.getDependentCoordinateName()
        if len(ind) != 1:
            raise SystemExit(f"coupler {cn.getName()!r}: {len(ind)} independent coordinates; "
                             "OpenSim's CoordinateCouplerConstraint (and the exporter) support one")
        func = cc.getFunction()
        scale = osim.PropertyHelper.getValueDouble(cc.getPropertyByName("scale_factor"))
        couplers.append({
            "name": cn.getName(),
            "independent": ind,
            "dependent": dep,
            "scale": float(scale),
            "function": func.getConcreteClassName(),
            "_ind": [index[c] for c in ind],
            "_dep": index[dep],
            "_f": _coupler_function_calls(osim, func),
        })
    deps = [c["_dep"] for c in couplers]
    for c in couplers:
        if deps.count(c["_dep"]) > 1:
            raise SystemExit(f"coordinate {c['dependent']!r} is the dependent coordinate of "
                             "several couplers: unsupported")
        for i in c["_ind"]:
            if i in deps:
                raise SystemExit(f"coupler {c['name']!r}: its independent coordinate "
                                 f"{coord_names[i]!r} is itself coupled (chained couplers): unsupported")
        if coords[c["_dep"]].getLocked(state):
            raise SystemExit(f"coupler {c['name']!r}: its dependent coordinate {c['dependent']!r} "
                             "is locked: unsupported")
    for j, c in enumerate(coords):
        if c.isPrescribed(state):
            raise SystemExit(f"coordinate {coord_names[j]!r} is prescribed (prescribed_function): "
                             "unsupported; unset <prescribed> or export without it")
    return couplers, ignored


def apply_constraints_to_kinematics(couplers, locked_value, q, qd, qdd):
    """Hold locked coordinates at their locked value (zero speed and acceleration) and
    rebuild each dependent coordinate from its coupler, q_dep = s f(q_ind), by the chain
    rule: qdot_dep = s f'(q_ind) qdot_ind, qddot_dep = s (f''(q_ind) qdot_ind^2 +
    f'(q_ind) qddot_ind). Returns df (T, len(couplers)) = s f'(q_ind) for the projection."""
    for j, v in locked_value.items():
        q[:, j] = v
        qd[:, j] = 0.0
        qdd[:, j] = 0.0
    df = np.zeros((q.shape[0], len(couplers)))
    for k, c in enumerate(couplers):
        i, d, s = c["_ind"][0], c["_dep"], c["scale"]
        for t in range(q.shape[0]):
            f, f1, f2 = c["_f"](q[t, i])
            q[t, d] = s * f
            qd[t, d] = s * f1 * qd[t, i]
            qdd[t, d] = s * (f2 * qd[t, i] * qd[t, i] + f1 * qdd[t, i])
            df[t, k] = s * f1
    return df


def project(couplers, df_t, gen):
    """Virtual-work projection of generalized forces onto the independent coordinates:
    gen_ind += s f'(q_ind) gen_dep. Dependent (and locked) rows are returned unchanged."""
    out = np.array(gen, dtype=float, copy=True)
    for k, c in enumerate(couplers):
        out[c["_ind"][0]] += df_t[k] * gen[c["_dep"]]
    return out


# ---------------------------------------------------------------------------
# Output
# ---------------------------------------------------------------------------

def check_out(out: Path):
    """OUT may be created or replaced: it is absent, empty, or an earlier bundle."""
    if out.exists() or out.is_symlink():
        if not out.is_dir() or out.is_symlink():
            raise SystemExit(f"--out {out} exists and is not a directory")
        if any(out.iterdir()) and not (out / "meta.json").is_file():
            raise SystemExit(f"--out {out} is a non-empty directory without meta.json: "
                             "refusing to replace it")


def prepare_out(out: Path) -> Path:
    """Return a new temporary directory beside OUT (same file system, so rename works)."""
    check_out(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it 0700; a bundle gets the usual mode
    return tmp


def publish(tmp: Path, out: Path):
    """Rename the finished temporary directory to OUT (replacing an older bundle)."""
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.rename(out, old / "bundle")
    os.rename(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


class _Worst:
    """Running max of one self-check, with where it occurred."""

    def __init__(self):
        self.value = 0.0
        self.where = None

    def update(self, value, where):
        value = float(value)
        if math.isnan(self.value):
            return  # the first NaN stays
        if math.isnan(value) or value > self.value or (self.where is None and value >= self.value):
            self.value, self.where = value, where


# ---------------------------------------------------------------------------
# Export
# ---------------------------------------------------------------------------

def export(args, extra_meta: dict | None = None) -> dict:
    """Compute the bundle, run the self-checks and write it (atomically) to args.out.

    ``extra_meta`` (used by musclespace.prepare) adds its entries to meta.json, after
    the exporter's own keys (a key the exporter writes is an error), plus
    ``com_height_m``: the mean over the frames of the height (ground y) of the model's
    whole-body centre of mass (``Model.calcMassCenterPosition`` at the frame states), m.
    Without it (None) meta.json is exactly as before.

    Raises ExportCheckError (nothing written) when a self-check exceeds its tolerance,
    SystemExit for unusable input.
    """
    extra_meta = None if extra_meta is None else dict(extra_meta)
    if extra_meta is not None and "com_height_m" in extra_meta:
        raise ValueError("extra_meta: com_height_m is the exporter's own")
    osim = _import_opensim()
    t_start = time.time()
    if args.quiet:
        osim.Logger.setLevelString("error")
    tolerances = dict(TOLERANCES)
    tolerances.update(getattr(args, "tol", None) or {})
    model_path = Path(args.model).resolve()
    coords_path = Path(args.coords).resolve()
    loads_xml = Path(args.external_loads).resolve() if args.external_loads else None
    grf_path = Path(args.grf).resolve() if args.grf else None
    out = Path(args.out).absolute()
    check_out(out)  # fail before any work

    model, s, reserve_names, loads_info = build_model(osim, model_path, loads_xml, grf_path)
    cs = model.getCoordinateSet()
    coords = [cs.get(j) for j in range(cs.getSize())]
    coord_names = [c.getName() for c in coords]
    n = len(coords)
    uidx = coord_u_index(osim, model, s, coords)
    if s.getNU() != n:
        raise SystemExit(f"model has {s.getNU()} mobilities but {n} coordinates: unsupported")
    couplers, ignored_constraints = analyze_constraints(osim, model, s, coords, coord_names)
    coord_locked = [bool(c.getLocked(s)) for c in coords]
    # The lock holds a coordinate at its value in the initial state, the default value.
    locked_value = {j: float(coords[j].getValue(s)) for j in range(n) if coord_locked[j]}

    # Muscles and other actuators.
    fs = model.getForceSet()
    muscles, others, reserves = [], [], {}
    for k in range(fs.getSize()):
        f = fs.get(k)
        mus = osim.Muscle.safeDownCast(f)
        if mus is not None:
            if f.get_appliesForce():
                muscles.append(mus)
            continue
        if f.getName() in reserve_names:
            reserves[f.getName()] = osim.CoordinateActuator.safeDownCast(f)
            continue
        act = osim.ScalarActuator.safeDownCast(f)
        if act is not None:
            others.append(act)
    reserves = [reserves[nm] for nm in reserve_names]
    m = len(muscles)
    muscle_names = [x.getName() for x in muscles]
    for a in list(muscles) + others + reserves:
        a.overrideActuation(s, True)
        a.setOverrideActuation(s, 0.0)

    # Kinematics.
    defaults = [c.getDefaultValue() for c in coords]
    _, splines, file_times, in_degrees = load_coordinates(osim, model, coords_path, args.cutoff)
    times = frame_times(args, file_times)
    if len(times) == 0:
        raise SystemExit("no frames selected")
    lo, hi = file_times[0] - 1e-9, file_times[-1] + 1e-9
    if times.min() < lo or times.max() > hi:
        raise SystemExit(
            f"frame times [{times.min()}, {times.max()}] outside the coordinate data "
            f"[{file_times[0]}, {file_times[-1]}]"
        )
    q, qd, qdd, missing = eval_splines(osim, splines, coord_names, defaults, times)
    df = apply_constraints_to_kinematics(couplers, locked_value, q, qd, qdd)
    T = len(times)
    com_y = np.zeros(T) if extra_meta is not None else None
    if args.measured_force:
        mt, mf = load_measured(Path(args.measured_force))
        if times.min() < mt[0] - 1e-9 or times.max() > mt[-1] + 1e-9:
            raise SystemExit("frame times outside the measured force file's time range")
        mvals = np.interp(times, mt, mf)
    in_motion = [nm for nm in coord_names if nm not in missing]
    motion_ignored = {
        "locked": [coord_names[j] for j in locked_value if coord_names[j] in in_motion],
        "dependent": [c["dependent"] for c in couplers if c["dependent"] in in_motion],
    }

    # Joints.
    js = model.getJointSet()
    joints = []
    for jn in args.joints or []:
        if not js.contains(jn):
            raise SystemExit(f"joint {jn!r} not in the model (joints: "
                             f"{[js.get(i).getName() for i in range(js.getSize())]})")
        jt = js.get(jn)
        child = jt.getChildFrame()
        X = child.findTransformInBaseFrame()  # keep the Transform alive while p is read
        p = X.p()
        joints.append({
            "joint": jn,
            "child_body": base_frame_name(child),
            "parent_body": base_frame_name(jt.getParentFrame()),
            "point_in_child_body": [p.get(0), p.get(1), p.get(2)],
            "_obj": jt,
            "_child_base": child.findBaseFrame(),
        })
    J = len(joints)
    ground = model.getGround()

    # Coordinate properties.
    motion = {1: "rotational", 2: "translational", 3: "coupled"}
    coord_motion = [motion.get(int(c.getMotionType()), "unknown") for c in coords]
    coord_root = [base_frame_name(c.getJoint().getParentFrame()) == ground.getName() for c in coords]
    coord_constrained = [bool(c.isConstrained(s)) for c in coords]
    # Rows of the B check: all but the dependent coordinates. On a locked coordinate
    # computeMomentArm, like the ID, ignores the lock; on a dependent one it returns the
    # coupled moment arm, which is not a per-mobility quantity.
    dependent = {c["_dep"] for c in couplers}
    checked_rows = np.array([j not in dependent for j in range(n)])

    B = np.zeros((T, n, m))
    lmt = np.zeros((T, m))
    tau = np.zeros((T, n))
    tau_raw = np.zeros((T, n))  # unprojected, per mobility (the InverseDynamicsTool's values)
    f0 = np.zeros((T, J, 6))
    G = np.zeros((T, J, 6, m))
    unit_forces = bool(J or args.check_unit_forces)
    chk = {name: _Worst() for name in TOLERANCES}
    solver = osim.InverseDynamicsSolver(model)
    nu = n
    udot = osim.Vector(nu, 0.0)
    uidx_a = np.array(uidx)

    def set_muscles(F):
        for i, mus in enumerate(muscles):
            mus.setOverrideActuation(s, float(F[i]))

    def set_reserves(r_mob):
        for j, a in enumerate(reserves):
            a.setOverrideActuation(s, float(r_mob[uidx[j]]))

    def id_residual():
        v = solver.solve(s, udot)
        return np.array([v.get(k) for k in range(nu)])

    def reactions():
        out6 = np.zeros((J, 6))
        for k, jd in enumerate(joints):
            sv = jd["_obj"].calcReactionOnChildExpressedInGround(s)
            mom = ground.expressVectorInAnotherFrame(s, sv.get(0), jd["_child_base"])
            frc = ground.expressVectorInAnotherFrame(s, sv.get(1), jd["_child_base"])
            out6[k, :3] = [frc.get(0), frc.get(1), frc.get(2)]
            out6[k, 3:] = [mom.get(0), mom.get(1), mom.get(2)]
        return out6

    def udot_check(ti, label):
        # With the full ID residual applied on every mobility (dependent and locked ones
        # too), the prescribed accelerations satisfy the equations of motion with zero
        # constraint forces, so forward dynamics must return them.
        model.realizeAcceleration(s)
        ud = s.getUDot()
        errs = np.array([abs(ud.get(uidx[j]) - qdd[ti, j]) for j in range(n)])
        j = int(errs.argmax())
        chk["udot_error_max"].update(errs[j], f"frame {ti} t={times[ti]:.6g}, {label}, "
                                              f"coordinate {coord_names[j]}")

    t_loop = time.time()
    zeros_m = np.zeros(m)
    zeros_n = np.zeros(nu)
    for ti, t in enumerate(times):
        s.setTime(float(t))
        for j, c in enumerate(coords):
            if not coord_locked[j]:  # a locked coordinate keeps its locked value
                c.setValue(s, float(q[ti, j]), False)
        for j, c in enumerate(coords):
            c.setSpeedValue(s, float(qd[ti, j]))
        for j in range(n):
            udot.set(uidx[j], float(qdd[ti, j]))
        model.realizeVelocity(s)
        back = np.array([[abs(c.getValue(s) - q[ti, j]), abs(c.getSpeedValue(s) - qd[ti, j])]
                         for j, c in enumerate(coords)])
        j = int(back.max(axis=1).argmax())
        chk["state_readback_max_abs"].update(back[j].max(), f"frame {ti} t={t:.6g}, coordinate "
                                                            f"{coord_names[j]}")
        if com_y is not None:
            com_y[ti] = model.calcMassCenterPosition(s).get(1)
        if s.getNQErr():
            qerr = np.abs([s.getQErr().get(k) for k in range(s.getNQErr())])
            chk["constraint_position_error_max"].update(qerr.max(), f"frame {ti} t={t:.6g}")
        if s.getNUErr():
            uerr = np.abs([s.getUErr().get(k) for k in range(s.getNUErr())])
            chk["constraint_velocity_error_max"].update(uerr.max(), f"frame {ti} t={t:.6g}")
        for i, mus in enumerate(muscles):
            lmt[ti, i] = mus.getLength(s)
            for j, c in enumerate(coords):
                B[ti, j, i] = mus.computeMomentArm(s, c)
        set_muscles(zeros_m)
        set_reserves(zeros_n)
        r0 = id_residual()
        tau_raw[ti] = r0[uidx_a]
        tau[ti] = project(couplers, df[ti], tau_raw[ti])
        set_reserves(r0)
        udot_check(ti, "F=0")
        if unit_forces:
            R = np.zeros((m + 1, J, 6))
            R[0] = reactions()
            for i in range(m):
                F = np.zeros(m)
                F[i] = 1.0
                set_muscles(F)
                set_reserves(zeros_n)
                r = id_residual()
                dr = project(couplers, df[ti], (r0 - r)[uidx_a])
                errs = np.where(checked_rows, np.abs(dr - B[ti, :, i]), 0.0)
                j = int(errs.argmax())
                chk["B_vs_unit_force_ID_max_abs"].update(
                    errs[j], f"frame {ti} t={t:.6g}, muscle {muscle_names[i]}, "
                             f"coordinate {coord_names[j]}")
                set_reserves(r)
                udot_check(ti, f"unit force on {muscle_names[i]}")
                R[i + 1] = reactions()
            set_muscles(zeros_m)
            set_reserves(zeros_n)
            f0[ti] = R[0]
            G[ti] = np.moveaxis(R[1:] - R[0], 0, -1)
        set_reserves(zeros_n)
        if args.verbose:
            print(f"frame {ti + 1}/{T} t={t:.5f}", file=sys.stderr)
    loop_s = time.time() - t_loop

    Fmax = np.array([mus.getMaxIsometricForce() for mus in muscles])
    crossed = np.abs(B).max(axis=(0, 2)) > MUSCLE_DOF_TOL if T and m else np.zeros(n, bool)
    muscle_dofs = [j for j in range(n)
                   if not coord_root[j] and not coord_locked[j] and not coord_constrained[j] and crossed[j]]

    # Self-checks: fail before anything is written.
    if not unit_forces:
        chk.pop("B_vs_unit_force_ID_max_abs")
    failed = [(name, w) for name, w in chk.items() if not w.value <= tolerances[name]]
    lines = [f"self-check {name} = {w.value:.3e} exceeds its tolerance {tolerances[name]:g} "
             f"(worst at {w.where}; {CHECK_DOC[name]})" for name, w in failed]
    arrays_out = {"q": q, "qdot": qd, "qddot": qdd, "B": B, "tau": tau, "Fmax": Fmax, "lmt": lmt,
                  "reaction_f0": f0, "reaction_G": G}
    bad = [k for k, v in arrays_out.items() if not np.isfinite(v).all()]
    if bad:
        lines.append(f"self-check finite: non-finite values (NaN or inf) in {', '.join(bad)}")
    if lines:
        raise ExportCheckError("export failed, nothing written to "
                               f"{out}:\n  " + "\n  ".join(lines))

    tmp = prepare_out(out)
    try:
        def save(name, arr):
            np.save(tmp / name, np.ascontiguousarray(arr, dtype="<f8"))

        save("times.npy", times)
        save("q.npy", q)
        save("qdot.npy", qd)
        save("qddot.npy", qdd)
        save("B.npy", B)
        save("tau.npy", tau)
        save("Fmax.npy", Fmax)
        save("lmt.npy", lmt)
        if J:
            save("reaction_f0.npy", f0)
            save("reaction_G.npy", G)
        arrays = {k: v for k, v in ARRAY_DOC.items() if J or not k.startswith("reaction")}

        measured = None
        if args.measured_force:
            if args.measured_force_units == "BW":
                mvals = mvals * model.getTotalMass(s) * 9.81
            save("measured_force.npy", mvals)
            arrays["measured_force.npy"] = "(T,) measured joint force magnitude at the frames (linear interpolation), N"
            measured = {
                "path": str(Path(args.measured_force).resolve()),
                "sha256": sha256(Path(args.measured_force)),
                "joint": args.measured_force_joint,
                "input_units": args.measured_force_units,
                "units": "N",
                "bw_n": model.getTotalMass(s) * 9.81 if args.measured_force_units == "BW" else None,
                "resampling": "linear interpolation at the frame times",
            }

        grav = model.getGravity()
        inputs = {
            "model": {"path": str(model_path), "sha256": sha256(model_path)},
            "ik": {"path": str(coords_path), "sha256": sha256(coords_path)},
        }
        if loads_info:
            inputs["grf_xml"] = {"path": str(loads_info["xml"]), "sha256": sha256(loads_info["xml"])}
            inputs["grf_data"] = {"path": str(loads_info["data"]), "sha256": sha256(loads_info["data"])}
        meta = {
            "name": args.name or out.name,
            "format": FORMAT,
            "opensim_version": osim.__version__,
            "inputs": inputs,
            "options": {
                "t0": float(times[0]),
                "t1": float(times[-1]),
                "stride": args.stride,
                "n_frames": int(T),
                "cutoff_hz": args.cutoff,
                "coords_in_degrees": in_degrees,
                "kinematics": "Storage.pad(n/2) + lowpassIIR(cutoff) if cutoff > 0, degrees->radians, "
                              "GCVSplineSet(5) values/derivatives at the frame times (InverseDynamicsTool); "
                              "locked coordinates held at their locked value; coupled (dependent) "
                              "coordinates rebuilt from their coupler function by the chain rule",
            },
            "body_mass_kg": model.getTotalMass(s),
            "gravity": [grav.get(0), grav.get(1), grav.get(2)],
            "n_frames": int(T),
            "n_coords": n,
            "n_muscles": m,
            "n_joints": J,
            "coord_names": coord_names,
            "coord_motion_type": coord_motion,
            "coord_is_root": coord_root,
            "coord_locked": coord_locked,
            "coord_constrained": coord_constrained,
            "coords_missing_in_motion": missing,
            "motion_values_ignored": motion_ignored,
            "muscle_dofs": muscle_dofs,
            "muscle_dof_names": [coord_names[j] for j in muscle_dofs],
            "muscle_names": muscle_names,
            "muscle_class": [x.getConcreteClassName() for x in muscles],
            "other_model_actuators_zeroed": [a.getName() for a in others],
            "coupler_constraints": [{k: v for k, v in c.items() if not k.startswith("_") and k != "name"}
                                    for c in couplers],
            "tau_projected_onto_independent_coords": bool(couplers),
            "ignored_constraints": ignored_constraints,
            "joints": [{k: v for k, v in jd.items() if not k.startswith("_")} for jd in joints],
            "reaction_convention": REACTION_CONVENTION,
            "times": [float(t) for t in times],
            "arrays": arrays,
        }
        if measured:
            meta["measured_force"] = measured
        if not args.no_reserves:
            opt = {}
            for j, c in enumerate(coord_names):
                if coord_locked[j] or coord_constrained[j]:
                    continue
                opt[c] = args.weak_reserve if j in muscle_dofs else args.strong_reserve
            meta["static_optimization"] = {
                "reserves": {
                    "reserve_optimal_force": opt,
                    "activation_lower_bound": [
                        0.01 if cls == "Thelen2003Muscle" else 0.0 for cls in meta["muscle_class"]
                    ],
                },
                "ran": False,
                "note": "reserve setup for the engine (weak on muscle DoFs, strong on root and "
                        "muscle-free DoFs); the exporter does not run OpenSim's StaticOptimization",
            }
        meta["validation"] = {
            "udot_error_max": chk["udot_error_max"].value,
            "B_vs_unit_force_ID_max_abs": (chk["B_vs_unit_force_ID_max_abs"].value
                                           if unit_forces else None),
            "constraint_position_error_max": chk["constraint_position_error_max"].value,
            "constraint_velocity_error_max": chk["constraint_velocity_error_max"].value,
            "state_readback_max_abs": chk["state_readback_max_abs"].value,
            "tolerances": {k: tolerances[k] for k in TOLERANCES},
            "worst": {k: w.where for k, w in chk.items()},
        }
        meta["timing_s"] = {
            "total": time.time() - t_start,
            "frame_loop": loop_s,
            "per_frame": loop_s / T,
        }
        if extra_meta is not None:
            clash = sorted(k for k in extra_meta if k in meta)
            if clash:
                raise ValueError(f"extra_meta: keys {clash} are the exporter's own")
            meta.update(extra_meta)
            meta["com_height_m"] = float(com_y.mean())
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")

        if args.opensim_sto:
            write_opensim_sto(tmp, meta["name"], times, coord_names, coord_motion, uidx,
                              B, tau_raw, lmt, muscle_names)
        publish(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return meta


def load_measured(path: Path):
    """Two columns (time s, magnitude). Text (.csv/.txt/.sto/.mot with header) or .npy (N,2)."""
    if path.suffix == ".npy":
        a = np.load(path)
    else:
        lines = path.read_text().splitlines()
        if any(ln.strip() == "endheader" for ln in lines):
            lines = lines[[ln.strip() for ln in lines].index("endheader") + 1:]
        rows = []
        for ln in lines:
            parts = ln.replace(",", " ").replace("\t", " ").split()
            try:
                rows.append([float(x) for x in parts[:2]])
            except ValueError:
                continue  # header line
        a = np.array(rows)
    if a.ndim != 2 or a.shape[1] < 2 or len(a) < 2:
        raise SystemExit(f"{path}: expected two columns (time, magnitude)")
    order = np.argsort(a[:, 0], kind="stable")
    return a[order, 0], a[order, 1]


def _write_sto(path: Path, title: str, labels, times, data, extra_header=""):
    with open(path, "w") as f:
        f.write(f"{title}\nversion=1\nnRows={len(times)}\nnColumns={len(labels) + 1}\n"
                "inDegrees=no\n")
        if extra_header:
            f.write("\n" + extra_header + "\n")
        f.write("endheader\n")
        f.write("time\t" + "\t".join(labels) + "\n")
        for i, t in enumerate(times):
            f.write("\t".join(f"{v:.16f}" if abs(v) < 1e15 else repr(v)
                              for v in [t, *data[i]]) + "\n")


def write_opensim_sto(out: Path, name, times, coord_names, coord_motion, uidx, B, tau_raw, lmt,
                      muscle_names):
    """MuscleAnalysis-style MomentArm/Length files and an InverseDynamicsTool-style .sto.

    The ID file holds the unprojected inverse dynamics (tau_raw), as the InverseDynamicsTool
    reports it: it differs from tau.npy only on the independent coordinates of couplers."""
    d = out / "opensim"
    d.mkdir(exist_ok=True)
    hdr = ("Written by tools/opensim_export (Muscle::computeMomentArm at the bundle frames).\n"
           "Units are S.I. units (second, meters, Newtons, ...)")
    for j, c in enumerate(coord_names):
        _write_sto(d / f"{name}_MuscleAnalysis_MomentArm_{c}.sto", f"MomentArm_{c}",
                   muscle_names, times, B[:, j, :], hdr)
    _write_sto(d / f"{name}_MuscleAnalysis_Length.sto", "Length", muscle_names, times, lmt, hdr)
    order = sorted(range(len(coord_names)), key=lambda j: uidx[j])  # multibody-tree order
    # As the InverseDynamicsTool: _moment for rotational coordinates, _force otherwise
    # (translational and coupled).
    labels = [coord_names[j] + ("_moment" if coord_motion[j] == "rotational" else "_force")
              for j in order]
    _write_sto(d / f"{name}_id.sto", "Inverse Dynamics Generalized Forces", labels, times,
               tau_raw[:, order])


def _epilog() -> str:
    checks = "\n".join(textwrap.fill(f"{k} <= {v:g}: {CHECK_DOC[k]}", 88, initial_indent="  ",
                                      subsequent_indent="      ") for k, v in TOLERANCES.items())
    return ("Output: OUT/meta.json and OUT/*.npy (see tools/opensim_export/README.md).\n\n"
            "Self-checks (default tolerances; override with --tol CHECK=VALUE). If one fails,\n"
            f"the exit status is {EXIT_CHECK_FAILED}, the message names the check, its value and its tolerance,\n"
            "and nothing is written under --out:\n" + checks + "\n"
            "  finite: every array is finite.\n"
            "B_vs_unit_force_ID_max_abs needs the unit-force solves (--joints or --check-unit-forces).")


def parse_args(argv=None, prog: str | None = None):
    p = argparse.ArgumentParser(
        prog=prog or PROG,
        description=__doc__.split("\n\n")[0] + " " + " ".join(__doc__.split("\n\n")[1].split()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_epilog(),
    )
    p.add_argument("--model", required=True, help="OpenSim model .osim")
    p.add_argument("--coords", required=True,
                   help="coordinates .mot/.sto (IK output; degrees or radians per its inDegrees header)")
    p.add_argument("--external-loads", help="ExternalLoads .xml (its <datafile> names the GRF .mot, "
                   "relative to the .xml)")
    p.add_argument("--grf", help="GRF data file; overrides the <datafile> of --external-loads")
    p.add_argument("--out", required=True, help="output bundle directory (created)")
    p.add_argument("--name", help="bundle name in meta.json (default: the output folder name)")
    g = p.add_argument_group("frames (default: every row of the coordinate file in [t0, t1])")
    g.add_argument("--t0", type=float, help="first frame time, s (default: first coordinate time)")
    g.add_argument("--t1", type=float, help="last frame time, s (default: last coordinate time)")
    g.add_argument("--n-frames", type=int, help="N frames evenly spaced in [t0, t1] (linspace)")
    g.add_argument("--stride", type=int, help="every k-th row of the coordinate file in [t0, t1]")
    g.add_argument("--times", type=float, nargs="+", help="explicit frame times, s")
    g.add_argument("--times-file", help="frame times: .npy or whitespace-separated text")
    p.add_argument("--cutoff", type=float, default=None,
                   help="low-pass cutoff for the coordinates, Hz (IIR after padding, as the "
                        "InverseDynamicsTool); omit or <= 0 for none")
    p.add_argument("--joints", nargs="*", default=[],
                   help="joints for reaction_f0/reaction_G, e.g. knee_r hip_r ankle_r")
    p.add_argument("--measured-force", help="measured joint force: two columns (time s, magnitude); "
                   "resampled linearly to the frames into measured_force.npy (N)")
    p.add_argument("--measured-force-joint", help="joint the measured force belongs to (meta only)")
    p.add_argument("--measured-force-units", choices=["N", "BW"], default="N",
                   help="units of the measured magnitude (BW = body mass * 9.81 N)")
    p.add_argument("--weak-reserve", type=float, default=WEAK_RESERVE,
                   help="reserve optimal force on muscle DoFs written to meta (default 1)")
    p.add_argument("--strong-reserve", type=float, default=STRONG_RESERVE,
                   help="reserve optimal force on root and muscle-free DoFs (default 1000)")
    p.add_argument("--no-reserves", action="store_true",
                   help="do not write meta.static_optimization.reserves")
    p.add_argument("--opensim-sto", action="store_true",
                   help="also write OUT/opensim/: MuscleAnalysis-style MomentArm_<coord> and "
                        "Length .sto, and an ID .sto")
    p.add_argument("--check-unit-forces", action="store_true",
                   help="run the unit-force solves (the B check, and the udot check on each unit "
                        "force) even without --joints")
    p.add_argument("--tol", action="append", default=[], metavar="CHECK=VALUE",
                   help="override the tolerance of one self-check (repeatable). The checks and "
                        "their default tolerances: " + ", ".join(
                            f"{k}={v:g}" for k, v in TOLERANCES.items())
                        + ". An export whose check exceeds its tolerance exits with status 3 "
                          "and writes nothing under --out")
    p.add_argument("-v", "--verbose", action="store_true", help="print progress per frame")
    p.add_argument("-q", "--quiet", action="store_true", help="only OpenSim errors (hides e.g. missing .vtp geometry warnings)")
    a = p.parse_args(argv)
    if sum(x is not None and x != [] for x in (a.n_frames, a.stride, a.times, a.times_file)) > 1:
        p.error("give at most one of --n-frames, --stride, --times, --times-file")
    tol = {}
    for item in a.tol:
        name, sep, val = item.partition("=")
        if not sep or name not in TOLERANCES:
            p.error(f"--tol {item!r}: expected CHECK=VALUE with CHECK one of {', '.join(TOLERANCES)}")
        try:
            tol[name] = float(val)
        except ValueError:
            p.error(f"--tol {item!r}: {val!r} is not a number")
    a.tol = tol
    return a


def main(argv=None, prog: str | None = None) -> int:
    args = parse_args(argv, prog)
    try:
        meta = export(args)
    except ExportCheckError as e:
        print(f"opensim_export: {e}", file=sys.stderr)
        return EXIT_CHECK_FAILED
    v = meta["validation"]
    b = v["B_vs_unit_force_ID_max_abs"]
    print(f"wrote {args.out}: T={meta['n_frames']} n={meta['n_coords']} m={meta['n_muscles']} "
          f"J={meta['n_joints']}; udot error {v['udot_error_max']:.3g}, "
          f"B vs unit-force ID {'not run' if b is None else f'{b:.3g}'}, "
          f"constraint errors {v['constraint_position_error_max']:.3g} (q), "
          f"{v['constraint_velocity_error_max']:.3g} (u); {meta['timing_s']['total']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
