"""Tests of tools/opensim_export on a model with coordinate couplers and locked coordinates
(the rajagopal2016_gait2392motion fixture), and of the exporter's failing self-checks.

Run with ``python3 -m pytest tests/tools -q`` or ``python3 tests/tools/test_export_constraints.py``.

The fixtures are read as in test_export.py (``$MUSCLESPACE_SHARED/fixtures`` or
``<repo>/../shared/fixtures``). Without a fixture or opensim the tests skip, except under
``CI=true``, where that is a failure. Nothing of a fixture is copied: the models that some
tests modify are written to a temporary folder and removed.

One export of 6 of the 21 fixture frames, all 8 joints (about 4 s), is shared by the tests.
"""
from __future__ import annotations

import atexit
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import test_export as base  # noqa: E402  (helpers: fixture lookup, exporter loading, report)

REPO = base.REPO
FIXTURE = "rajagopal2016_gait2392motion"
MODEL = "Rajagopal2016_knee_unclamped.osim"
COORDS = "subject01_walk1_Kinematics_rajagopal.sto"
GRF_XML = "subject01_walk1_grf.xml"
JOINTS = ["walker_knee_r", "hip_r", "ankle_r", "walker_knee_l", "hip_l", "ankle_l",
          "patellofemoral_r", "patellofemoral_l"]
# Frame subset: every 4th of the 21 fixture frames plus the last one. Frame 0 has the
# slight knee hyperextension (knee_angle_r = -0.00118 rad).
FRAMES = [0, 4, 8, 12, 16, 20]
# Times of rows of the fixture's InverseDynamicsTool output (opensim/id_tool.sto).
ID_TIMES = [0.7, 1.2, 1.8]
KNEES = {"knee_angle_r": "knee_angle_r_beta", "knee_angle_l": "knee_angle_l_beta"}
LOCKED = ["subtalar_angle_r", "mtp_angle_r", "subtalar_angle_l", "mtp_angle_l",
          "wrist_flex_r", "wrist_dev_r", "wrist_flex_l", "wrist_dev_l"]

_CACHE: dict = {}


def tmpdir() -> Path:
    if "tmp" not in _CACHE:
        tmp = Path(tempfile.mkdtemp(prefix="opensim_export_constraints_test_"))
        atexit.register(shutil.rmtree, tmp, True)
        _CACHE["tmp"] = tmp
    return _CACHE["tmp"]


def inputs(fx: Path) -> list[str]:
    o = fx / "opensim"
    return ["--model", str(o / MODEL), "--coords", str(o / COORDS),
            "--external-loads", str(o / GRF_XML), "--cutoff", "-1"]


def times_args(times) -> list[str]:
    return ["--times", *[repr(float(t)) for t in times]]


def exported():
    """One export of FRAMES with all joints and --opensim-sto; returns (out dir, fixture dir)."""
    fx = base.fixture_dir(FIXTURE)
    base.require_opensim()
    if "out" not in _CACHE:
        out = tmpdir() / "bundle"
        times = np.load(fx / "bundle" / "times.npy")[FRAMES]
        argv = [*inputs(fx), *times_args(times), "--joints", *JOINTS, "--opensim-sto",
                "--name", FIXTURE, "--quiet", "--out", str(out)]
        t0 = time.time()
        exp = base.load_exporter()
        exp.export(exp.parse_args(argv))
        _CACHE["seconds"] = time.time() - t0
        _CACHE["out"] = out
    return _CACHE["out"], fx


def names(meta):
    return {c: j for j, c in enumerate(meta["coord_names"])}


# ---------------------------------------------------------------------------


def test_reproduces_fixture_bundle():
    out, fx = exported()
    b = fx / "bundle"
    assert base.load(out, "times").tolist() == base.load(b, "times")[FRAMES].tolist()
    print(f"\n  export of {len(FRAMES)} frames, {len(JOINTS)} joints: {_CACHE['seconds']:.2f} s")
    for name, tol in base.ARRAY_TOLS.items():
        mine, ref = base.load(out, name), base.load(b, name)[FRAMES]
        assert mine.shape == ref.shape, (name, mine.shape, ref.shape)
        assert mine.dtype == np.float64 and mine.flags["C_CONTIGUOUS"]
        base.report(name, float(np.abs(mine - ref).max()), tol)
    base.report("Fmax", float(np.abs(base.load(out, "Fmax") - base.load(b, "Fmax")).max()), 0.0)


def test_meta_matches_fixture():
    out, fx = exported()
    mine = json.loads((out / "meta.json").read_text())
    ref = json.loads((fx / "bundle" / "meta.json").read_text())
    for key in ("coord_names", "coord_motion_type", "coord_is_root", "coord_locked",
                "coord_constrained", "coords_missing_in_motion", "muscle_dofs", "muscle_dof_names",
                "muscle_names", "muscle_class", "other_model_actuators_zeroed",
                "tau_projected_onto_independent_coords", "ignored_constraints", "gravity",
                "n_coords", "n_muscles", "n_joints"):
        assert mine[key] == ref[key], key
    assert mine["tau_projected_onto_independent_coords"] is True
    assert mine["muscle_dofs"] == [6, 7, 8, 9, 11, 14, 15, 16, 17, 19]
    keys = ("independent", "dependent", "scale")
    assert [{k: c[k] for k in keys} for c in mine["coupler_constraints"]] == ref["coupler_constraints"]
    assert [c["function"] for c in mine["coupler_constraints"]] == ["LinearFunction"] * 2
    assert len(mine["joints"]) == len(ref["joints"])
    for a, r in zip(mine["joints"], ref["joints"]):
        assert {k: a[k] for k in ("joint", "child_body", "parent_body")} == \
               {k: r[k] for k in ("joint", "child_body", "parent_body")}
        assert np.abs(np.subtract(a["point_in_child_body"], r["point_in_child_body"])).max() < 1e-12
    assert abs(mine["body_mass_kg"] - ref["body_mass_kg"]) < 1e-9
    assert mine["times"] == [ref["times"][i] for i in FRAMES]
    assert mine["static_optimization"]["reserves"] == ref["static_optimization"]["reserves"]
    v = mine["validation"]
    for check, tol in v["tolerances"].items():
        print(f"  {check:<32s} {v[check]:.3e}  (tol {tol:g})")
        assert v[check] <= tol, check
    assert v["constraint_position_error_max"] == 0.0
    assert v["constraint_velocity_error_max"] == 0.0


def test_constrained_rows():
    """Betas follow the knees (q, qdot, qddot), locked coordinates sit at 0, and tau on the
    knees is the unprojected ID plus the beta's (scale 1, f' = 1) while the beta rows stay raw."""
    out, _ = exported()
    meta = json.loads((out / "meta.json").read_text())
    ix = names(meta)
    q, qd, qdd = (base.load(out, k) for k in ("q", "qdot", "qddot"))
    for knee, beta in KNEES.items():
        for a in (q, qd, qdd):
            assert np.array_equal(a[:, ix[beta]], a[:, ix[knee]]), beta
    for c in LOCKED:
        for a in (q, qd, qdd):
            assert not a[:, ix[c]].any(), c
    tau = base.load(out, "tau")
    ident = base.read_sto(out / "opensim" / f"{FIXTURE}_id.sto")
    labels = id_labels(out / "opensim" / f"{FIXTURE}_id.sto")
    raw = {lab.rsplit("_", 1)[0]: ident[:, k] for k, lab in enumerate(labels) if k}
    assert f"{next(iter(KNEES.values()))}_force" in labels  # coupled -> _force, as the ID tool
    err = 0.0
    for c, j in ix.items():
        want = raw[c] + (raw[KNEES[c]] if c in KNEES else 0.0)
        err = max(err, float(np.abs(tau[:, j] - want).max()))
    base.report("tau vs projected ID .sto", err, 1e-12)  # the .sto has 16 decimals
    assert np.abs(tau[:, ix["knee_angle_r"]] - raw["knee_angle_r"]).max() > 1e-3  # projected


def id_labels(path: Path) -> list[str]:
    lines = path.read_text().splitlines()
    return lines[[ln.strip() for ln in lines].index("endheader") + 1].split("\t")


def test_static_optimization_and_joint_reaction_consistent():
    """With OpenSim's SO forces: B F - tau on the muscle DoFs and f0 + G F vs OpenSim
    JointReaction stay within the fixture README's tolerance (0.5 N*m, 0.5 N)."""
    out, fx = exported()
    b = fx / "bundle"
    meta = json.loads((out / "meta.json").read_text())
    d = meta["muscle_dofs"]
    F = base.load(b, "so_force")[FRAMES]
    B, tau = base.load(out, "B"), base.load(out, "tau")
    resid = np.einsum("tnm,tm->tn", B, F)[:, d] - tau[:, d]
    base.report("SO equilibrium B F - tau (muscle DoFs)", float(np.abs(resid).max()), 0.5)
    r = base.load(out, "reaction_f0") + np.einsum("tjkm,tm->tjk", base.load(out, "reaction_G"), F)
    jr = base.load(b, "so_jr_opensim")[FRAMES]
    base.report("f0 + G F vs JointReaction, force", float(np.abs(r - jr)[..., :3].max()), 0.5)
    base.report("f0 + G F vs JointReaction, moment", float(np.abs(r - jr)[..., 3:].max()), 0.5)


def test_opensim_sto_matches_muscle_analysis():
    out, fx = exported()
    ma = fx / "opensim" / "muscle_analysis"
    files = sorted(ma.glob("*_MuscleAnalysis_MomentArm_*.sto"))
    assert len(files) == 10
    worst = 0.0
    for f in files:
        coord = f.name.split("_MomentArm_")[1][:-4]
        ref = base.read_sto(f)[FRAMES]
        mine = base.read_sto(out / "opensim" / f"{FIXTURE}_MuscleAnalysis_MomentArm_{coord}.sto")
        assert mine.shape == ref.shape
        worst = max(worst, float(np.abs(mine - ref).max()))
    # MuscleAnalysis wrote 10 decimals and assembled the coupled model (README: 1.35e-10 m).
    base.report("MomentArm .sto vs MuscleAnalysis", worst, 1e-9)


def test_id_sto_matches_inverse_dynamics_tool():
    """The unprojected ID at rows of the fixture's InverseDynamicsTool run (betas supplied)."""
    fx = base.fixture_dir(FIXTURE)
    base.require_opensim()
    out = tmpdir() / "id_only"
    exp = base.load_exporter()
    exp.export(exp.parse_args([*inputs(fx), *times_args(ID_TIMES), "--opensim-sto", "--quiet",
                               "--name", "idcheck", "--out", str(out)]))
    tool_path = fx / "opensim" / "id_tool.sto"
    tool, tool_labels = base.read_sto(tool_path), id_labels(tool_path)
    rows = [int(np.argmin(np.abs(tool[:, 0] - t))) for t in ID_TIMES]
    assert np.abs(tool[rows, 0] - ID_TIMES).max() < 1e-12
    mine, labels = base.read_sto(out / "opensim" / "idcheck_id.sto"), id_labels(out / "opensim" / "idcheck_id.sto")
    assert labels == tool_labels
    base.report("ID .sto vs InverseDynamicsTool", float(np.abs(mine[:, 1:] - tool[rows, 1:]).max()), 1e-6)
    v = json.loads((out / "meta.json").read_text())["validation"]
    assert v["B_vs_unit_force_ID_max_abs"] is None  # no unit-force solves without --joints
    assert v["udot_error_max"] <= v["tolerances"]["udot_error_max"]  # the F = 0 check always runs


def test_failing_check_exits_nonzero_and_writes_nothing():
    """An artificially tiny tolerance: exit status 3, the message names the check, its value
    and tolerance, and nothing is left under --out or beside it."""
    fx = base.fixture_dir(FIXTURE)
    base.require_opensim()
    parent = tmpdir() / "failing"
    parent.mkdir()
    out = parent / "bundle"
    cmd = [sys.executable, "-m", "tools.opensim_export", *inputs(fx), "--times", "0.6183",
           "--joints", "walker_knee_r", "--tol", "udot_error_max=1e-300", "-q", "--out", str(out)]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    print(r.stderr.strip())
    assert r.returncode == 3, (r.returncode, r.stdout, r.stderr)
    assert "self-check udot_error_max = " in r.stderr and "tolerance 1e-300" in r.stderr, r.stderr
    assert "B_vs_unit_force_ID_max_abs" not in r.stderr  # that one passed
    assert not out.exists() and list(parent.iterdir()) == []

    # An earlier bundle under --out is left as it was.
    out.mkdir()
    (out / "meta.json").write_text("{}\n")
    (out / "old.npy").write_bytes(b"old")
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 3, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["meta.json", "old.npy"]
    assert (out / "meta.json").read_text() == "{}\n"
    assert [p.name for p in parent.iterdir()] == ["bundle"]


def test_unhandled_constraints_fail_the_checks():
    """The old behaviour (couplers and locks ignored in the kinematics) must not pass: the
    checks catch it (udot error ~60 rad/s^2, coupler position error = the knee angle)."""
    fx = base.fixture_dir(FIXTURE)
    base.require_opensim()
    exp = base.load_exporter()  # a private copy of the module: patching it affects no other test

    def no_constraints(couplers, locked_value, q, qd, qdd):
        return np.zeros((q.shape[0], len(couplers)))

    exp.apply_constraints_to_kinematics = no_constraints
    out = tmpdir() / "unhandled"
    args = exp.parse_args([*inputs(fx), "--times", "0.8653", "--check-unit-forces", "-q",
                           "--out", str(out)])
    try:
        exp.export(args)
    except exp.ExportCheckError as e:
        msg = str(e)
    else:
        raise AssertionError("the export passed its self-checks")
    print(msg)
    for check in ("udot_error_max", "constraint_position_error_max",
                  "constraint_velocity_error_max", "B_vs_unit_force_ID_max_abs"):
        assert f"self-check {check} = " in msg, check
    assert not out.exists()


def _model_with_constraint(enforced: bool) -> Path:
    """gait10dof18musc's model plus a PointConstraint at the back joint (satisfied at any
    pose, so the model assembles), written to the temporary folder."""
    import opensim as osim

    fx = base.fixture_dir(base.FIXTURE)
    model = osim.Model(str(fx / "opensim" / "subject01.osim"))
    model.initSystem()  # the frames' transforms are known only once connected
    back = model.getJointSet().get("back")
    pf, cf = back.getParentFrame(), back.getChildFrame()
    body = osim.PhysicalFrame.safeDownCast
    xp, xc = pf.findTransformInBaseFrame(), cf.findTransformInBaseFrame()  # keep them alive
    c = osim.PointConstraint(body(pf.findBaseFrame()), osim.Vec3(xp.p()),
                             body(cf.findBaseFrame()), osim.Vec3(xc.p()))
    c.setName("extra_point_constraint")
    c.set_isEnforced(enforced)
    model.addConstraint(c)
    model.finalizeConnections()
    path = tmpdir() / f"with_constraint_{'on' if enforced else 'off'}.osim"
    model.printToXML(str(path))
    return path


def _gait10dof_argv(model: Path, out: Path) -> list[str]:
    o = base.fixture_dir(base.FIXTURE) / "opensim"
    return ["--model", str(model), "--coords", str(o / "subject01_walk_IK.mot"),
            "--external-loads", str(o / "subject01_walk_grf.xml"), "--cutoff", "6",
            "--times", "1.0", "--joints", "knee_r", "-q", "--out", str(out)]


def test_unsupported_constraint_is_an_error_and_a_disabled_one_is_ignored():
    base.fixture_dir(base.FIXTURE)
    base.require_opensim()
    out = tmpdir() / "pointconstraint"
    r = subprocess.run([sys.executable, "-m", "tools.opensim_export",
                        *_gait10dof_argv(_model_with_constraint(True), out)],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode != 0
    assert "extra_point_constraint" in r.stderr and "not supported" in r.stderr, r.stderr
    assert not out.exists()

    exp = base.load_exporter()
    meta = exp.export(exp.parse_args(_gait10dof_argv(_model_with_constraint(False), out)))
    assert meta["ignored_constraints"] == ["extra_point_constraint"]
    assert meta["coupler_constraints"] == [] and meta["tau_projected_onto_independent_coords"] is False
    assert json.loads((out / "meta.json").read_text())["ignored_constraints"] == ["extra_point_constraint"]


def test_replaces_an_earlier_bundle():
    """A passing export replaces the whole directory of an earlier bundle (no stale files),
    and refuses to replace a non-empty directory that is not a bundle."""
    base.fixture_dir(base.FIXTURE)
    base.require_opensim()
    model = base.fixture_dir(base.FIXTURE) / "opensim" / "subject01.osim"
    out = tmpdir() / "replace"
    out.mkdir()
    (out / "meta.json").write_text("{}\n")
    (out / "stale.npy").write_bytes(b"stale")
    exp = base.load_exporter()
    exp.export(exp.parse_args(_gait10dof_argv(model, out)))
    assert not (out / "stale.npy").exists() and (out / "B.npy").is_file()
    assert json.loads((out / "meta.json").read_text())["n_frames"] == 1
    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~umask  # not mkdtemp's 0700
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(".")] == []

    other = tmpdir() / "not_a_bundle"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    try:
        exp.export(exp.parse_args(_gait10dof_argv(model, other)))
    except SystemExit as e:
        assert "refusing to replace" in str(e)
    else:
        raise AssertionError("replaced a directory that is not a bundle")
    assert [p.name for p in other.iterdir()] == ["notes.txt"]


if __name__ == "__main__":
    sys.exit(base._main(dict(globals())))
