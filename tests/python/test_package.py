"""The Python package against the command line: same readers, same errors,
the same draws bit for bit. Needs the wheel installed (test.sh builds it)
and the CLI's release binary (MUSCLESPACE_BIN, default target/release)."""

import csv
import os
import re
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import musclespace as ms

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(os.environ.get("MUSCLESPACE_BIN", ROOT / "target/release/musclespace"))
sys.path.insert(0, str(ROOT / "docs"))
sys.path.insert(0, str(ROOT / "tests"))
from read_samples import read_samples as mcap_read  # noqa: E402  (the documented reader)
import shared_fixtures  # noqa: E402  (the one fixture lookup)

SHARED = shared_fixtures.shared_dir()
G2392 = "gait2392_walk/bundle"
G10 = "gait10dof18musc_walk"


def fixture(rel):
    return shared_fixtures.fixture(rel, pytest.skip)


def cli(*args, ok=(0,)):
    r = subprocess.run([str(BIN), "--progress", "none", *map(str, args)],
                       capture_output=True, text=True)
    assert r.returncode in ok, r.stderr
    return r


RIGHT_LEG = """
[problem]
muscles = ["*_r"]
exclude = ["ercspn_r", "intobl_r", "extobl_r"]
[frames]
stride = 25
"""


def write_config(tmp, body, name="c.toml"):
    p = tmp / name
    p.write_text(f'[inputs]\nbundle = "{fixture(G2392)}"\n' + RIGHT_LEG + body)
    return p


def read_csv(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    return rows[0], np.array([[float(v) for v in r[1:]] for r in rows[1:]])


def test_load_every_source(tmp_path):
    ex = ms.load()
    assert len(ex) == 51 and len(ex.muscle_names) == 18
    assert ex.actuator_names[:18] == ex.muscle_names
    a, b = ex.equilibrium(0)
    assert a.shape == (len(ex.coordinate_names), len(ex.actuator_names)) and b.shape == (a.shape[0],)
    ma = ex.input_moment_arms_m
    assert ma.shape == (51, len(ex.input_coordinate_names), 18) and ma.dtype == np.float64
    bundle = ms.load(fixture(G2392), config=RIGHT_LEG)
    assert len(bundle.muscle_names) == 43 and all(m.endswith("_r") for m in bundle.muscle_names)
    from_file = ms.load(write_config(tmp_path, ""))
    assert from_file.muscle_names == bundle.muscle_names
    np.testing.assert_array_equal(from_file.times_s, bundle.times_s)
    osim = fixture(f"{G10}/opensim")
    o = ms.load(model=osim / "so_model.osim", inverse_dynamics=osim / "id_tool.sto",
                moment_arms=osim / "muscle_analysis", kinematics=osim / "subject01_walk_IK.mot")
    assert len(o.muscle_names) == 18 and len(o) > 10


def test_solve_equals_the_cli(tmp_path):
    cfg = write_config(tmp_path, "")
    cli("solve", cfg, "--out", tmp_path / "solve")
    p = ms.load(cfg)
    r = ms.solve(p)
    header, j_act = read_csv(tmp_path / "solve/j_act.csv")
    m = len(r["muscle_names"])
    assert header[1:] == r["muscle_names"] == r["actuator_names"][:m]
    np.testing.assert_array_equal(r["activation"][:, :m], j_act)
    _, rmax = read_csv(tmp_path / "solve/range_max.csv")
    np.testing.assert_array_equal(r["range_max"], rmax)
    assert set(r["status"]) == {"optimal"}
    # A subset of frames solves to the same rows.
    sub = ms.solve(p, frames=[1, 3])
    np.testing.assert_array_equal(sub["activation"], r["activation"][[1, 3]])


def test_joint_load_solutions(tmp_path):
    cfg = write_config(tmp_path, '[joint_load]\njoints = ["knee_r"]\n')
    r = ms.solve(ms.load(cfg))
    jl = r["joint_load"]
    assert "j_act" in jl and "j_f_knee_r" in jl, jl.keys()
    f_act, f_j = jl["j_act"]["force_n"]["knee_r"], jl["j_f_knee_r"]["force_n"]["knee_r"]
    ok = np.array(jl["j_f_knee_r"]["status"]) == "optimal"
    assert ok.any() and np.all(f_j[ok] <= f_act[ok] * (1 + 1e-6))


@pytest.mark.parametrize("precision", ["f64", "f32"])
def test_draws_equal_the_cli_bit_for_bit(tmp_path, precision):
    body = f"""
[sampling]
samples_per_frame = 1500
chains_per_frame = 3
seed = 11
radius = 0.1
[output]
precision = "{precision}"
"""
    cfg = write_config(tmp_path, body)
    cli("run", cfg, "--out", tmp_path / "run", ok=(0, 4))
    stored = ms.read_samples(tmp_path / "run/samples.mcap")
    meta, by_frame = mcap_read(tmp_path / "run/samples.mcap")
    p = ms.load(cfg)
    draws = ms.sample(p, threads=2)
    assert draws.shape == (len(p), 1500, len(p.actuator_names)) and draws.dtype == np.float64
    assert stored["frame_indices"] == p.frame_indices
    assert np.array_equal(draws, stored["draws"], equal_nan=True)
    for i, f in enumerate(p.frame_indices):
        if f in by_frame:
            assert np.array_equal(draws[i], by_frame[f].astype(np.float64))
    # One thread, and the iterator, give the same draws.
    assert np.array_equal(ms.sample(p, threads=1), draws, equal_nan=True)
    chains = {}
    for f, c, first, rows in ms.iter_samples(p, frames=[2]):
        chains.setdefault(c, []).append((first, rows))
    got = np.concatenate([r for c in sorted(chains) for _, r in sorted(chains[c], key=lambda t: t[0])])
    assert np.array_equal(got, draws[2])


def test_sampling_keys_and_diagnostics():
    p = ms.load()
    x, d = ms.sample(p, [0, 10], walk="hit-and-run", n=800, chains=2, seed=5, diagnostics=True)
    assert x.shape == (2, 800, 24) and d["status"] == ["sampled", "sampled"]
    assert d["walk"] == ["hit-and-run", "hit-and-run"]
    _, auto = ms.sample(p, [0], n=200, chains=2, seed=5, diagnostics=True)
    assert auto["walk"] == ["billiard"]  # auto at d >= 2
    # Where the draws sit: per frame, finite and positive (J > 0 on any
    # draw that is not all zeros; no draw equals J_act exactly).
    assert len(d["mean_j"]) == 2 and len(d["mean_distance_j_act"]) == 2
    assert all(v > 0 and np.isfinite(v) for v in d["mean_j"] + d["mean_distance_j_act"])
    assert d["rhat"].shape == (2, 24) and np.all(np.isfinite(d["ess_bulk"]))
    # Every draw satisfies the equilibrium (the engine's tolerance is 1e-9 relative).
    a, b = p.equilibrium(10)
    assert np.max(np.abs(x[1] @ a.T - b)) <= 1e-6 * max(1.0, np.abs(b).max())
    y = ms.sample(p, [0, 10], walk="hit-and-run", n=800, chains=2, seed=6)
    assert not np.array_equal(x, y)


def test_errors_are_the_clis(tmp_path):
    p = ms.load()
    with pytest.raises(ms.ConfigError, match="sampling.walk"):
        ms.sample(p, walk="sideways")
    with pytest.raises(ms.ConfigError, match="chains_per_frame"):
        ms.sample(p, chains=0)
    with pytest.raises(ms.ConfigError):
        ms.load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[inputs]\nbuiltin = 'gait10dof18musc_walk'\n[problem]\nmuscel = 1\n")
    with pytest.raises(ms.ConfigError, match="muscel"):
        ms.load(bad)
    # A bad input file: a truncated moment-arm array in a copy of the bundle.
    b = tmp_path / "bundle"
    shutil.copytree(fixture(G2392), b)
    ma = next(f for f in sorted(b.iterdir()) if f.name in ("moment_arms.npy", "B.npy"))
    ma.write_bytes(ma.read_bytes()[:1000])
    with pytest.raises(ms.InputError, match=ma.name):
        ms.load(b)
    # A truncated sample file.
    cfg = write_config(tmp_path, "[sampling]\nsamples_per_frame = 300\nseed = 1\n")
    cli("run", cfg, "--out", tmp_path / "run", ok=(0, 4))
    cut = tmp_path / "cut.mcap"
    data = (tmp_path / "run/samples.mcap").read_bytes()
    cut.write_bytes(data[:100])
    with pytest.raises(ms.SampleFileError):
        ms.read_samples(cut)
    with pytest.raises(ms.MusclespaceError, match="outside"):
        ms.sample(p, [99])
    # An infeasible frame is a status, not an exception.
    tight = ms.load(config="[actuators]\nmuscle_bounds = [0.0, 0.01]\n")
    r = ms.solve(tight, frames=[0, 1])
    assert "infeasible" in r["status"] and np.isnan(r["activation"][r["status"].index("infeasible")]).all()


def test_run_and_reduce_write_the_clis_files(tmp_path):
    body = "[sampling]\nsamples_per_frame = 400\nseed = 3\n[output]\nprecision = 'f64'\n"
    cfg = write_config(tmp_path, body)
    assert ms.run(cfg, tmp_path / "py") in (0, 4)
    cli("run", cfg, "--out", tmp_path / "cli", ok=(0, 4))
    for f in ["diagnostics.csv", "j_act.csv", "reduced/range_ratio_lp.csv"]:
        assert (tmp_path / "py" / f).read_bytes() == (tmp_path / "cli" / f).read_bytes(), f
    assert ms.reduce([tmp_path / "py/samples.mcap"], tmp_path / "red") == 0
    assert (tmp_path / "red/manifest.json").exists()
    other = write_config(tmp_path, body.replace("seed = 3", "seed = 4"), "other.toml")
    with pytest.raises(ms.MusclespaceError, match="--force"):
        ms.run(other, tmp_path / "cli")  # holds another run's results: the CLI refuses too


MEMORY_CHILD = """
import resource, sys, numpy as np, musclespace as ms
p = ms.load()
n, total, s = 10_000_000, 0, 0.0
it = ms.iter_samples(p, [0], n=n, chains=4, thin=1, burn_in=2000, seed=2)
for f, c, first, rows in it:
    total += rows.shape[0]
    s += float(rows[:, 0].sum())
assert it.status == ["sampled"], it.status
print(total, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024, s / total)
"""

# Stated bound: 400 MiB peak RSS for 1e7 draws of 24 actuators (the draws
# alone would be 1.92 GB as one array): interpreter + numpy + engine ~100
# MiB, plus at most 32 chains x 3 batches of 256 rows and a 4-batch channel.
ITER_PEAK_MIB = 400


def test_iterator_of_1e7_draws_stays_in_bounded_memory():
    r = subprocess.run([sys.executable, "-c", MEMORY_CHILD], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    total, peak_mib, mean0 = r.stdout.split()
    print(f"iterated {total} draws, peak RSS {peak_mib} MiB, mean a0 {mean0}")
    assert int(total) == 10_000_000
    assert int(peak_mib) < ITER_PEAK_MIB
    assert 0.0 <= float(mean0) <= 1.0


def test_readme_example_runs(tmp_path, monkeypatch):
    text = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- python-example -->\s*```python\n(.*?)```", text, re.S)
    assert block, "README has no python example block"
    code = block.group(1)
    assert len(code.strip().splitlines()) <= 14
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    shared_fixtures.set_shared_env(monkeypatch)
    fixture(G2392)
    code = shared_fixtures.point_at_shared(code)
    exec(compile(code, "README.md", "exec"), {})
    assert (tmp_path / "knee_band.png").stat().st_size > 1000


MEMORY_LIMIT_CHILD = """
import resource, musclespace as ms
p = ms.load()
limit = 3 << 30
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
try:
    # 51 frames x 3e6 draws x 24 actuators x 8 bytes: 29 GB, far past the limit.
    ms.sample(p, n=3_000_000, seed=1)
except MemoryError as e:
    print("MemoryError:", e)
"""


def test_item13_python_limits_raise_instead_of_hanging_or_aborting():
    """Reliability round 2, item 13: a sample() too large for the memory
    limit raises MemoryError (the interpreter survives), an absurd thread
    count is a ValueError at once, and a seed past the config's integer
    range is a ConfigError naming the key, not 'integer -1'."""
    r = subprocess.run([sys.executable, "-c", MEMORY_LIMIT_CHILD],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "MemoryError:" in r.stdout and "iter_samples" in r.stdout, r.stdout
    p = ms.load()
    with pytest.raises(ValueError, match="threads must be in 1..=1024"):
        ms.solve(p, threads=10**6)
    with pytest.raises(ms.ConfigError, match="sampling.seed"):
        ms.sample(p, [0], n=400, seed=2**64 - 1)
    x = ms.sample(p, [0], n=400, chains=4, seed=2**63 - 1)
    assert x.shape[1] == 400


def test_a_config_key_error_is_a_config_error_wherever_it_is_found(tmp_path):
    """A joint the inputs lack, in reduce.joints or joint_load.joints, is a
    ConfigError naming the key from load/solve and from run, and run leaves
    no folder (the CLI's exit 2)."""
    base = "[inputs]\nbuiltin = 'gait10dof18musc_walk'\n[frames]\nend_s = 0.7\n[sampling]\nseed = 1\nsamples_per_frame = 400\n"
    for key, extra in [
        ("reduce.joints[0]", "[reduce]\njoints = ['elbow']\n"),
        ("joint_load.joints[0]", "[joint_load]\njoints = ['elbow']\n"),
    ]:
        cfg = tmp_path / f"{key[:6]}.toml"
        cfg.write_text(base + extra)
        out = tmp_path / f"out_{key[:6]}"
        with pytest.raises(ms.ConfigError, match=re.escape(key)):
            ms.run(cfg, out)
        assert not out.exists()
        with pytest.raises(ms.ConfigError, match=re.escape(key)):
            ms.solve(ms.load(cfg))


def test_a_problem_reads_its_inputs_once(tmp_path):
    """solve() and sample() reuse the inputs load() read: they work on a
    problem whose bundle has since been removed, and give what a problem
    loaded afresh gives."""
    b = tmp_path / "bundle"
    shutil.copytree(fixture(G2392), b)
    p = ms.load(b, config=RIGHT_LEG + "[sampling]\nseed = 3\n")
    fresh = ms.load(fixture(G2392), config=RIGHT_LEG + "[sampling]\nseed = 3\n")
    shutil.rmtree(b)
    r = ms.solve(p, frames=[0, 3])
    np.testing.assert_array_equal(r["activation"], ms.solve(fresh, frames=[0, 3])["activation"])
    x = ms.sample(p, [3], n=400, chains=2)
    np.testing.assert_array_equal(x, ms.sample(fresh, [3], n=400, chains=2))
