"""Prepare musclespace runs from an AddBiomechanics subject folder.

``python -m musclespace.prepare SUBJECT_DIR --out DIR`` reads ``Models/<one>.osim``,
``IK/<trial>_ik.mot`` and ``ID/<trial>_external_forces.xml`` (plus the GRF file its
``<datafile>`` names, relative to the .xml); or one trial from explicit files with
``--model M --coords C --external-loads X [--trial NAME]``. Per trial it maps each
force plate (ExternalForce) to a leg, finds every complete gait cycle of each leg
(heel strike to the same leg's next heel strike: the vertical force of that leg's
plate rising through 20 N, interpolated linearly between samples), checks the
external loads against the model, and writes per cycle

    DIR/<trial>/<leg>_cycle<k>/bundle/      the exporter's bundle (musclespace.opensim)
    DIR/<trial>/<leg>_cycle<k>/config.toml  ready for ``musclespace run config.toml``

and DIR/prepare_report.json (inputs with sha256, leg -> plate mapping, heel strikes,
cycles, every check). Exit status: 0 all checks ok or warn; 4 when a check fails (the
bundles and the report are still written); 3 unreadable input; 2 command-line errors
(and an --out that is a non-empty folder without prepare_report.json); 1 opensim
missing.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import math
import re
import shutil
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

if __name__ == "__main__" and not __package__:
    # Run as a file (python .../musclespace/prepare.py): its folder, which holds the
    # musclespace.opensim package, must not shadow the real opensim package.
    _here = str(Path(__file__).resolve().parent)
    sys.path[:] = [p for p in sys.path if str(Path(p or ".").resolve()) != _here]

import numpy as np

REPORT = "prepare_report.json"
REPORT_FORMAT = "musclespace prepare report v1"
EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INPUT, EXIT_CHECK = 0, 1, 2, 3, 4

# Heel strike: the vertical force of a leg's plate(s) rising through this (N), the
# threshold the fixtures' gait cycles were cut with. "Carries load" means above it.
CONTACT_N = 20.0
# A crossing counts as a heel strike only if the force stays above the threshold for at
# least this long, after at least this long below it (s; a record that starts unloaded
# needs no minimum before): a spike or a brief dip of the force is no heel strike.
MIN_PHASE_S = 0.05
# The COP check samples the kinematics every COP_STEP_S seconds.
COP_STEP_S = 0.01
# external_loads.cop_distance: while a plate carries > 20 N, the largest horizontal
# (ground x-z) distance from its COP to the nearest origin of the foot bodies of the
# body it is applied to (talus, calcn, toes: the talus subtree), at the IK poses
# (unfiltered, every 10 ms). Measured on the addbiomechanics_layout fixture (Rajagopal
# foot: calcn origin at the heel, toes origin 0.18 m ahead; foot length about 0.25 m):
#   correct folder:               ExternalForce_1 on calcn_r 0.080 m, _2 on calcn_l 0.064 m
#   both plates on calcn_r:       _1 0.080 m, _2 (the left foot's plate) 0.548 m
#   plates swapped between feet:  _1 on calcn_l 0.526 m, _2 on calcn_r 0.548 m
# A COP on its own foot stays within about half a foot length (0.12 m) of the nearest
# of the three origins spread along the foot; a plate on the wrong foot puts its COP a
# step away from it in double support (0.5-0.7 m in walking). The limit 0.20 m is 2.5x
# the correct values and 2.6x below the faulty ones.
COP_LIMIT_M = 0.20
# contact.other_foot_coverage: the fraction of this leg's swing (inside the cycle) during
# which the other leg's plate carries > 20 N. In walking the other foot is in stance for
# the whole swing, so a correct trial gives 1; below this limit the check warns (the
# body lacks measured support there; the engine's pelvis-residual check judges how bad).
COVERAGE_LIMIT = 0.95
# A muscle belongs to a leg when some |moment arm| about the leg's hip, knee or ankle
# coordinates exceeds this in some frame (m; the exporter's and engine's threshold).
MUSCLE_TOL_M = 1e-5
LEGS = ("r", "l")
LEG_NAME = {"r": "right", "l": "left"}
_SIDE = re.compile(r"_(r|l)$", re.IGNORECASE)


class InputError(Exception):
    """Unreadable or unusable input: exit status 3, the message names the file."""


class UsageError(Exception):
    """Command-line problem: exit status 2."""


class MissingOpenSim(Exception):
    """The opensim package cannot be imported: exit status 1."""


def _load_exporter():
    """musclespace.opensim.export: the package's module, or (file run) loaded by path."""
    if __package__:
        return importlib.import_module(__package__ + ".opensim.export")
    path = Path(__file__).resolve().parent / "opensim" / "export.py"
    spec = importlib.util.spec_from_file_location("musclespace_opensim_export", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _engine_core():
    """The extension (musclespace._core), or None when it is not built/importable."""
    try:
        return importlib.import_module("musclespace._core")
    except ImportError:
        return None


def _import_opensim(verbose: bool):
    try:
        import opensim as osim
    except ImportError as e:
        raise MissingOpenSim(f"cannot import the opensim package ({e}); install it with "
                           "`pip install 'musclespace[opensim]'`") from None
    osim.Logger.removeFileSink()
    if not verbose:
        osim.Logger.setLevelString("error")  # hides e.g. the missing .vtp warnings
    return osim


def sha256(path: Path) -> str:
    return _load_exporter().sha256(path)


def _file_info(path: Path) -> dict:
    return {"path": str(path), "sha256": sha256(path)}


def check(name, status, value, limit, unit, message) -> dict:
    """One input check, in the shape the engine's checks have."""
    assert status in ("ok", "warn", "fail"), status
    f = lambda v: None if v is None else float(v)  # noqa: E731
    return {"name": name, "status": status, "value": f(value), "limit": f(limit),
            "unit": unit, "message": message}


# ---------------------------------------------------------------------------
# Readers
# ---------------------------------------------------------------------------

def read_table(path: Path, what: str):
    """An OpenSim text table (.mot/.sto: header lines, ``endheader``, a label line, rows).

    Returns (labels, data (rows x columns), header dict with lower-case keys)."""
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError as e:
        raise InputError(f"{what} {path}: cannot read it ({e.strerror or e})") from None
    stripped = [ln.strip() for ln in lines]
    if "endheader" not in stripped:
        raise InputError(f"{what} {path}: not an OpenSim .mot/.sto table (no 'endheader' line)")
    end = stripped.index("endheader")
    header = {}
    for ln in stripped[:end]:
        k, sep, v = ln.partition("=")
        if sep:
            header[k.strip().lower()] = v.strip()
    body = [ln for ln in lines[end + 1:] if ln.strip()]
    if not body:
        raise InputError(f"{what} {path}: no column labels after 'endheader'")
    labels = body[0].split("\t") if "\t" in body[0] else body[0].split()
    labels = [x.strip() for x in labels if x.strip()]
    rows = []
    for k, ln in enumerate(body[1:]):
        parts = ln.split()
        try:
            rows.append([float(x) for x in parts])
        except ValueError:
            raise InputError(f"{what} {path}: row {k + 1} after the labels is not numeric: "
                             f"{ln[:80]!r}") from None
        if len(parts) != len(labels):
            raise InputError(f"{what} {path}: row {k + 1} has {len(parts)} values for "
                             f"{len(labels)} labels")
    if len(rows) < 2:
        raise InputError(f"{what} {path}: fewer than two rows of data")
    if labels[0].lower() != "time":
        raise InputError(f"{what} {path}: the first column is {labels[0]!r}, not 'time'")
    data = np.array(rows)
    if not np.all(np.diff(data[:, 0]) > 0):
        raise InputError(f"{what} {path}: times are not increasing")
    return labels, data, header


def _text(el, tag):
    x = el.find(tag)
    return None if x is None or x.text is None else x.text.strip()


def read_external_loads(xml_path: Path) -> dict:
    """The ExternalForces of an ExternalLoads .xml and its <datafile> (resolved)."""
    try:
        root = ET.parse(xml_path).getroot()
    except OSError as e:
        raise InputError(f"external loads {xml_path}: cannot read it ({e.strerror or e})") from None
    except ET.ParseError as e:
        raise InputError(f"external loads {xml_path}: not valid XML ({e})") from None
    el = root if root.tag == "ExternalLoads" else root.find(".//ExternalLoads")
    if el is None:
        raise InputError(f"external loads {xml_path}: no <ExternalLoads> element")
    forces = []
    for ef in el.iter("ExternalForce"):
        disabled = (_text(ef, "isDisabled") or "false").lower() == "true"
        applies = (_text(ef, "appliesForce") or "true").lower() == "true"
        forces.append({
            "name": ef.get("name") or f"ExternalForce_{len(forces) + 1}",
            "enabled": applies and not disabled,
            "applied_to_body": _text(ef, "applied_to_body") or "",
            "force_expressed_in_body": _text(ef, "force_expressed_in_body") or "ground",
            "point_expressed_in_body": _text(ef, "point_expressed_in_body") or "ground",
            "force_identifier": _text(ef, "force_identifier") or "",
            "point_identifier": _text(ef, "point_identifier") or "",
            "torque_identifier": _text(ef, "torque_identifier") or "",
        })
    df = _text(el, "datafile")
    if not df or df == "Unassigned":
        raise InputError(f"external loads {xml_path}: no <datafile> naming the GRF file")
    data = Path(df)
    if not data.is_absolute():
        data = xml_path.parent / data
    if not data.is_file():
        raise InputError(f"external loads {xml_path}: its <datafile> {df!r} ({data}) does not exist")
    return {"forces": forces, "datafile": data.resolve()}


# ---------------------------------------------------------------------------
# Model
# ---------------------------------------------------------------------------

class ModelInfo:
    """What prepare needs from the model: the body tree, joints, coordinates, and
    body origins in ground at IK poses."""

    def __init__(self, osim, exp, path: Path):
        self.osim, self.exp, self.path = osim, exp, path
        try:
            self.model = osim.Model(str(path))
            self.state = self.model.initSystem()
        except Exception as e:  # OpenSim raises RuntimeError with its message
            raise InputError(f"model {path}: OpenSim cannot load it ({e})") from None
        m, s = self.model, self.state
        ground = m.getGround().getName()
        self.parent = {}  # body -> parent body (or ground)
        js = m.getJointSet()
        self.joints = {}  # joint -> its coordinate names
        for i in range(js.getSize()):
            j = js.get(i)
            self.joints[j.getName()] = [j.get_coordinates(k).getName() for k in range(j.numCoordinates())]
            self.parent[j.getChildFrame().findBaseFrame().getName()] = j.getParentFrame().findBaseFrame().getName()
        bs = m.getBodySet()
        self.bodies = {bs.get(i).getName(): bs.get(i) for i in range(bs.getSize())}
        self.ground = ground
        cs = m.getCoordinateSet()
        self.coords = [cs.get(i) for i in range(cs.getSize())]
        self.coord_names = [c.getName() for c in self.coords]
        self.locked = [bool(c.getLocked(s)) for c in self.coords]
        self.rotational = [int(c.getMotionType()) == 1 for c in self.coords]
        try:
            self.couplers, _ = exp.analyze_constraints(osim, m, s, self.coords, self.coord_names)
        except SystemExit as e:
            raise InputError(f"model {path}: {e.code}") from None
        self.locked_value = {j: float(self.coords[j].getValue(s))
                             for j in range(len(self.coords)) if self.locked[j]}
        self.defaults = [float(c.getDefaultValue()) for c in self.coords]

    def path_to_root(self, body: str) -> list[str]:
        out, b = [body], body
        while self.parent.get(b, self.ground) != self.ground and len(out) < 1000:
            b = self.parent[b]
            out.append(b)
        return out

    def leg_of(self, body: str) -> tuple[str | None, str]:
        """(leg 'r'/'l' or None, how it was found) for a body."""
        path = self.path_to_root(body)
        if len(path) >= 2:
            below_root = path[-2]
            mt = _SIDE.search(below_root)
            if mt:
                return mt.group(1).lower(), f"body tree: {body} is under {below_root}"
        mt = _SIDE.search(body)
        if mt:
            return mt.group(1).lower(), f"name suffix of {body}"
        return None, f"{body} is on no leg (path to the root: {' -> '.join(path)})"

    def children(self, body: str) -> list[str]:
        return [b for b, p in self.parent.items() if p == body]

    def subtree(self, body: str) -> list[str]:
        out, todo = [], [body]
        while todo:
            b = todo.pop(0)
            out.append(b)
            todo.extend(self.children(b))
        return out

    def foot_bodies(self, body: str) -> list[str]:
        """The foot of the body a plate is applied to: the subtree of its nearest ancestor
        (or itself) named talus*, else the body itself and its descendants."""
        for b in self.path_to_root(body):
            if b.lower().startswith("talus"):
                return self.subtree(b)
        return self.subtree(body)

    def joint_names(self, side: str) -> dict:
        """The leg's joints that exist in the JointSet: knee, hip, ankle, patellofemoral."""
        out = {}
        knee = next((j for j in (f"walker_knee_{side}", f"knee_{side}") if j in self.joints), None)
        for key, name in (("knee", knee), ("hip", f"hip_{side}"), ("ankle", f"ankle_{side}"),
                          ("patellofemoral", f"patellofemoral_{side}")):
            if name is not None and name in self.joints:
                out[key] = name
        return out

    def ik_poses(self, ik_labels, ik_data, in_degrees, times):
        """q (len(times) x n) from the IK file by linear interpolation: radians for the
        rotational coordinates (when the file is in degrees), locked coordinates at their
        locked value, dependent coordinates from their couplers, missing ones at default."""
        col = {}
        for k, lab in enumerate(ik_labels[1:], start=1):
            name, kind = self.exp._coord_label(lab)
            if kind == "value":
                col[name] = k
        n = len(self.coords)
        q = np.tile(np.array(self.defaults), (len(times), 1))
        for j, name in enumerate(self.coord_names):
            if name in col:
                v = np.interp(times, ik_data[:, 0], ik_data[:, col[name]])
                q[:, j] = np.deg2rad(v) if in_degrees and self.rotational[j] else v
        qd, qdd = np.zeros_like(q), np.zeros_like(q)
        self.exp.apply_constraints_to_kinematics(self.couplers, self.locked_value, q, qd, qdd)
        assert q.shape[1] == n
        return q

    def origins(self, q_row, bodies) -> dict:
        """Origins in ground (x, y, z) of the bodies at pose q_row."""
        s = self.state
        for j, c in enumerate(self.coords):
            if not self.locked[j]:
                c.setValue(s, float(q_row[j]), False)
        self.model.realizePosition(s)
        out = {}
        for b in bodies:
            p = self.bodies[b].getPositionInGround(s)
            out[b] = (p.get(0), p.get(1), p.get(2))
        return out


# ---------------------------------------------------------------------------
# Gait events
# ---------------------------------------------------------------------------

def crossings(t, f, thr):
    """Linearly interpolated times where f rises through thr (f[i] < thr <= f[i+1]) and
    falls (f[i] >= thr > f[i+1])."""
    a, b = f[:-1], f[1:]
    up = np.nonzero((a < thr) & (b >= thr))[0]
    dn = np.nonzero((a >= thr) & (b < thr))[0]

    def at(i):
        return float(t[i] + (thr - f[i]) / (f[i + 1] - f[i]) * (t[i + 1] - t[i]))

    return [(at(i), float(t[i + 1])) for i in up], [at(i) for i in dn]


def heel_strikes(t, f, thr=CONTACT_N, min_phase=MIN_PHASE_S):
    """Heel strikes: rising crossings of f through thr, after at least min_phase below
    (unless the record starts below) and followed by at least min_phase above (unless the
    record ends first).
    Returns [(interpolated time, time of the first sample at or above thr)]."""
    ups, downs = crossings(t, f, thr)
    out = []
    for tu, ts in ups:
        prev_down = max((d for d in downs if d < tu), default=None)
        next_down = min((d for d in downs if d > tu), default=None)
        if prev_down is not None and tu - prev_down < min_phase:
            continue
        if next_down is not None and next_down - tu < min_phase:
            continue
        out.append((tu, ts))
    return out


# ---------------------------------------------------------------------------
# One trial
# ---------------------------------------------------------------------------

def _plate_columns(plate, labels, grf_path):
    idx = {lab: k for k, lab in enumerate(labels)}
    out = {}
    for key, ident in (("force", plate["force_identifier"]), ("point", plate["point_identifier"])):
        if not ident:
            continue
        cols = [ident + a for a in "xyz"]
        missing = [c for c in cols if c not in idx]
        if missing:
            raise InputError(f"GRF file {grf_path}: no column(s) {missing} for {plate['name']}'s "
                             f"{key}_identifier {ident!r}")
        out[key] = [idx[c] for c in cols]
    if "force" not in out:
        raise InputError(f"{plate['name']}: no <force_identifier>")
    return out


def load_trial(name, ik_path: Path, xml_path: Path, mi: ModelInfo) -> dict:
    """Read and validate one trial's files (InputError on anything unusable)."""
    ik_labels, ik_data, ik_header = read_table(ik_path, "coordinates")
    in_degrees = ik_header.get("indegrees", "no").lower() == "yes"
    loads = read_external_loads(xml_path)
    grf_path = loads["datafile"]
    grf_labels, grf_data, _ = read_table(grf_path, "GRF file")
    plates = []
    for ef in loads["forces"]:
        if not ef["enabled"]:
            continue
        for key in ("force_expressed_in_body", "point_expressed_in_body"):
            if ef[key] != mi.ground:
                raise InputError(f"external loads {xml_path}: {ef['name']}'s {key} is "
                                 f"{ef[key]!r}; prepare reads forces and points expressed in "
                                 f"{mi.ground} only")
        if ef["applied_to_body"] not in mi.bodies:
            raise InputError(f"external loads {xml_path}: {ef['name']} is applied to "
                             f"{ef['applied_to_body']!r}, which is not a body of {mi.path}")
        leg, how = mi.leg_of(ef["applied_to_body"])
        plates.append({**ef, "leg": leg, "leg_found_by": how,
                       "_cols": _plate_columns(ef, grf_labels, grf_path)})
    return {
        "name": name, "ik_path": ik_path, "xml_path": xml_path, "grf_path": grf_path,
        "ik": (ik_labels, ik_data, in_degrees), "grf": (grf_labels, grf_data), "plates": plates,
        "n_disabled": sum(not ef["enabled"] for ef in loads["forces"]),
    }


def assignment_check(plates) -> dict:
    desc = ", ".join(f"{p['name']} on {p['applied_to_body']} (leg {p['leg'] or '?'})" for p in plates)
    by_body, by_leg = {}, {}
    for p in plates:
        by_body.setdefault(p["applied_to_body"], []).append(p["name"])
        if p["leg"]:
            by_leg.setdefault(p["leg"], []).append(p["name"])
    problems = [f"{' and '.join(v)} on one body, {b}" for b, v in by_body.items() if len(v) > 1]
    for g, v in by_leg.items():
        bodies = sorted({p["applied_to_body"] for p in plates if p["name"] in v})
        if len(v) > 1 and len(bodies) > 1:  # (one body: reported above)
            problems.append(f"{' and '.join(v)} on bodies of the {LEG_NAME[g]} leg "
                            f"({', '.join(bodies)})")
    if problems:
        return check("external_loads.assignment", "fail", len(plates), None, "force sets",
                     "several force sets on one foot: " + "; ".join(problems) + f" ({desc})")
    if not plates:
        return check("external_loads.assignment", "warn", 0, None, "force sets",
                     "no enabled ExternalForce: no plate to find gait cycles on")
    noleg = [p["name"] for p in plates if not p["leg"]]
    if noleg:
        return check("external_loads.assignment", "warn", len(plates), None, "force sets",
                     f"{', '.join(noleg)} on no leg ({desc})")
    return check("external_loads.assignment", "ok", len(plates), None, "force sets",
                 f"one force set per foot: {desc}")


def leg_force(trial, leg) -> np.ndarray:
    """Vertical (ground y) force of the plates of one leg, summed, at the GRF samples."""
    _, grf = trial["grf"]
    f = np.zeros(len(grf))
    for p in trial["plates"]:
        if p["leg"] == leg:
            f = f + grf[:, p["_cols"]["force"][1]]
    return f


def cop_checks(trial, mi: ModelInfo, limit) -> list[dict]:
    """external_loads.cop_distance, one per plate, over the trial's time range."""
    ik_labels, ik_data, in_degrees = trial["ik"]
    _, grf = trial["grf"]
    lo = max(ik_data[0, 0], grf[0, 0])
    hi = min(ik_data[-1, 0], grf[-1, 0])
    times = np.arange(lo, hi + 1e-9, COP_STEP_S)
    out = []
    q = None
    for p in trial["plates"]:
        label = f"{p['name']} on {p['applied_to_body']}"
        if "point" not in p["_cols"]:
            out.append(check("external_loads.cop_distance", "warn", None, limit, "m",
                             f"{label}: no <point_identifier>, the COP is not checked"))
            continue
        fy = np.interp(times, grf[:, 0], grf[:, p["_cols"]["force"][1]])
        loaded = fy > CONTACT_N
        if not loaded.any():
            out.append(check("external_loads.cop_distance", "warn", None, limit, "m",
                             f"{label}: never carries > {CONTACT_N:g} N in {lo:.4g}-{hi:.4g} s "
                             "(plate unused or zeroed)"))
            continue
        if q is None:
            q = mi.ik_poses(ik_labels, ik_data, in_degrees, times)
        px = np.interp(times, grf[:, 0], grf[:, p["_cols"]["point"][0]])
        pz = np.interp(times, grf[:, 0], grf[:, p["_cols"]["point"][2]])
        feet = mi.foot_bodies(p["applied_to_body"])
        dist = np.full(len(times), np.nan)
        for i in np.nonzero(loaded)[0]:
            o = mi.origins(q[i], feet)
            dist[i] = min(math.hypot(px[i] - x, pz[i] - z) for x, _, z in o.values())
        k = int(np.nanargmax(dist))
        worst = float(dist[k])
        status = "ok" if worst <= limit else "fail"
        out.append(check(
            "external_loads.cop_distance", status, worst, limit, "m",
            f"{label}: largest horizontal COP distance to the nearest origin of "
            f"{'/'.join(feet)} while it carries > {CONTACT_N:g} N: {worst:.3f} m at "
            f"t = {times[k]:.3f} s ({int(loaded.sum())} samples every {COP_STEP_S * 1000:g} ms"
            f"{'' if status == 'ok' else '; is the plate on the wrong foot?'})"))
    return out


def find_cycles(trial, margin) -> tuple[dict, list]:
    """Heel strikes per leg and the complete cycles (inside the IK and GRF ranges)."""
    _, ik, _ = trial["ik"]
    _, grf = trial["grf"]
    lo = max(ik[0, 0], grf[0, 0]) + margin
    hi = min(ik[-1, 0], grf[-1, 0]) - margin
    legs, cycles = {}, []
    for leg in LEGS:
        plates = [p["name"] for p in trial["plates"] if p["leg"] == leg]
        hs = heel_strikes(grf[:, 0], leg_force(trial, leg)) if plates else []
        legs[leg] = {
            "plates": plates,
            "heel_strikes": [{"t": tu, "first_sample_at_or_above_threshold": ts,
                              "in_range": bool(lo <= tu <= hi)} for tu, ts in hs],
        }
        inside = [tu for tu, _ in hs if lo <= tu <= hi]
        for k, (a, b) in enumerate(zip(inside, inside[1:]), start=1):
            cycles.append({"leg": leg, "index": k, "t0": a, "t1": b})
    return legs, cycles, (lo, hi)


def coverage_check(trial, cyc) -> dict:
    """contact.other_foot_coverage of one cycle (see COVERAGE_LIMIT)."""
    _, grf = trial["grf"]
    t = grf[:, 0]
    sel = (t >= cyc["t0"]) & (t <= cyc["t1"])
    other = "l" if cyc["leg"] == "r" else "r"
    swing = sel & (leg_force(trial, cyc["leg"]) <= CONTACT_N)
    name = "contact.other_foot_coverage"
    if not swing.any():
        return check(name, "warn", None, COVERAGE_LIMIT, "fraction",
                     f"the {LEG_NAME[cyc['leg']]} plate never drops to {CONTACT_N:g} N in the "
                     "cycle: no swing phase found")
    covered = swing & (leg_force(trial, other) > CONTACT_N)
    frac = float(covered.sum() / swing.sum())
    ts = t[swing]
    msg = (f"the {LEG_NAME[other]} plate carries > {CONTACT_N:g} N during {100 * frac:.0f} % of the "
           f"{LEG_NAME[cyc['leg']]} swing ({ts[0]:.3f}-{ts[-1]:.3f} s)")
    if frac >= COVERAGE_LIMIT:
        return check(name, "ok", frac, COVERAGE_LIMIT, "fraction", msg)
    if not any(p["leg"] == other for p in trial["plates"]):
        msg += f"; no plate is applied to the {LEG_NAME[other]} leg"
    return check(name, "warn", frac, COVERAGE_LIMIT, "fraction",
                 msg + ": the body weight is unsupported by measured loads there (large pelvis "
                       "residuals expected; the engine's residual check judges them)")


# ---------------------------------------------------------------------------
# Per cycle: export, config, engine checks
# ---------------------------------------------------------------------------

def leg_muscles(bundle: Path, mi: ModelInfo, side: str) -> list[str]:
    meta = json.loads((bundle / "meta.json").read_text())
    B = np.load(bundle / "B.npy")
    j = mi.joint_names(side)
    coords = [c for key in ("hip", "knee", "ankle") if key in j for c in mi.joints[j[key]]]
    rows = [meta["coord_names"].index(c) for c in coords if c in meta["coord_names"]]
    if not rows or B.size == 0:
        return []
    crossed = np.abs(B[:, rows, :]).max(axis=(0, 1)) > MUSCLE_TOL_M
    return [nm for nm, c in zip(meta["muscle_names"], crossed) if c]


def _toml_list(items, indent="    ") -> str:
    if len(items) <= 4:
        return "[" + ", ".join(json.dumps(x) for x in items) + "]"
    return "[\n" + "".join(f"{indent}{json.dumps(x)},\n" for x in items) + "]"


def write_config(path: Path, *, source: str, trial: str, cyc: dict, n_frames: int, cutoff,
                 muscles, reduce_joints, knee, seed: int):
    cut = f"low-pass filtered at {cutoff:g} Hz" if cutoff and cutoff > 0 else "not filtered"
    lines = [
        f"# Written by musclespace.prepare from {source}, trial {trial}:",
        f"# the {LEG_NAME[cyc['leg']]} leg's gait cycle {cyc['index']}, {cyc['t0']:.4f}-{cyc['t1']:.4f} s "
        f"(heel strike to heel strike,",
        f"# vertical GRF rising through {CONTACT_N:g} N), {n_frames} frames, coordinates {cut}.",
        f"# The {len(muscles)} muscles crossing the leg's hip, knee or ankle (|moment arm| > "
        f"{MUSCLE_TOL_M:g} m). Input checks:",
        "# ../../prepare_report.json and bundle/meta.json (input_checks). Run: musclespace run config.toml",
        "schema_version = 1",
        "",
        "[inputs]",
        'bundle = "bundle"',
        "",
        "[problem]",
        f"muscles = {_toml_list(muscles)}",
        "",
        "[sampling]",
        f"seed = {int(seed)}",
        "",
        "[reduce]",
        f"joints = {_toml_list(reduce_joints)}",
    ]
    if knee:
        lines += ["", "[joint_load]", f"joints = {_toml_list([knee])}"]
    path.write_text("\n".join(lines) + "\n")


def engine_checks(config: Path) -> list[dict]:
    """musclespace._core.input_checks(config): the engine's checks (root residuals, muscle
    capacity, reserves), without its copies of the ones recorded in meta.json."""
    core = _engine_core()
    if core is None or not hasattr(core, "input_checks"):
        # Without the engine the residual, capacity and reserve checks are not
        # made: never a silent pass.
        return [check("engine_checks", "fail", None, None, "",
                      "the engine's checks need the musclespace extension (musclespace._core), "
                      "which is not importable: pip install 'musclespace[opensim]'")]
    try:
        got = json.loads(core.input_checks(str(config)))
    except Exception as e:  # the engine's InputError/ConfigError: it cannot read our config
        return [check("engine_checks", "fail", None, None, "",
                      f"the engine cannot check {config}: {type(e).__name__}: {e}")]
    out = []
    for c in got:
        if c.get("source") == "bundle":
            continue  # the engine's copy of a check prepare recorded in meta.json
        d = {"name": str(c.get("name", "?")), "status": c.get("status", "fail"),
             "value": c.get("value"), "limit": c.get("limit"), "unit": c.get("unit", ""),
             "message": c.get("message", "")}
        if c.get("frames"):
            d["frames"] = c["frames"]
        if d["status"] not in ("ok", "warn", "fail"):
            d["message"] = f"(unknown status {d['status']!r}) " + d["message"]
            d["status"] = "fail"
        out.append(d)
    return out


# ---------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------

def parse_args(argv=None):
    p = argparse.ArgumentParser(
        prog="python -m musclespace.prepare",
        description=__doc__.split("Exit status:")[0].strip(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=(f"Exit status: 0 every check ok or warn; {EXIT_CHECK} a check failed (bundles and "
                f"report written); {EXIT_INPUT} unreadable input; {EXIT_USAGE} command-line error; "
                f"{EXIT_ERROR} opensim missing. Checks: external_loads.assignment, "
                "external_loads.cop_distance (per plate), gait_cycles, contact.other_foot_coverage "
                "(per cycle), export.self_checks, and the engine's (musclespace._core.input_checks)."),
    )
    p.add_argument("subject", nargs="?", help="AddBiomechanics subject folder (Models/, IK/, ID/)")
    p.add_argument("--out", required=True, help="output folder (created; an earlier prepare "
                   "output there is replaced; any other non-empty folder is refused)")
    g = p.add_argument_group("one trial from explicit files (instead of SUBJECT)")
    g.add_argument("--model", help="OpenSim model .osim")
    g.add_argument("--coords", help="IK coordinates .mot/.sto")
    g.add_argument("--external-loads", help="ExternalLoads .xml (its <datafile> names the GRF file, "
                   "relative to the .xml)")
    p.add_argument("--trial", help="trial name: with explicit files, the trial's name (default: the "
                   "coordinates file's stem); with SUBJECT, only this trial")
    p.add_argument("--n-frames", type=int, default=101, help="frames per cycle (default 101)")
    p.add_argument("--cutoff", type=float, default=6.0,
                   help="low-pass cutoff for the coordinates, Hz (default 6; <= 0 for none)")
    p.add_argument("--seed", type=int, default=1, help="[sampling] seed of the configs (default 1)")
    p.add_argument("--cop-limit", type=float, default=COP_LIMIT_M,
                   help=f"external_loads.cop_distance limit, m (default {COP_LIMIT_M:g})")
    p.add_argument("--edge-margin", type=float, default=0.0,
                   help="keep cycles this far inside the IK and GRF time ranges, s (default 0: "
                        "the exporter pads the coordinates by reflection before filtering)")
    p.add_argument("-v", "--verbose", action="store_true", help="OpenSim's warnings too")
    a = p.parse_args(argv)
    explicit = [a.model, a.coords, a.external_loads]
    if a.subject and any(explicit):
        p.error("give SUBJECT or --model/--coords/--external-loads, not both")
    if not a.subject and not all(explicit):
        p.error("give SUBJECT, or all of --model, --coords and --external-loads")
    if a.n_frames < 2:
        p.error("--n-frames must be at least 2")
    return a


def discover(a) -> tuple[Path, list[tuple[str, Path, Path]], str]:
    """(model, [(trial, ik, xml)], source description); InputError when unusable."""
    if not a.subject:
        for what, f in (("model", a.model), ("coordinates", a.coords), ("external loads", a.external_loads)):
            if not Path(f).is_file():
                raise InputError(f"{what} file {f} not found")
        coords = Path(a.coords).resolve()
        return (Path(a.model).resolve(), [(a.trial or coords.stem, coords, Path(a.external_loads).resolve())],
                str(coords.parent))
    sub = Path(a.subject).resolve()
    if not sub.is_dir():
        raise InputError(f"subject folder {a.subject} not found (or not a folder)")
    models = sorted((sub / "Models").glob("*.osim"))
    if len(models) != 1:
        raise InputError(f"subject folder {sub}: expected exactly one Models/*.osim, found "
                         f"{len(models)}" + (f" ({', '.join(m.name for m in models)})" if models else ""))
    iks = sorted((sub / "IK").glob("*_ik.mot"))
    trials = []
    for ik in iks:
        name = ik.name[:-len("_ik.mot")]
        if a.trial and name != a.trial:
            continue
        xml = sub / "ID" / f"{name}_external_forces.xml"
        if not xml.is_file():
            raise InputError(f"trial {name}: {xml} not found (the external loads of {ik})")
        trials.append((name, ik, xml))
    if not trials:
        raise InputError(f"subject folder {sub}: no IK/<trial>_ik.mot"
                         + (f" for trial {a.trial!r}" if a.trial else ""))
    return models[0], trials, str(sub)


def prepare_out(out: Path, inputs: list[Path]):
    if out.exists() or out.is_symlink():
        if not out.is_dir() or out.is_symlink():
            raise UsageError(f"--out {out} exists and is not a folder")
        if any(out.iterdir()) and not (out / REPORT).is_file():
            raise UsageError(f"--out {out} is a non-empty folder without {REPORT}: refusing to "
                             "replace it")
        for f in inputs:
            if out.resolve() in f.resolve().parents:
                raise UsageError(f"--out {out} holds the input {f}: refusing to replace it")
        shutil.rmtree(out)
    out.mkdir(parents=True)


def _fmt(v):
    return "-" if v is None else f"{v:.4g}"


def print_check(c):
    where = " ".join(x for x in (c.get("trial"), c.get("cycle")) if x)
    print(f"{c['status']:<4s} {c['name']}{' [' + where + ']' if where else ''}: value {_fmt(c['value'])}"
          f"{' ' + c['unit'] if c['unit'] and c['value'] is not None else ''}, limit {_fmt(c['limit'])}"
          f" - {c['message']}")


def run(a) -> int:
    t_start = time.time()
    exp = _load_exporter()
    model_path, trials_in, source = discover(a)
    out = Path(a.out).absolute()
    osim = _import_opensim(a.verbose)
    mi = ModelInfo(osim, exp, model_path)
    trials = [load_trial(name, ik, xml, mi) for name, ik, xml in trials_in]
    prepare_out(out, [model_path] + [x for t in trials for x in (t["ik_path"], t["xml_path"], t["grf_path"])])

    checks: list[dict] = []  # every check, with trial and cycle

    def add(c, trial=None, cycle=None, source="prepare"):
        checks.append({**c, "trial": trial, "cycle": cycle, "source": source})
        return c

    report_trials = []
    n_cycles = 0
    for tr in trials:
        tname = tr["name"]
        trial_checks = [add(assignment_check(tr["plates"]), tname)]
        trial_checks += [add(c, tname) for c in cop_checks(tr, mi, a.cop_limit)]
        legs, cycles, (lo, hi) = find_cycles(tr, a.edge_margin)
        desc = "; ".join(
            f"{g}: " + (", ".join(f"{h['t']:.4f}{'' if h['in_range'] else ' (out of range)'}"
                                 for h in legs[g]["heel_strikes"]) or "no heel strike")
            for g in LEGS)
        if cycles:
            trial_checks.append(add(check(
                "gait_cycles", "ok", len(cycles), None, "cycles",
                f"{len(cycles)} complete cycle(s) in {lo:.4f}-{hi:.4f} s: "
                + ", ".join(f"{c['leg']}_cycle{c['index']} {c['t0']:.4f}-{c['t1']:.4f} s" for c in cycles)
                + f" (heel strikes {desc})"), tname))
        else:
            trial_checks.append(add(check(
                "gait_cycles", "warn", 0, None, "cycles",
                f"no complete gait cycle on the plates in {lo:.4f}-{hi:.4f} s (heel strikes {desc}); "
                "trial skipped"), tname))
        cyc_out = []
        for cyc in cycles:
            cid = f"{cyc['leg']}_cycle{cyc['index']}"
            folder = out / tname / cid
            folder.mkdir(parents=True)
            cov = coverage_check(tr, cyc)
            py_checks = [{k: c[k] for k in ("name", "status", "value", "limit", "unit", "message")}
                         for c in trial_checks if c["name"] != "gait_cycles"] + [cov]
            add(cov, tname, cid)
            joints = [j for side in LEGS for j in mi.joint_names(side).values()]
            lj = mi.joint_names(cyc["leg"])
            argv = ["--model", str(model_path), "--coords", str(tr["ik_path"]),
                    "--external-loads", str(tr["xml_path"]), "--cutoff", repr(float(a.cutoff)),
                    "--t0", repr(cyc["t0"]), "--t1", repr(cyc["t1"]), "--n-frames", str(a.n_frames),
                    "--name", f"{tname}_{cid}", "--out", str(folder / "bundle")]
            if joints:
                argv += ["--joints", *joints]
            if not a.verbose:
                argv.append("-q")
            entry = {"id": cid, "leg": cyc["leg"], "index": cyc["index"], "t0": cyc["t0"],
                     "t1": cyc["t1"], "folder": str(folder), "n_frames": a.n_frames,
                     "cutoff_hz": a.cutoff if a.cutoff > 0 else None, "joints": joints}
            print(f"{tname} {cid}: {cyc['t0']:.4f}-{cyc['t1']:.4f} s, exporting {a.n_frames} frames ...",
                  flush=True)
            t0 = time.time()
            try:
                meta = exp.export(exp.parse_args(argv), extra_meta={"input_checks": py_checks})
            except exp.ExportCheckError as e:
                add(check("export.self_checks", "fail", None, None, "",
                          f"the exporter's self-checks failed, no bundle written: {e}"), tname, cid)
                entry.update(bundle=None, config=None)
                cyc_out.append(entry)
                continue
            except SystemExit as e:  # the exporter's message for unusable input
                raise InputError(f"trial {tname} {cid}: {e.code}") from None
            entry["export_s"] = round(time.time() - t0, 2)
            entry["com_height_m"] = meta["com_height_m"]
            bundle = folder / "bundle"
            muscles = leg_muscles(bundle, mi, cyc["leg"])
            reduce_joints = [lj[k] for k in ("knee", "hip", "ankle") if k in lj]
            config = folder / "config.toml"
            write_config(config, source=source, trial=tname, cyc=cyc, n_frames=a.n_frames,
                         cutoff=a.cutoff, muscles=muscles, reduce_joints=reduce_joints,
                         knee=lj.get("knee"), seed=a.seed)
            if not muscles:
                add(check("config.muscles", "fail", 0, None, "muscles",
                          f"no muscle crosses the {LEG_NAME[cyc['leg']]} hip, knee or ankle"), tname, cid)
            for c in engine_checks(config):
                add(c, tname, cid, source="engine")
            entry.update(bundle=str(bundle), config=str(config), muscles=len(muscles),
                         reduce_joints=reduce_joints, joint_load=[lj["knee"]] if "knee" in lj else [])
            cyc_out.append(entry)
            n_cycles += 1
        ik_labels, ik, in_deg = tr["ik"]
        report_trials.append({
            "name": tname,
            "inputs": {"ik": _file_info(tr["ik_path"]), "external_loads": _file_info(tr["xml_path"]),
                       "grf": _file_info(tr["grf_path"])},
            "time_range_s": {"ik": [float(ik[0, 0]), float(ik[-1, 0])],
                             "grf": [float(tr["grf"][1][0, 0]), float(tr["grf"][1][-1, 0])],
                             "cycles_within": [lo, hi]},
            "plates": [{k: v for k, v in p.items() if not k.startswith("_") and k != "enabled"}
                       for p in tr["plates"]],
            "disabled_force_sets": tr["n_disabled"],
            "legs": legs,
            "cycles": cyc_out,
        })
    if n_cycles == 0:
        add(check("gait_cycles", "fail", 0, None, "cycles",
                  "no complete gait cycle exported in any trial"))

    counts = {s: sum(c["status"] == s for c in checks) for s in ("ok", "warn", "fail")}
    code = EXIT_CHECK if counts["fail"] else EXIT_OK
    report = {
        "format": REPORT_FORMAT,
        "tool": "musclespace.prepare",
        "options": {"n_frames": a.n_frames, "cutoff_hz": a.cutoff if a.cutoff > 0 else None,
                    "seed": a.seed, "contact_threshold_n": CONTACT_N, "min_phase_s": MIN_PHASE_S,
                    "edge_margin_s": a.edge_margin, "cop_limit_m": a.cop_limit,
                    "cop_step_s": COP_STEP_S, "coverage_limit": COVERAGE_LIMIT,
                    "heel_strike": "vertical force of the leg's plate(s) rising through "
                                   f"{CONTACT_N:g} N, time interpolated linearly between samples"},
        "inputs": {"source": source, "model": _file_info(model_path)},
        "trials": report_trials,
        "checks": checks,
        "summary": {**counts, "cycles": n_cycles, "trials": len(trials), "exit_code": code,
                    "failed": [f"{c['name']} ({' '.join(x for x in (c['trial'], c['cycle']) if x) or 'all'})"
                               for c in checks if c["status"] == "fail"],
                    "seconds": round(time.time() - t_start, 1)},
    }
    (out / REPORT).write_text(json.dumps(report, indent=1) + "\n")
    for c in checks:
        print_check(c)
    print(f"prepare: {n_cycles} cycle(s) in {len(trials)} trial(s); {counts['ok']} ok, "
          f"{counts['warn']} warn, {counts['fail']} fail; report {out / REPORT}; exit {code}")
    return code


def main(argv=None) -> int:
    try:
        a = parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or a usage error (2)
        return e.code if isinstance(e.code, int) else EXIT_USAGE
    try:
        return run(a)
    except InputError as e:
        print(f"prepare: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except UsageError as e:
        print(f"prepare: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except MissingOpenSim as e:
        print(f"prepare: error: {e}", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
