"""Tests of ``python -m musclespace.prepare`` on the ``addbiomechanics_layout/subject01``
fixture and on faulty copies of it, against the package as a user installs it: test.sh
installs the built wheel with its ``[opensim]`` extra into a fresh venv and runs this file
there (the engine's checks come from the wheel's extension), with the CLI's release binary
(MUSCLESPACE_BIN, default target/release) for the end-to-end run.

The fixture is found by ``tests/shared_fixtures.py``; without it the tests skip, except
under ``CI=true``, where that is a failure. Exports use few frames (``--n-frames``) except
the end-to-end test (the default 101).

Variants (copies in tmp_path; nothing is written next to the fixture):
  (a) both plates on one foot: ExternalForce_2 applied to calcn_r instead of calcn_l;
  (b) plates swapped between the feet;
  (c) the left foot's plate zeroed (its 1_ground_force_* columns set to 0).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests"))
import shared_fixtures  # noqa: E402  (the one fixture lookup)

PYSRC = REPO / "python" / "pysrc"
BIN = Path(os.environ.get("MUSCLESPACE_BIN", REPO / "target/release/musclespace"))
SUBJECT = "addbiomechanics_layout/subject01"
# The fixture's right-leg cycle (first samples at or above 20 N; README of the fixture).
RIGHT_CYCLE = (0.6183, 1.8533)
TIME_TOL = 0.020  # s


def subject() -> Path:
    return shared_fixtures.fixture(SUBJECT, pytest.skip)


def require_opensim():
    try:
        import opensim

        opensim.Logger.removeFileSink()
    except Exception as e:  # ImportError or a missing shared library
        msg = f"cannot import opensim ({e}); pip install -r tools/requirements.txt"
        if shared_fixtures.under_ci():
            raise AssertionError("CI=true: " + msg)
        pytest.skip(msg)


def load_prepare():
    """The installed package's prepare (the wheel, not python/pysrc)."""
    import musclespace.prepare as mod

    assert PYSRC not in Path(mod.__file__).resolve().parents, mod.__file__
    return mod


def run_prepare(argv, capsys):
    """prepare's main in this process: (exit code, report or None, stdout, stderr)."""
    code = load_prepare().main([str(a) for a in argv])
    cap = capsys.readouterr()
    i = list(map(str, argv)).index("--out")
    rep = Path(argv[i + 1]) / "prepare_report.json"
    return code, (json.loads(rep.read_text()) if rep.is_file() else None), cap.out, cap.err


def checks(report, name=None, source="prepare"):
    return [c for c in report["checks"] if (name is None or c["name"] == name)
            and (source is None or c["source"] == source)]


def copy_subject(dst: Path) -> Path:
    # copyfile: writable copies (the fixture files are read-only).
    shutil.copytree(subject(), dst, copy_function=shutil.copyfile)
    return dst


def set_body(xml: Path, force: str, body: str):
    text = xml.read_text()
    i = text.index(f'<ExternalForce name="{force}">')
    j = text.index("</ExternalForce>", i)
    block = text[i:j]
    start = block.index("<applied_to_body>")
    end = block.index("</applied_to_body>") + len("</applied_to_body>")
    xml.write_text(text[:i] + block[:start] + f"<applied_to_body> {body} </applied_to_body>"
                   + block[end:] + text[j:])


def zero_columns(grf: Path, prefix: str):
    lines = grf.read_text().splitlines(keepends=True)
    k = [ln.strip() for ln in lines].index("endheader")
    labels = [x.strip() for x in lines[k + 1].split("\t")]
    cols = [i for i, lab in enumerate(labels) if lab.startswith(prefix)]
    assert len(cols) == 6, labels
    out = lines[:k + 2]
    for ln in lines[k + 2:]:
        parts = ln.rstrip("\n").split("\t")
        for i in cols:
            parts[i] = "0"
        out.append("\t".join(parts) + "\n")
    grf.write_text("".join(out))


@pytest.fixture(scope="module")
def correct(tmp_path_factory):
    """prepare on the fixture folder, 11 frames per cycle (shared by the tests)."""
    sub = subject()
    require_opensim()
    out = tmp_path_factory.mktemp("prepare") / "out"
    code = load_prepare().main([str(sub), "--out", str(out), "--n-frames", "11"])
    return code, json.loads((out / "prepare_report.json").read_text()), out


# ---------------------------------------------------------------------------


def test_heel_strikes_interpolate_and_skip_spikes():
    prep = load_prepare()
    t = np.arange(0, 2.0, 0.01)
    f = np.where((t > 0.303) & (t < 1.0), 700.0, 0.0)
    f[150] = 100.0  # a one-sample spike in swing: no heel strike
    f[60] = 10.0  # a one-sample dip in stance: no heel strike
    hs = prep.heel_strikes(t, f)
    assert len(hs) == 1
    tu, first = hs[0]
    # 0 N at 0.30 s, 700 N at 0.31 s: 20 N crossed at 0.30 + 0.01 * 20 / 700.
    assert abs(tu - (0.30 + 0.01 * 20 / 700)) < 1e-9 and first == pytest.approx(0.31)


def test_correct_folder(correct):
    code, rep, out = correct
    assert code == 0, rep["summary"]
    py = checks(rep)
    assert py and all(c["status"] == "ok" for c in py), [c for c in py if c["status"] != "ok"]
    assert {c["name"] for c in py} >= {"external_loads.assignment", "external_loads.cop_distance",
                                       "gait_cycles", "contact.other_foot_coverage"}
    assert len(checks(rep, "external_loads.cop_distance")) == 2  # one per plate
    (trial,) = rep["trials"]
    assert trial["name"] == "walk1"
    assert {p["name"]: p["leg"] for p in trial["plates"]} == {"ExternalForce_1": "r",
                                                             "ExternalForce_2": "l"}
    right = [c for c in trial["cycles"] if c["leg"] == "r"]
    assert len(right) == 1 and [c["leg"] for c in trial["cycles"]] == ["r"]  # left: incomplete
    cyc = right[0]
    assert abs(cyc["t0"] - RIGHT_CYCLE[0]) < TIME_TOL and abs(cyc["t1"] - RIGHT_CYCLE[1]) < TIME_TOL, cyc
    assert cyc["n_frames"] == 11 and cyc["cutoff_hz"] == 6.0
    folder = out / "walk1" / "r_cycle1"
    assert Path(cyc["folder"]) == folder and Path(cyc["config"]) == folder / "config.toml"

    meta = json.loads((folder / "bundle" / "meta.json").read_text())
    times = np.load(folder / "bundle" / "times.npy")
    assert len(times) == 11 and abs(times[0] - cyc["t0"]) < 1e-12 and abs(times[-1] - cyc["t1"]) < 1e-12
    assert [c["name"] for c in meta["input_checks"]] == [
        "external_loads.assignment", "external_loads.cop_distance", "external_loads.cop_distance",
        "contact.other_foot_coverage"]
    assert all(set(c) == {"name", "status", "value", "limit", "unit", "message"}
               for c in meta["input_checks"])
    # The whole-body COM height sits near the pelvis height (pelvis_ty, same order of size).
    q = np.load(folder / "bundle" / "q.npy")
    pelvis_y = q[:, meta["coord_names"].index("pelvis_ty")].mean()
    assert abs(meta["com_height_m"] - pelvis_y) < 0.15 * pelvis_y, (meta["com_height_m"], pelvis_y)

    cfg = tomllib.loads((folder / "config.toml").read_text())
    assert (folder / "config.toml").read_text().startswith("# Written by musclespace.prepare")
    assert cfg["schema_version"] == 1 and cfg["inputs"] == {"bundle": "bundle"}
    assert cfg["sampling"] == {"seed": 1}
    assert cfg["reduce"]["joints"] == ["walker_knee_r", "hip_r", "ankle_r"]
    assert cfg["joint_load"]["joints"] == ["walker_knee_r"]
    muscles = cfg["problem"]["muscles"]
    assert len(muscles) == 40 and all(m.endswith("_r") for m in muscles), muscles
    assert set(muscles) <= set(meta["muscle_names"])
    assert {j["joint"] for j in meta["joints"]} >= {"walker_knee_r", "hip_r", "ankle_r",
                                                    "patellofemoral_r", "walker_knee_l"}
    # The report: inputs with sha256, heel strikes per leg, the engine's checks (or the note).
    assert len(rep["inputs"]["model"]["sha256"]) == 64
    assert all(len(v["sha256"]) == 64 for v in trial["inputs"].values())
    hs = [h["t"] for h in trial["legs"]["r"]["heel_strikes"]]
    assert len(hs) == 2 and abs(hs[0] - RIGHT_CYCLE[0]) < TIME_TOL
    eng = checks(rep, source="engine")
    assert eng and all(c["trial"] == "walk1" and c["cycle"] == "r_cycle1" for c in eng)
    assert {c["name"] for c in eng} == {"root_residual_force", "root_residual_moment",
                                        "muscle_capacity", "reserve_share"}
    assert all(c["status"] == "ok" for c in eng), eng


def test_both_plates_on_one_foot(tmp_path, capsys):
    require_opensim()
    sub = copy_subject(tmp_path / "subject")
    set_body(sub / "ID" / "walk1_external_forces.xml", "ExternalForce_2", "calcn_r")
    code, rep, printed, _ = run_prepare([sub, "--out", tmp_path / "out", "--n-frames", "3"], capsys)
    assert code == 4
    (a,) = checks(rep, "external_loads.assignment")
    assert a["status"] == "fail" and "calcn_r" in a["message"], a
    cop = {c["message"].split(":")[0]: c for c in checks(rep, "external_loads.cop_distance")}
    assert cop["ExternalForce_2 on calcn_r"]["status"] == "fail"
    assert cop["ExternalForce_2 on calcn_r"]["value"] > 2 * cop["ExternalForce_2 on calcn_r"]["limit"]
    assert cop["ExternalForce_1 on calcn_r"]["status"] == "ok"
    assert "fail external_loads.assignment" in printed and "exit 4" in printed.splitlines()[-1]
    assert rep["summary"]["exit_code"] == 4 and rep["summary"]["fail"] >= 2


def test_plates_swapped(tmp_path, capsys):
    require_opensim()
    sub = copy_subject(tmp_path / "subject")
    xml = sub / "ID" / "walk1_external_forces.xml"
    set_body(xml, "ExternalForce_1", "calcn_l")
    set_body(xml, "ExternalForce_2", "calcn_r")
    code, rep, _, _ = run_prepare([sub, "--out", tmp_path / "out", "--n-frames", "3"], capsys)
    assert code == 4
    assert checks(rep, "external_loads.assignment")[0]["status"] == "ok"  # one per foot, wrong feet
    cop = checks(rep, "external_loads.cop_distance")
    assert len(cop) == 2 and all(c["status"] == "fail" and c["value"] > 2 * c["limit"] for c in cop), cop
    # The right plate's cycle now counts as the left leg's; it is still exported.
    (cyc,) = rep["trials"][0]["cycles"]
    assert cyc["leg"] == "l" and Path(cyc["config"]).is_file()


def test_left_plate_zeroed(tmp_path, capsys):
    """The zeroed plate leaves the body unsupported during the right swing. The cycle is
    exported; the coverage check warns and the engine's pelvis-residual check fails it."""
    require_opensim()
    sub = copy_subject(tmp_path / "subject")
    zero_columns(sub / "ID" / "walk1_grf.mot", "1_ground_force_")
    code, rep, _, _ = run_prepare([sub, "--out", tmp_path / "out", "--n-frames", "3"], capsys)
    (cyc,) = rep["trials"][0]["cycles"]
    assert cyc["leg"] == "r" and abs(cyc["t0"] - RIGHT_CYCLE[0]) < TIME_TOL
    assert (Path(cyc["folder"]) / "bundle" / "B.npy").is_file() and Path(cyc["config"]).is_file()
    (cov,) = checks(rep, "contact.other_foot_coverage")
    assert cov["status"] == "warn" and cov["value"] < 0.05 and cov["cycle"] == "r_cycle1", cov
    assert all(c["status"] != "fail" for c in checks(rep))
    (res,) = checks(rep, "root_residual_force", source="engine")
    # About a body weight missing through the right swing.
    assert res["status"] == "fail" and res["value"] > 0.5, res
    assert code == 4 and rep["summary"]["exit_code"] == 4


def test_missing_folder_exits_3_without_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "musclespace.prepare", str(tmp_path / "nowhere"),
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 3, (r.stdout, r.stderr)
    assert "nowhere" in r.stderr and "not found" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()


def test_no_model_exits_3(tmp_path, capsys):
    sub = copy_subject(tmp_path / "subject")
    shutil.rmtree(sub / "Models")
    code, rep, _, err = run_prepare([sub, "--out", tmp_path / "out"], capsys)
    assert code == 3 and rep is None and not (tmp_path / "out").exists()
    assert "Models/*.osim" in err and str(sub) in err, err


def test_out_folder_refused_or_replaced(tmp_path, capsys):
    require_opensim()
    sub = copy_subject(tmp_path / "subject")
    set_body(sub / "ID" / "walk1_external_forces.xml", "ExternalForce_2", "calcn_r")  # no export
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    code, rep, _, _ = run_prepare([sub, "--out", other], capsys)
    assert code == 2 and rep is None and (other / "notes.txt").read_text() == "keep me"
    earlier = tmp_path / "earlier"
    earlier.mkdir()
    (earlier / "prepare_report.json").write_text("{}\n")
    (earlier / "stale.txt").write_text("old")
    code, rep, _, _ = run_prepare([sub, "--out", earlier], capsys)
    assert code == 4 and rep["format"] and not (earlier / "stale.txt").exists()


def test_module_clis_without_extension_or_opensim():
    """``python -m musclespace.opensim --help`` and ``-m musclespace.prepare --help``; the
    packages import without opensim. A stub stands in for the package's __init__ (which
    needs the built extension)."""
    boot = ("import runpy, sys, types; m = types.ModuleType('musclespace'); "
            f"m.__path__ = [{str(PYSRC / 'musclespace')!r}]; sys.modules['musclespace'] = m; "
            "sys.modules['opensim'] = None; import musclespace.opensim as o, musclespace.prepare; "
            "assert callable(o.export) and callable(o.main) and callable(o.parse_args); "
            "sys.argv = ['x', '--help']; runpy.run_module(MOD, run_name='__main__')")
    for mod, opt in (("musclespace.opensim", "--external-loads"), ("musclespace.prepare", "--n-frames")):
        r = subprocess.run([sys.executable, "-c", boot.replace("MOD", repr(mod))],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        assert opt in r.stdout and "--out" in r.stdout, r.stdout


def test_engine_checks_merged(tmp_path, monkeypatch):
    """The extension's input_checks list joins the report; its copies of the checks prepare
    recorded in meta.json (source "bundle") are dropped; an error becomes a fail."""
    prep = load_prepare()

    class Core:
        @staticmethod
        def input_checks(path):
            assert path == str(tmp_path / "config.toml")
            return json.dumps([
                {"name": "external_loads.assignment", "status": "ok", "value": 2, "limit": None,
                 "unit": "", "message": "", "source": "bundle"},
                {"name": "root_residual_force", "status": "fail", "value": 0.4, "limit": 0.25,
                 "unit": "BW", "message": "m", "frames": [3, 4], "source": "engine"}])

    monkeypatch.setattr(prep, "_engine_core", lambda: Core)
    got = prep.engine_checks(tmp_path / "config.toml")
    assert [(c["name"], c["status"], c["frames"]) for c in got] == [("root_residual_force", "fail", [3, 4])]

    class Broken:
        @staticmethod
        def input_checks(path):
            raise ValueError("no such bundle")

    monkeypatch.setattr(prep, "_engine_core", lambda: Broken)
    (c,) = prep.engine_checks(tmp_path / "config.toml")
    assert c["name"] == "engine_checks" and c["status"] == "fail" and "no such bundle" in c["message"]
    monkeypatch.setattr(prep, "_engine_core", lambda: None)
    (c,) = prep.engine_checks(tmp_path / "config.toml")
    assert (c["name"], c["status"]) == ("engine_checks", "fail") and "pip install" in c["message"]


def test_subject_folder_to_converged_results(tmp_path):
    """The README's path: prepare at its defaults (101 frames), then ``musclespace run`` on
    the written config with no edit, to converged results; also through ``musclespace
    prepare`` (the CLI runs this interpreter's package)."""
    sub = subject()
    out = tmp_path / "prep"
    env = {**os.environ, "MUSCLESPACE_PYTHON": sys.executable}
    r = subprocess.run([str(BIN), "prepare", str(sub), "--out", str(out)], env=env,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    rep = json.loads((out / "prepare_report.json").read_text())
    (cyc,) = rep["trials"][0]["cycles"]
    assert abs(cyc["t0"] - RIGHT_CYCLE[0]) < TIME_TOL and abs(cyc["t1"] - RIGHT_CYCLE[1]) < TIME_TOL
    assert cyc["n_frames"] == 101
    r = subprocess.run([str(BIN), "--progress", "none", "run", cyc["config"], "--out",
                        str(tmp_path / "run")], capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    last = r.stdout.strip().splitlines()[-1]
    assert last.startswith("converged on all 101 sampled frames"), last
    s = json.loads((tmp_path / "run" / "solve_summary.json").read_text())
    assert s["counts"]["optimal"] == 101
    assert all(c["status"] == "ok" for c in s["input_checks"]), s["input_checks"]
    assert (tmp_path / "run" / "reduced" / "joint_force_walker_knee_r.csv").is_file()


def test_cli_prepare_says_how_to_install(tmp_path):
    """Without the package ``musclespace prepare`` names the install command."""
    env = {**os.environ, "MUSCLESPACE_PYTHON": sys.executable, "PYTHONNOUSERSITE": "1",
           "PYTHONPATH": str(tmp_path)}
    (tmp_path / "musclespace").mkdir()
    (tmp_path / "musclespace" / "__init__.py").write_text("raise ImportError('stub: not installed')\n")
    r = subprocess.run([str(BIN), "prepare", "--help"], env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 1 and "pip install 'musclespace[opensim]'" in r.stderr, r.stderr
