"""Tests of tools/opensim_export against the gait10dof18musc_walk fixture.

Run with ``python3 -m pytest tests/tools -q`` or ``python3 tests/tools/test_export.py``.

The fixture is found by ``tests/shared_fixtures.py`` (``$MUSCLESPACE_SHARED/fixtures`` or
``<repo>/../shared/fixtures``).
Without it, or without the ``opensim`` package, the tests skip, except under ``CI=true``,
where a missing fixture or a missing opensim is a failure.

One export of a subset of the fixture frames (16 of 101, all 6 joints) is shared
by the tests; it takes a few seconds.
"""
from __future__ import annotations

import atexit
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests"))
import shared_fixtures  # noqa: E402  (the one fixture lookup)

FIXTURE = "gait10dof18musc_walk"
JOINTS = ["knee_r", "hip_r", "ankle_r", "knee_l", "hip_l", "ankle_l"]
# Frame subset: every 7th fixture frame plus the last one.
FRAMES = list(range(0, 101, 7)) + [100]
# Max abs difference allowed between an exported array and the fixture bundle's
# (test_export_constraints.py uses the same).
ARRAY_TOLS = {"q": 1e-12, "qdot": 1e-10, "qddot": 1e-8, "B": 1e-10, "lmt": 1e-10,
              "tau": 1e-6, "reaction_f0": 1e-6, "reaction_G": 1e-9}

_PLAIN = False  # True when run as a script (no pytest)


class Skip(Exception):
    pass


def skip(msg: str):
    if _PLAIN:
        raise Skip(msg)
    import pytest

    pytest.skip(msg)


def under_ci() -> bool:
    return shared_fixtures.under_ci()


def fixture_dir(name: str = FIXTURE) -> Path:
    """The fixture folder; skips without it, except under CI=true, where it fails."""
    return shared_fixtures.fixture(name, skip)


def require_opensim():
    try:
        import opensim

        opensim.Logger.removeFileSink()  # no ./opensim.log
    except Exception as e:  # ImportError or a missing shared library
        msg = f"cannot import opensim ({e}); pip install -r tools/requirements.txt"
        if under_ci():
            raise AssertionError("CI=true: " + msg)
        print("SKIP: " + msg)
        skip(msg)


EXPORTER = REPO / "python" / "pysrc" / "musclespace" / "opensim" / "export.py"


def load_exporter():
    """The exporter (musclespace.opensim.export), loaded by path as a private module: it
    needs neither the built extension nor an installed wheel."""
    path = EXPORTER
    spec = importlib.util.spec_from_file_location("opensim_export_under_test", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_CACHE: dict = {}


def exported():
    """Run the exporter once on the fixture's inputs; return (out dir, fixture dir, timing)."""
    fx = fixture_dir()
    require_opensim()
    if "out" in _CACHE:
        return _CACHE["out"], fx
    tmp = Path(tempfile.mkdtemp(prefix="opensim_export_test_"))
    _CACHE["tmp"] = tmp
    atexit.register(shutil.rmtree, tmp, True)
    times = np.load(fx / "bundle" / "times.npy")[FRAMES]
    measured = tmp / "measured.csv"
    mt = np.linspace(0.5, 2.0, 31)
    np.savetxt(measured, np.c_[mt, 1000 + 500 * np.sin(mt)], delimiter=",",
               header="time,force", comments="")
    os_dir = fx / "opensim"
    out = tmp / "bundle"
    argv = [
        "--model", str(os_dir / "subject01.osim"),
        "--coords", str(os_dir / "subject01_walk_IK.mot"),
        "--external-loads", str(os_dir / "subject01_walk_grf.xml"),
        "--cutoff", "6",
        "--times", *[repr(float(t)) for t in times],
        "--joints", *JOINTS,
        "--measured-force", str(measured), "--measured-force-joint", "knee_r",
        "--opensim-sto", "--name", "gait10dof18musc_walk", "--quiet",
        "--out", str(out),
    ]
    t0 = time.time()
    exp = load_exporter()
    exp.export(exp.parse_args(argv))
    _CACHE["seconds"] = time.time() - t0
    _CACHE["out"] = out
    _CACHE["measured"] = (mt, 1000 + 500 * np.sin(mt))
    return out, fx


def load(d: Path, name: str) -> np.ndarray:
    return np.load(d / f"{name}.npy")


def report(label: str, value: float, tol: float):
    print(f"  {label:<34s} max abs diff {value:.3e}  (tol {tol:g})")
    assert value <= tol, f"{label}: {value} > {tol}"


# ---------------------------------------------------------------------------


def test_cli_help():
    for cmd in ([sys.executable, "-m", "tools.opensim_export", "--help"],
                [sys.executable, str(REPO / "tools" / "opensim_export" / "export.py"), "--help"]):
        r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        for opt in ("--model", "--coords", "--external-loads", "--cutoff", "--joints",
                    "--measured-force", "--n-frames", "--stride"):
            assert opt in r.stdout, opt


def test_reproduces_fixture_bundle():
    out, fx = exported()
    b = fx / "bundle"
    assert load(out, "times").tolist() == load(b, "times")[FRAMES].tolist()
    tols = ARRAY_TOLS
    print(f"\n  export of {len(FRAMES)} frames, {len(JOINTS)} joints: {_CACHE['seconds']:.2f} s")
    for name, tol in tols.items():
        mine, ref = load(out, name), load(b, name)[FRAMES]
        assert mine.shape == ref.shape, (name, mine.shape, ref.shape)
        assert mine.dtype == np.float64 and mine.flags["C_CONTIGUOUS"]
        report(name, float(np.abs(mine - ref).max()), tol)
    report("Fmax", float(np.abs(load(out, "Fmax") - load(b, "Fmax")).max()), 0.0)


def test_affine_maps_reproduce_opensim_joint_reaction():
    out, fx = exported()
    b = fx / "bundle"
    f0, G = load(out, "reaction_f0"), load(out, "reaction_G")
    F_so = load(b, "so_force")[FRAMES]
    jr = load(b, "so_jr_opensim")[FRAMES]
    r = f0 + np.einsum("tjkm,tm->tjk", G, F_so)
    err_f = np.abs(r[..., :3] - jr[..., :3]).max(axis=2)  # (T, J)
    err_m = np.abs(r[..., 3:] - jr[..., 3:]).max(axis=2)
    for k, j in enumerate(JOINTS):
        print(f"  {j:<8s} force max err {err_f[:, k].max():.3e} N, moment {err_m[:, k].max():.3e} N*m"
              f" (peak |F| {np.linalg.norm(jr[:, k, :3], axis=1).max():.0f} N)")
    assert (err_f <= 1.0).all(), err_f
    assert (err_m <= 1.0).all(), err_m


def test_meta_matches_fixture():
    out, fx = exported()
    mine = json.loads((out / "meta.json").read_text())
    ref = json.loads((fx / "bundle" / "meta.json").read_text())
    for key in ("coord_names", "coord_motion_type", "coord_is_root", "coord_locked",
                "coord_constrained", "muscle_dofs", "muscle_dof_names", "muscle_names",
                "muscle_class", "joints", "gravity", "n_coords", "n_muscles", "n_joints"):
        assert mine[key] == ref[key], key
    assert abs(mine["body_mass_kg"] - ref["body_mass_kg"]) < 1e-9
    assert mine["times"] == [ref["times"][i] for i in FRAMES]
    assert mine["static_optimization"]["reserves"] == ref["static_optimization"]["reserves"]
    assert mine["validation"]["udot_error_max"] < 1e-9
    assert "input_checks" not in mine and "com_height_m" not in mine  # only with extra_meta
    assert mine["validation"]["B_vs_unit_force_ID_max_abs"] < 1e-9
    for name in ref["arrays"]:
        if not name.startswith("so_"):
            assert (out / name).is_file(), name


def test_opensim_sto_matches_muscle_analysis():
    out, fx = exported()
    ma = fx / "opensim" / "muscle_analysis"
    worst = 0.0
    files = sorted(ma.glob("*_MuscleAnalysis_MomentArm_*.sto"))
    assert files
    for f in files:
        coord = f.name.split("_MomentArm_")[1][:-4]
        ref = read_sto(f)[FRAMES]
        mine = read_sto(out / "opensim" / f"gait10dof18musc_walk_MuscleAnalysis_MomentArm_{coord}.sto")
        assert mine.shape == ref.shape
        worst = max(worst, float(np.abs(mine - ref).max()))
    report("MomentArm .sto vs MuscleAnalysis", worst, 1e-12)
    ident = read_sto(out / "opensim" / "gait10dof18musc_walk_id.sto")
    assert ident.shape == (len(FRAMES), 11)


def test_measured_force_resampled():
    out, _ = exported()
    mt, mf = _CACHE["measured"]
    times = load(out, "times")
    report("measured_force vs np.interp", float(np.abs(load(out, "measured_force")
                                                        - np.interp(times, mt, mf)).max()), 1e-12)


def read_sto(path: Path) -> np.ndarray:
    lines = path.read_text().splitlines()
    start = [ln.strip() for ln in lines].index("endheader") + 2
    return np.array([[float(x) for x in ln.split()] for ln in lines[start:] if ln.strip()])


def _main(namespace=None) -> int:
    """Run the test_* functions of namespace (default: this module) without pytest."""
    global _PLAIN
    _PLAIN = True
    tests = [(k, v) for k, v in (namespace or globals()).items()
             if k.startswith("test_") and callable(v)]
    passed = failed = skipped = 0
    t0 = time.time()
    for name, fn in tests:
        print(f"{name}")
        try:
            fn()
        except Skip as e:
            skipped += 1
            print(f"  SKIP: {e}")
        except Exception as e:  # noqa: BLE001
            failed += 1
            import traceback

            traceback.print_exc()
            print(f"  FAILED: {e!r}")
        else:
            passed += 1
    print(f"({time.time() - t0:.1f} s)")
    print(f"{passed} passed, {failed} failed, {skipped} skipped")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(_main())
