#!/usr/bin/env python3
"""Compare musclespace's walks with hopsy on the same polytopes
{a : A a = b, lo <= a <= hi}: min bulk ESS per CPU-second, ESS per draw,
ns per step and max split-R-hat. See benches/peers/README.md.

    python benches/peers/peers.py [--quick] [--draws N] [--sizes 5x43,13x92] [--out FILE.md]
"""
import os
import sys

# One core for everything in this process (numpy/BLAS, PolyRound, hopsy),
# set before numpy is imported; the engine gets --threads 1.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import csv  # noqa: E402
import datetime  # noqa: E402
import importlib.metadata  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import re  # noqa: E402
import resource  # noqa: E402
import struct  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tomllib  # noqa: E402
import warnings  # noqa: E402
from collections import defaultdict  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from scipy.special import ndtri  # noqa: E402
from scipy.stats import rankdata  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests"))
import shared_fixtures  # noqa: E402  (the one fixture lookup)
SIZES = {"5x43": (5, 43), "13x92": (13, 92), "30x300": (30, 300)}
WALKS = ["coordinate-hit-and-run", "hit-and-run", "random-walk", "billiard", "auto"]
HOPSY = ["chrr", "billiard"]
# hopsy's samplers of a Gaussian on a polytope, run against the engine's
# tilted walks at each --tilts beta (synthetic instances: J = sum a^2).
HOPSY_TILTED = ["truncated-gaussian", "gaussian-chrr"]
# The walks with an exact kernel for the tilted target exp(-beta J) (sampling.tilt).
TILTED_WALKS = ["exact-hmc", "coordinate-hit-and-run"]
CHAINS = 4
TOL = 1e-9  # feasibility: |A x - b|_inf / max(1, |b|_inf) and bound violation
# Real frames: (label, committed config, fixture folder, the knee joint of
# the two-term rows). gait10dof18musc has no committed fixture config:
# configs/example.toml (the built-in copy of that fixture) with its [inputs]
# pointed at the fixture bundle.
REAL = [
    ("gait10dof18musc", "example.toml", "gait10dof18musc_walk", "knee_r"),
    ("gait2392 right leg r=0.1", "gait2392_right_leg_sampling.toml", "gait2392_walk", "knee_r"),
    ("rajagopal2016 right leg r=0.1", "rajagopal2016_right_leg.toml",
     "rajagopal2016_gait2392motion", "walker_knee_r"),
]


# ---------------------------------------------------------------- instances

def instance(n, m, radius, seed):
    """samplers/benches/ess.rs `instance()` in numpy (same distribution and
    draw order, numpy's RNG): A = B diag(Fmax), b = A a*, box [0, 1] or
    a* +- 0.1 clipped to [0, 1] (ess.rs's box, kept for reference: both
    samplers here use the engine's box around J_act)."""
    rng = np.random.default_rng(seed)
    B, fmax = np.zeros((n, m)), np.zeros(m)
    for c in range(m):
        fmax[c] = np.exp(np.log(100.0) + rng.random() * np.log(5000.0 / 100.0))
        dofs = 1 + int(rng.random() * 3.0)
        first = int(rng.random() * n)
        for k in range(min(dofs, n)):
            arm = 0.01 + 0.06 * rng.random()
            sign = -1.0 if rng.random() < 0.5 else 1.0
            B[(first + k) % n, c] = sign * arm
    star = 0.05 + 0.35 * rng.random(m)
    A = B * fmax
    b = A @ star
    lo, hi = (np.clip(star - 0.1, 0, 1), np.clip(star + 0.1, 0, 1)) if radius \
        else (np.zeros(m), np.ones(m))
    return {"B": B, "fmax": fmax, "A": A, "b": b, "lo": lo, "hi": hi}


LOAD_JOINT = "j0"
BODY_MASS_KG = 75.0


def write_bundle(folder, inst, load_map=False):
    """A one-frame bundle (src/inputs/bundle.rs): meta.json with the names and
    root flags, times (1,), B (1, n, m), tau (1, n) = b, Fmax (m,). No
    reserves (no static_optimization key), no root coordinates. With
    `load_map`, one joint-reaction map (joint LOAD_JOINT, for the two-term
    tilt's load term) and a body mass."""
    folder.mkdir(parents=True, exist_ok=True)
    n, m = inst["B"].shape
    meta = {"coord_names": [f"q{i}" for i in range(n)],
            "muscle_names": [f"mus{i}" for i in range(m)],
            "coord_is_root": [False] * n}
    if load_map:
        # Half the muscles load the joint, up to 1 N of force per N of
        # tension in each direction.
        rng = np.random.default_rng(7 + m)
        g = rng.random((6, m)) * (rng.random(m) < 0.5)
        g[3:] = 0.0
        meta["joints"] = [{"joint": LOAD_JOINT, "child_body": "b1", "parent_body": "b0",
                           "point_in_child_body": [0.0, 0.0, 0.0]}]
        meta["body_mass_kg"] = BODY_MASS_KG
        np.save(folder / "reaction_f0.npy", np.zeros((1, 1, 6)))
        np.save(folder / "reaction_G.npy", g[None, None])
    (folder / "meta.json").write_text(json.dumps(meta, indent=1))
    np.save(folder / "times.npy", np.array([0.0]))
    np.save(folder / "B.npy", inst["B"][None])
    np.save(folder / "tau.npy", inst["b"][None])
    np.save(folder / "Fmax.npy", inst["fmax"])


# ------------------------------------------------------------------ configs

def toml_dumps(cfg):
    """Flat TOML: top-level keys, then one [table] per dict (no nesting)."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)  # shortest round trip; inf/nan are TOML too
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        raise TypeError(f"cannot write {v!r} as TOML")
    top = [f"{k} = {value(v)}" for k, v in cfg.items() if not isinstance(v, dict)]
    tables = [f"\n[{t}]\n" + "".join(f"{k} = {value(v)}\n" for k, v in kv.items())
              for t, kv in cfg.items() if isinstance(kv, dict)]
    return "\n".join(top) + "\n" + "".join(tables)


def synthetic_config(bundle, radius):
    """The engine's view of a synthetic instance: bundle, no reserves, muscle
    bounds [0, 1]; `radius` boxes J_act (not a*) by 0.1."""
    cfg = {"schema_version": 1, "inputs": {"bundle": str(bundle)},
           "actuators": {"reserves": "none", "muscle_bounds": [0.0, 1.0]},
           "sampling": {"seed": 1}}
    if radius:
        cfg["sampling"]["radius"] = 0.1
    return cfg


def real_config(config_name, fixtures, fixture):
    """A committed config restricted to the middle frame of the fixture's
    walk; [reduce]/[joint_load] dropped (their relative paths, extra work).
    Returns (config dict, frame time)."""
    path = REPO / "configs" / config_name
    cfg = tomllib.loads(path.read_text())
    inputs = cfg["inputs"]
    if "bundle" in inputs:
        bundle = (path.parent / inputs["bundle"]).resolve()
    else:  # example.toml: the built-in copy of the fixture -> the fixture itself
        bundle = fixtures / fixture / "bundle"
    cfg["inputs"] = {"bundle": str(bundle)}
    times = np.load(bundle / "times.npy")
    t = float(times[len(times) // 2])
    cfg["frames"] = {"start_s": t, "end_s": t}
    for table in ("reduce", "joint_load"):
        cfg.pop(table, None)
    return cfg, t


def engine_config(base, walk, draws, seed):
    """`base` with the benchmark's [sampling] and [output] keys."""
    cfg = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    s = cfg.setdefault("sampling", {})
    for key in ("thin", "burn_in", "threads", "step_size"):
        s.pop(key, None)  # every walk at its defaults
    s.update(walk=walk, samples_per_frame=draws, chains_per_frame=CHAINS, seed=seed)
    cfg["output"] = {"store_samples": True, "precision": "f64"}
    return cfg


# ------------------------------------------------------------------- engine

def cpu_run(cmd):
    """Runs cmd; returns (user+sys CPU s of the child, CompletedProcess)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    p = subprocess.run(cmd, capture_output=True, text=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return cpu, p


HEADER = struct.Struct("<IIQIIB")  # frame, chain, first_step, n_rows, n_cols, dtype
DTYPES = {1: np.dtype("<f4"), 2: np.dtype("<f8")}


def read_run(path):
    """docs/read_samples.py's reader, keeping the chains apart and reading the
    /reference messages (J_act and the sampler's box lo/hi). Returns (run
    metadata, {frame: array (chains, draws, actuators)}, {frame: reference})."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        run = next(m for m in reader.iter_metadata() if m.name == "musclespace.run")
        meta = json.loads(run.metadata["run_json"])
        batches, refs = defaultdict(list), {}
        for _schema, channel, message in reader.iter_messages(topics=["/samples", "/reference"]):
            if channel.topic == "/reference":
                ref = json.loads(message.data)
                refs[ref["frame_idx"]] = ref
                continue
            frame, chain, first_step, n_rows, n_cols, dtype = HEADER.unpack_from(message.data)
            rows = np.frombuffer(message.data, DTYPES[dtype], n_rows * n_cols, HEADER.size)
            batches[frame, chain].append((first_step, rows.reshape(n_rows, n_cols)))
    chains = defaultdict(dict)
    for (frame, chain), bs in batches.items():
        chains[frame][chain] = np.concatenate([r for _s, r in sorted(bs, key=lambda b: b[0])])
    frames = {}
    for frame, cs in chains.items():
        n = min(len(c) for c in cs.values())  # equal unless the split is uneven
        frames[frame] = np.stack([cs[c][:n] for c in sorted(cs)])
    return meta, frames, refs


def engine_steps(walk, d, draws_per_chain):
    """Chain steps of one chain at the engine's defaults (src/config.rs
    thin_for / burn_in_for): thin d and 1000 d burn-in; billiard and exact
    HMC (and auto at d >= 2) thin 1 and 20 d trajectories."""
    billiard = walk in ("billiard", "exact-hmc") or (walk == "auto" and d >= 2)
    thin, burn = (1, 20 * max(d, 1)) if billiard else (max(d, 1), 1000 * max(d, 1))
    return burn + draws_per_chain * thin


def read_diagnostics(path):
    """The engine's own per-frame figures from diagnostics.csv."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    num = lambda key: np.array([float(r[key]) for r in rows])  # noqa: E731
    return {"acceptance": float(num("acceptance")[0]),
            "engine_min_ess_bulk": float(np.min(num("ess_bulk"))),
            "engine_max_rhat": float(np.max(num("rhat"))),
            "engine_max_residual": float(num("frame_max_residual")[0]),
            "engine_max_bound_violation": float(num("frame_max_bound_violation")[0]),
            "engine_status": rows[0]["status"],
            "engine_walk": rows[0]["walk"]}


def engine_run(args, cfg, folder):
    """`solve` then `run` on cfg; engine CPU = run - solve. Returns a result
    dict with the draws (chains, draws, actuators) and the run's box."""
    folder.mkdir(parents=True, exist_ok=True)
    conf = folder / "config.toml"
    conf.write_text(toml_dumps(cfg))
    base = [str(args.binary), "--threads", "1", "--progress", "none", "--force"]
    solve_cpu, ps = cpu_run(base + ["solve", str(conf), "--out", str(folder / "solve")])
    run_cpu, pr = cpu_run(base + ["run", str(conf), "--out", str(folder / "run")])
    (folder / "run.log").write_text(pr.stdout + pr.stderr)
    if ps.returncode != 0 or pr.returncode != 0:
        err = (pr.stderr or ps.stderr).strip().splitlines() or [""]
        return {"ok": False, "note": f"solve exit {ps.returncode}, run exit "
                f"{pr.returncode}: {err[-1]}"}
    meta, frames, refs = read_run(folder / "run" / "samples.mcap")
    (frame, x), = frames.items()
    ref = refs[frame]
    dim = re.search(r"\bd=\s*(\d+)", pr.stdout)
    out = {"ok": True, "x": x, "cpu_s": run_cpu - solve_cpu, "prep_cpu_s": 0.0,
           "solve_cpu_s": solve_cpu, "n_muscles": meta["n_muscles"],
           "names": meta["actuator_names"], "d": int(dim.group(1)) if dim else None,
           "lo": np.array([float(v) for v in ref["lo"]]),
           "hi": np.array([float(v) for v in ref["hi"]]),
           "j_act": np.array([float(v) for v in ref["j_act"]])}
    walk = cfg["sampling"]["walk"]
    out["steps"] = (sum(engine_steps(walk, out["d"], x.shape[1]) for _ in range(x.shape[0]))
                    if out["d"] is not None else float("nan"))
    out.update(read_diagnostics(folder / "run" / "diagnostics.csv"))
    if out["engine_status"] not in ("sampled", "not_converged"):
        out.update(ok=False, note=f"frame status {out['engine_status']}")
    if not args.keep_samples:
        (folder / "run" / "samples.mcap").unlink()
    return out


# -------------------------------------------------------------------- hopsy

LP_TIME_LIMIT_S = 20  # PolyRound's is 600 s per LP; GLPK hangs that long on some frames


def hopsy_reduce(A, b, lo, hi):
    """The bounds as inequalities and A a = b by add_equality_constraints
    (PolyRound: simplify with GLPK LPs, then reduction to the affine set).
    Where that fails (GLPK calls some feasible real frames infeasible), the
    same reduction by hand: a = a_p + N z, N an orthonormal null-space basis,
    as the problem's transformation and shift. Returns (problem, note, CPU s
    of a failed attempt, which is not counted)."""
    import hopsy
    from PolyRound.static_classes import constraint_removal_reduction
    constraint_removal_reduction.default_solver_timeout = LP_TIME_LIMIT_S
    m, t0 = A.shape[1], time.process_time()
    p = hopsy.Problem(np.vstack([np.eye(m), -np.eye(m)]), np.concatenate([hi, -lo]))
    try:
        return hopsy.add_equality_constraints(p, A, b), "", 0.0
    except ValueError:
        failed = time.process_time() - t0
    rank = np.linalg.matrix_rank(A)
    N = np.linalg.svd(A)[2][rank:].T
    ap = np.linalg.lstsq(A, b, rcond=None)[0]
    p = hopsy.Problem(np.vstack([N, -N]), np.concatenate([hi - ap, ap - lo]),
                      transformation=N, shift=ap)
    note = (f"add_equality_constraints failed (PolyRound: 'infeasible') after {failed:.1f} "
            "CPU-s, not counted: numpy null-space reduction")
    return p, note, failed


def hopsy_prepare(A, b, lo, hi):
    """hopsy_reduce, start at the Chebyshev centre. Returns (problem, start,
    counted CPU s, note)."""
    import hopsy
    t0 = time.process_time()
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")  # and PolyRound's "resetting lp" prints
        p, note, failed = hopsy_reduce(A, b, lo, hi)
        x0 = hopsy.compute_chebyshev_center(p)
    return p, x0, time.process_time() - t0 - failed, note


def hopsy_rounded(problem):
    """PolyRound's rounding of a prepared problem and its Chebyshev centre.
    Returns (problem, start, CPU s): set-up a user pays once per polytope."""
    import hopsy
    t0 = time.process_time()
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        p = hopsy.round(problem)
        x0 = hopsy.compute_chebyshev_center(p)
    return p, x0, time.process_time() - t0


def chord_diameter(A, b, x0, n_dirs, seed):
    """Longest chord through x0 of {Az <= b} along the axes and n_dirs random
    directions: the billiard trajectory length (HOPS: "roughly the diameter";
    the engine freezes the longest chord seen in burn-in)."""
    d = A.shape[1]
    u = np.random.default_rng(seed).standard_normal((n_dirs, d))
    u = np.vstack([np.eye(d), u / np.linalg.norm(u, axis=1, keepdims=True)])
    slack, rate = b - A @ x0, u @ A.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = slack / rate
    t_hi = np.where(rate > 0, t, np.inf).min(axis=1)
    t_lo = np.where(rate < 0, t, -np.inf).max(axis=1)
    return float(np.max(t_hi - t_lo))


def hopsy_run(problem, x0, kind, draws, seed):
    """4 chains one after another in this process (n_procs=1) from the
    Chebyshev centre. chrr: thin d, burn-in 1000 d steps; billiard: thin 1,
    burn-in 20 d trajectories, 50 d reflections at most (the engine's
    defaults). `cpu_s` is the sampling CPU a user's draws cost; the burn-in
    and the chord estimate are set-up (`burn_cpu_s`)."""
    import hopsy
    d, per_chain = problem.A.shape[1], draws // CHAINS
    t0 = time.process_time()
    if kind == "chrr":
        thin, burn = d, 1000 * d
        proposal = lambda: hopsy.UniformCoordinateHitAndRunProposal(problem, x0)  # noqa: E731
    else:
        thin, burn = 1, 20 * d
        # Twice the diameter estimate (HOPS: "roughly the diameter"); the engine
        # now freezes 4 x (TAU_PER_CHORD), measured for its own cheaper reflections.
        tau = 2.0 * chord_diameter(problem.A, problem.b, x0, 20 * d, seed)
        proposal = lambda: hopsy.BilliardWalkProposal(  # noqa: E731
            problem, x0, stepsize=tau, max_reflections=50 * d)
    xs, acc, sampling = [], [], 0.0
    for c in range(CHAINS):
        chain = hopsy.MarkovChain(problem, proposal())
        rng = hopsy.RandomNumberGenerator(seed, c)
        chain.draw(rng, burn)  # burn-in: `burn` steps, state discarded
        t1 = time.process_time()
        a, states = hopsy.sample(chain, rng, n_samples=per_chain, thinning=thin, n_procs=1)
        sampling += time.process_time() - t1
        xs.append(states[0])
        acc.append(float(np.mean(a)))
    return {"ok": True, "x": np.stack(xs), "cpu_s": sampling,
            "burn_cpu_s": time.process_time() - t0 - sampling, "d": d,
            "steps": CHAINS * per_chain * thin, "acceptance": float(np.mean(acc))}


def hopsy_tilted_run(A, b, lo, hi, beta, kind, draws, seed):
    """hopsy on the tilted target exp(-beta J), J = sum a^2 (the synthetic
    instances' static-optimization objective: P = 2I, q = 0), as a Gaussian
    model on the polytope in null-space coordinates z (a = a_p + N z, N
    orthonormal): mean -N^T a_p, covariance I / (2 beta). `truncated-gaussian`
    is hopsy's Gibbs sampler for constrained Gaussians (thin 1, burn-in
    100 d steps); `gaussian-chrr` its Gaussian coordinate hit-and-run with
    Metropolis acceptance (thin d, burn-in 1000 d steps). 4 chains from the
    Chebyshev centre; `cpu_s` the sampling CPU, set-up and burn-in apart."""
    import hopsy
    t0 = time.process_time()
    rank = np.linalg.matrix_rank(A)
    N = np.linalg.svd(A)[2][rank:].T
    ap = np.linalg.lstsq(A, b, rcond=None)[0]
    d = N.shape[1]
    model = hopsy.Gaussian(-N.T @ ap, np.eye(d) / (2.0 * beta))
    problem = hopsy.Problem(np.vstack([N, -N]), np.concatenate([hi - ap, ap - lo]), model)
    x0 = hopsy.compute_chebyshev_center(problem)
    prep = time.process_time() - t0
    if kind == "truncated-gaussian":
        thin, burn, proposal = 1, 100 * d, hopsy.TruncatedGaussianProposal
    else:
        thin, burn, proposal = d, 1000 * d, hopsy.GaussianCoordinateHitAndRunProposal
    xs, acc, sampling, per_chain = [], [], 0.0, draws // CHAINS
    t1 = time.process_time()
    for c in range(CHAINS):
        chain = hopsy.MarkovChain(problem, proposal(problem, x0))
        rng = hopsy.RandomNumberGenerator(seed, c)
        chain.draw(rng, burn)
        t2 = time.process_time()
        a, states = hopsy.sample(chain, rng, n_samples=per_chain, thinning=thin, n_procs=1)
        sampling += time.process_time() - t2
        xs.append(ap + states[0] @ N.T)
        acc.append(float(np.mean(a)))
    return {"ok": True, "x": np.stack(xs), "cpu_s": sampling, "prep_cpu_s": prep,
            "burn_cpu_s": time.process_time() - t1 - sampling, "d": d,
            "steps": CHAINS * per_chain * thin, "acceptance": float(np.mean(acc))}


def real_equilibrium(args, conf, folder):
    """(A, b) of a real frame from the Python package (`load(...).equilibrium(0)`),
    run in the interpreter that has it; None if none does."""
    code = ("import sys, numpy as np, musclespace as ms\n"
            "p = ms.load(sys.argv[1]); A, b = p.equilibrium(0)\n"
            "np.savez(sys.argv[2], A=A, b=b, names=np.array(p.actuator_names))\n")
    for py in (sys.executable, str(args.musclespace_python)):
        if not Path(py).exists():
            continue
        out = folder / "equilibrium.npz"
        p = subprocess.run([py, "-c", code, str(conf), str(out)], capture_output=True, text=True)
        if p.returncode == 0:
            z = np.load(out)
            return z["A"], z["b"], list(z["names"])
    return None


# -------------------------------------------------------------- diagnostics
# Vehtari, Gelman, Simpson, Carpenter & Buerkner (2021): rank-normalised
# split chains; bulk ESS with Geyer's initial monotone sequence; split-R-hat
# as the max of the rank-normalised and the folded rank-normalised one.

def split_chains(x):
    """(M, N) -> (2M, N // 2): first and second half of every chain."""
    h = x.shape[1] // 2
    return np.concatenate([x[:, :h], x[:, x.shape[1] - h:]])


def rank_normalise(x):
    """Pooled average ranks r -> Phi^-1((r - 3/8) / (S + 1/4))."""
    r = rankdata(x, axis=None).reshape(x.shape)
    return ndtri((r - 0.375) / (x.size + 0.25))


def ess_of(x):
    """ESS of chains x (M, N): rho_t = 1 - (W - mean_m acov_m(t)) / var+,
    P_k = rho_2k + rho_2k+1 kept while positive and made non-increasing,
    tau = -1 + 2 sum P_k (at least 1 / log10(MN)), ESS = MN / tau."""
    M, N = x.shape
    y = x - x.mean(axis=1, keepdims=True)
    f = np.fft.rfft(y, 2 * N)
    acov = np.fft.irfft(f * np.conj(f))[:, :N] / N  # biased autocovariance
    W = acov[:, 0].mean() * N / (N - 1)
    var_plus = W * (N - 1) / N + (x.mean(axis=1).var(ddof=1) if M > 1 else 0.0)
    rho = 1.0 - (W - acov.mean(axis=0)) / var_plus
    rho[0] = 1.0
    K = N // 2
    pairs = rho[0:2 * K:2] + rho[1:2 * K:2]
    stop = np.flatnonzero(pairs <= 0)
    pairs = np.minimum.accumulate(pairs[:stop[0] if stop.size else K])
    tau = max(-1.0 + 2.0 * pairs.sum(), 1.0 / np.log10(M * N))
    return M * N / tau


def ess_geyer(x):
    """Per-chain ESS of raw draws x (M, N): each chain's own Geyer ESS (no
    split, no ranks), summed over the chains: the estimator of most
    samplers' own reports, beside the pooled rank-normalised bulk ESS."""
    return float(sum(ess_of(x[m:m + 1]) for m in range(x.shape[0])))


def rhat_of(x):
    """Split-R-hat of (already split) chains x (M, N)."""
    M, N = x.shape
    W = x.var(axis=1, ddof=1).mean()
    B = N * x.mean(axis=1).var(ddof=1)
    return float(np.sqrt(((N - 1) / N * W + B / N) / W))


def ess_bulk_rhat(chains):
    """(bulk ESS, split-R-hat) of one coordinate's chains (M, N)."""
    s = split_chains(chains)
    z = rank_normalise(s)
    folded = rank_normalise(np.abs(s - np.median(s)))
    return ess_of(z), max(rhat_of(z), rhat_of(folded))


def selftest_ess(seed=3):
    """ESS of iid normal draws is ~N; of AR(1) draws ~N (1 - phi) / (1 + phi)."""
    rng = np.random.default_rng(seed)
    iid = rng.standard_normal((CHAINS, 5000))
    e, r = ess_bulk_rhat(iid)
    assert 0.85 * iid.size < e < 1.15 * iid.size and r < 1.01, (e, r)
    phi, ar = 0.9, np.zeros((CHAINS, 20000))
    for t in range(1, ar.shape[1]):
        ar[:, t] = phi * ar[:, t - 1] + rng.standard_normal(CHAINS)
    expect = ar.size * (1 - phi) / (1 + phi)
    e, _ = ess_bulk_rhat(ar)
    assert 0.75 * expect < e < 1.25 * expect, (e, expect)
    e = ess_geyer(iid)
    assert 0.85 * iid.size < e < 1.15 * iid.size, e
    e = ess_geyer(ar)
    assert 0.75 * expect < e < 1.25 * expect, (e, expect)


def feasibility(x, A, b, lo, hi):
    """(max |A x - b|_inf / max(1, |b|_inf), max bound violation) over draws."""
    flat = x.reshape(-1, x.shape[-1])
    res = np.abs(flat @ A.T - b).max() / max(1.0, np.abs(b).max())
    viol = max(float((lo - flat).max()), float((flat - hi).max()), 0.0)
    return float(res), viol


def metrics(r, n_muscles, lo, hi):
    """Per-run metrics from r["x"] (chains, draws, actuators); muscles of zero
    width (hi - lo < 1e-9) are skipped."""
    x = r["x"]
    draws = x.shape[0] * x.shape[1]
    ess, geyer, rh = [], [], []
    for i in range(n_muscles):
        if hi[i] - lo[i] >= 1e-9:
            e, h = ess_bulk_rhat(x[:, :, i])
            ess.append(e)
            rh.append(h)
            geyer.append(ess_geyer(x[:, :, i]))
    # The rate's CPU: the engine's whole run (its set-up and burn-in
    # included), hopsy's sampling only (set-up and burn-in in total_cpu_s).
    cpu = r["cpu_s"]
    total = cpu + r.get("prep_cpu_s", 0.0) + r.get("burn_cpu_s", 0.0)
    return {"draws": draws, "min_ess_bulk": min(ess), "min_ess_per_cpu_s": min(ess) / cpu,
            "min_ess_geyer": min(geyer), "min_ess_geyer_per_cpu_s": min(geyer) / cpu,
            "min_ess_per_total_cpu_s": min(ess) / total,
            "ess_per_draw": min(ess) / draws, "max_rhat": max(rh),
            "ns_per_step": r["cpu_s"] / r["steps"] * 1e9, "total_cpu_s": total}


# ------------------------------------------------------------------- driver

def finish_row(label, sampler, r, A, b, lo, hi):
    """One CSV row: the run's metrics, feasibility against (A, b, lo, hi)."""
    row = {"instance": label, "sampler": sampler, "ok": r["ok"], "note": r.get("note", "")}
    for key in ("d", "cpu_s", "prep_cpu_s", "burn_cpu_s", "solve_cpu_s", "steps", "acceptance",
                "engine_min_ess_bulk", "engine_max_rhat", "engine_status",
                "engine_max_residual", "engine_max_bound_violation", "load"):
        if key in r:
            row[key] = r[key]
    if not r["ok"]:
        return row
    row.update(metrics(r, r.get("n_muscles", len(lo)), lo, hi))
    if A is not None:
        res, viol = feasibility(r["x"], A, b, lo, hi)
        row.update(max_rel_residual=res, max_bound_violation=viol)
        if not (res <= TOL and viol <= TOL):
            row.update(ok=False, note=(row["note"] + " infeasible draws").strip())
    return row


def check_radius_box(r, cfg):
    """With a radius and explicit muscle bounds, the engine's muscle box must be
    clip(J_act +- r, bounds) (Eq 5.4); a note if it is not."""
    radius = cfg.get("sampling", {}).get("radius")
    bounds = cfg.get("actuators", {}).get("muscle_bounds")
    if radius is None or bounds is None:
        return ""
    m = r["n_muscles"]
    lo = np.maximum(r["j_act"][:m] - radius, bounds[0])
    hi = np.minimum(r["j_act"][:m] + radius, bounds[1])
    bad = int(np.sum((lo != r["lo"][:m]) | (hi != r["hi"][:m])))
    return f"box differs from clip(J_act +- {radius}) on {bad} muscles" if bad else ""


def engine_rows(args, label, cfg, folder, A, b, load_joint):
    """Every engine walk on one instance, then the tilted walks at each
    --tilts beta (sampling.tilt), and at each --load-gammas gamma the
    two-term target (the joint-load term on `load_joint`, the synthetic
    map's or a real frame's knee); returns (rows, first good result)."""
    rows, first, tilted_draws = [], None, {}
    runs = [(walk, None, None) for walk in args.walks]
    runs += [(walk, beta, None) for beta in args.tilts for walk in args.tilted_walks]
    runs += [(walk, beta, g) for beta in args.tilts for g in args.load_gammas
             for walk in args.tilted_walks]
    for walk, beta, gamma in runs:
        load0 = os.getloadavg()[0]
        conf = engine_config(cfg, walk, args.draws, args.seed)
        name, sub = walk, walk
        if beta is not None:
            conf["sampling"]["tilt"] = beta
            name, sub = f"{walk} tilt {beta:g}", f"{walk}-tilt{beta:g}"
        if gamma is not None:
            conf["sampling"]["tilt"] = {"effort": beta, "joint_load": {load_joint: gamma}}
            name, sub = f"{name} load {gamma:g}", f"{sub}-load{gamma:g}"
        r = engine_run(args, conf, folder / sub)
        r["load"] = f"{load0:.2f}-{os.getloadavg()[0]:.2f}"
        if r["ok"] and walk == "exact-hmc" and beta is not None and gamma is None:
            tilted_draws[beta] = r["x"]
        if r["ok"]:
            r["note"] = check_radius_box(r, cfg)
            first = first or r
        lo, hi = (r["lo"], r["hi"]) if r["ok"] else (None, None)
        rows.append(finish_row(label, f"engine {name}", r, A, b, lo, hi))
        print(f"  engine {name}: {short(rows[-1])}", flush=True)
    return rows, first, tilted_draws


def hopsy_rows(args, label, A, b, box):
    """hopsy's samplers on (A, b) and the engine's box (lo, hi): each as a
    user runs it, unrounded and (d <= --hopsy-round-max-d) after PolyRound's
    rounding, the rounding counted as set-up."""
    lo, hi = box
    try:
        problem, x0, prep, note = hopsy_prepare(A, b, lo, hi)
    except Exception as e:  # PolyRound/LP failures: a failed row, not a crash
        return [{"instance": label, "sampler": f"hopsy {k}", "ok": False,
                 "note": f"preparation: {e}"} for k in args.hopsy]
    variants = [("", problem, x0, prep, note)]
    if problem.A.shape[1] <= args.hopsy_round_max_d:
        try:
            rp, rx0, rcpu = hopsy_rounded(problem)
            variants.append((" rounded", rp, rx0, prep + rcpu, note))
        except Exception as e:
            variants.append((" rounded", None, None, prep, f"rounding: {e}"))
    rows = []
    for suffix, p, start, setup, why in variants:
        for kind in args.hopsy:
            load0 = os.getloadavg()[0]
            try:
                if p is None:
                    raise RuntimeError(why)
                r = hopsy_run(p, start, kind, args.hopsy_draws or args.draws, args.seed)
            except Exception as e:
                r = {"ok": False, "note": f"sampling: {e}"}
            r.update(prep_cpu_s=setup, load=f"{load0:.2f}-{os.getloadavg()[0]:.2f}",
                     note="; ".join(x for x in (why, r.get("note", "")) if x))
            name = f"hopsy {kind}{suffix}"
            rows.append(finish_row(label, name, r, A, b, lo, hi))
            print(f"  {name}: {short(rows[-1])}", flush=True)
    return rows


def hopsy_tilted_rows(args, label, A, b, box, engine):
    """hopsy's Gaussian samplers at each --tilts beta on the engine's box;
    each row notes the largest difference of a muscle's mean from the
    engine's exact HMC draws of the same target, in that muscle's sd."""
    lo, hi = box
    rows = []
    for beta in args.tilts:
        for kind in args.hopsy_tilted:
            load0 = os.getloadavg()[0]
            try:
                r = hopsy_tilted_run(A, b, lo, hi, beta, kind, args.hopsy_draws or args.draws,
                                     args.seed)
                ref = engine.get(beta)
                if ref is not None:
                    x, y = r["x"].reshape(-1, A.shape[1]), ref.reshape(-1, A.shape[1])
                    sd = np.maximum(y.std(axis=0), 1e-12)
                    r["note"] = (f"max |mean - engine exact-hmc mean| = "
                                 f"{np.max(np.abs(x.mean(0) - y.mean(0)) / sd):.3f} sd")
            except Exception as e:
                r = {"ok": False, "note": f"sampling: {e}"}
            r["load"] = f"{load0:.2f}-{os.getloadavg()[0]:.2f}"
            name = f"hopsy {kind} tilt {beta:g}"
            rows.append(finish_row(label, name, r, A, b, lo, hi))
            print(f"  {name}: {short(rows[-1])}", flush=True)
    return rows


def short(row):
    """A one-line progress summary of a row."""
    if not row["ok"] and "min_ess_bulk" not in row:
        return f"FAILED {row['note']}"
    return (f"min ESS {row['min_ess_bulk']:.0f}, {row['min_ess_per_cpu_s']:.4g} /CPU-s, "
            f"{row['ns_per_step']:.0f} ns/step, R-hat {row['max_rhat']:.4f}"
            + ("" if row["ok"] else f"  FAILED {row['note']}"))


def instances(args):
    """(label, base config, folder, A, b, load joint) of every instance to
    run; A and b are None for real frames (read from the Python package
    later)."""
    for size in args.sizes:
        n, m = SIZES[size]
        for regime in ("full", "radius"):
            folder = args.work / "synthetic" / f"{size}-{regime}"
            inst = instance(n, m, regime == "radius", 42 + m)  # ess.rs's seeds
            write_bundle(folder / "bundle", inst, load_map=bool(args.load_gammas))
            cfg = synthetic_config(folder / "bundle", regime == "radius")
            yield f"{n}×{m} {regime}", cfg, folder, inst["A"], inst["b"], LOAD_JOINT
    if not args.real:
        return
    if not args.fixtures.is_dir():
        print(f"note: no fixtures at {args.fixtures}: real frames skipped")
        return
    for label, config_name, fixture, knee in REAL:
        cfg, t = real_config(config_name, args.fixtures, fixture)
        yield f"{label} t={t:.4f} s", cfg, args.work / "real" / fixture, None, None, knee


def run_instance(args, label, cfg, folder, A, b, load_joint):
    """Engine walks, then hopsy on the engine's box; the rows of one instance."""
    print(label, flush=True)
    names = None
    if A is None and args.hopsy:
        folder.mkdir(parents=True, exist_ok=True)
        conf = folder / "equilibrium.toml"
        conf.write_text(toml_dumps(engine_config(cfg, "auto", args.draws, args.seed)))
        A, b, names = real_equilibrium(args, conf, folder) or (None, None, None)
    rows, first, tilted = engine_rows(args, label, cfg, folder, A, b, load_joint)
    if not args.hopsy and not args.hopsy_tilted:
        return rows
    why = hopsy_blocker(first, A, names)
    if why:
        return rows + [{"instance": label, "sampler": f"hopsy {k}", "ok": False, "note": why}
                       for k in args.hopsy]
    box = (first["lo"], first["hi"])
    if args.hopsy:
        rows += hopsy_rows(args, label, A, b, box)
    if args.hopsy_tilted and args.tilts and names is None:  # synthetic: J = sum a^2, no reserves
        rows += hopsy_tilted_rows(args, label, A, b, box, tilted)
    return rows


def hopsy_blocker(first, A, names):
    """Why hopsy cannot run on this instance, or None."""
    if first is None:
        return "no engine run succeeded (hopsy samples the engine's box)"
    if A is None:
        return "no (A, b): no interpreter could `import musclespace` (see README)"
    if A.shape[1] != len(first["names"]) or (names is not None and names != first["names"]):
        return "the Python package's actuators are not the run's columns"
    return None


# ------------------------------------------------------------------- report

COLUMNS = ["instance", "sampler", "ok", "d", "draws", "min_ess_bulk", "min_ess_per_cpu_s",
           "min_ess_geyer", "min_ess_geyer_per_cpu_s", "min_ess_per_total_cpu_s",
           "ess_per_draw", "ns_per_step", "max_rhat", "steps", "total_cpu_s", "cpu_s",
           "prep_cpu_s", "burn_cpu_s", "solve_cpu_s", "acceptance", "max_rel_residual",
           "max_bound_violation", "engine_min_ess_bulk", "engine_max_rhat", "engine_status",
           "engine_max_residual", "engine_max_bound_violation", "load", "note"]
TABLES = [("min bulk ESS per CPU-second (hopsy: its sampling CPU)", "min_ess_per_cpu_s"),
          ("min per-chain Geyer ESS per CPU-second (same CPU)", "min_ess_geyer_per_cpu_s"),
          ("min bulk ESS per CPU-second, set-up and burn-in counted", "min_ess_per_total_cpu_s"),
          ("min bulk ESS", "min_ess_bulk"), ("min per-chain Geyer ESS", "min_ess_geyer"),
          ("ESS per draw", "ess_per_draw"),
          ("ns per chain step (billiard: per trajectory)", "ns_per_step"), ("max split-R-hat", "max_rhat"),
          ("CPU seconds, set-up and burn-in counted", "total_cpu_s")]


def fmt(v):
    """4 significant digits; blank for missing."""
    if v is None or v == "":
        return ""
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def write_csv(path, rows):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: f"{r[k]:.7g}" if isinstance(r.get(k), float) else r.get(k, "")
                        for k in COLUMNS})


def md_table(rows, key):
    """Rows = instances, columns = samplers; a failed run is marked `failed`."""
    insts = list(dict.fromkeys(r["instance"] for r in rows))
    samplers = list(dict.fromkeys(r["sampler"] for r in rows))
    cell = {(r["instance"], r["sampler"]): r for r in rows}
    out = ["| instance (d) | " + " | ".join(samplers) + " |",
           "|---" * (len(samplers) + 1) + "|"]
    for i in insts:
        d = next((r.get("d") for r in rows if r["instance"] == i and r.get("d")), "")
        vals = []
        for s in samplers:
            r = cell.get((i, s), {})
            vals.append(fmt(r.get(key)) + ("" if r.get("ok", True) else " (failed)")
                        if r else "")
        out.append(f"| {i} ({d}) | " + " | ".join(vals) + " |")
    return "\n".join(out)


def versions(args):
    """Engine, hopsy, numpy, mcap, Python versions and the CPU."""
    eng = subprocess.run([str(args.binary), "--version"], capture_output=True, text=True)
    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                if ln.startswith("model name")), platform.processor())
    pkgs = {p: importlib.metadata.version(p) for p in ("hopsy", "numpy", "scipy", "mcap")}
    return {"engine": eng.stdout.strip(), **pkgs, "python": platform.python_version(),
            "cpu": f"{cpu}, {os.cpu_count()} cores"}


def write_report(args, rows, loads, started):
    """peers.md (tables per metric, command, date, load, versions) and peers.csv."""
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_csv(args.out.with_suffix(".csv"), rows)
    v = versions(args)
    lines = [
        "# musclespace walks vs hopsy: min bulk ESS per CPU-second", "",
        f"- command: `{' '.join([Path(sys.argv[0]).name] + sys.argv[1:])}`",
        f"- date: {started:%Y-%m-%d %H:%M} (took {time.time() - started.timestamp():.0f} s)",
        f"- machine load (1/5/15 min) at start {loads[0]}, at end {loads[1]}",
        f"- {v['cpu']}; versions: " + ", ".join(f"{k} {v[k]}" for k in v if k != "cpu"),
        f"- {args.draws} draws (hopsy: {args.hopsy_draws or args.draws}) over {CHAINS} "
        "chains, one core; hopsy unrounded, and rounded "
        f"at d <= {args.hopsy_round_max_d}; see benches/peers/README.md "
        "for what is timed; every row is in peers.csv", ""]
    for title, key in TABLES:
        lines += [f"## {title}", "", md_table(rows, key), ""]
    bad = [r for r in rows if not r["ok"] or r.get("note")]
    if bad:
        lines += ["## Failures and notes", ""]
        lines += [f"- {r['instance']}, {r['sampler']}: {'ok' if r['ok'] else 'FAILED'} "
                  f"{r.get('note', '')}" for r in bad]
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out} and {args.out.with_suffix('.csv')}")


# --------------------------------------------------------------------- main

FULL = {"draws": 100_000, "sizes": "5x43,13x92,30x300", "walks": ",".join(WALKS),
        "tilts": "10,100", "load_gammas": "none",
        "hopsy": ",".join(HOPSY), "real": True, "hopsy_round_max_d": 100,
        "out": REPO / "results" / "bench" / "peers.md"}
QUICK = {"draws": 4000, "sizes": "5x43,13x92",
         "walks": "coordinate-hit-and-run,billiard,auto", "tilts": "30", "load_gammas": "1",
         "hopsy": "chrr",
         "real": False,
         "hopsy_round_max_d": 0, "out": REPO / "target" / "peers" / "quick" / "peers.md"}


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true",
                   help="CI size: 4000 draws, 5x43 and 13x92, 3 walks, hopsy CHRR unrounded, "
                        "no real frames; fails unless every run succeeds with feasible draws")
    p.add_argument("--draws", type=int, help="draws per instance over 4 chains (100000)")
    p.add_argument("--sizes", help="comma list of " + ", ".join(SIZES) + " (all)")
    p.add_argument("--walks", help="comma list of engine walks (all five)")
    p.add_argument("--hopsy", help="comma list of chrr, billiard, or 'none' (both)")
    p.add_argument("--tilts", help="comma list of beta > 0: each runs the tilted walks ("
                   + ", ".join(TILTED_WALKS) + ") on the target exp(-beta J), or 'none' "
                   "(10,100; --quick: 30)")
    p.add_argument("--load-gammas", help="comma list of gamma > 0: at each --tilts beta, the "
                   "tilted walks also run the two-term target exp(-beta J - gamma "
                   "(|F|/BW)^2) of a synthetic joint map, or 'none' (none; --quick: 1)")
    p.add_argument("--hopsy-tilted", default=",".join(HOPSY_TILTED),
                   help="comma list of hopsy's Gaussian samplers run at each --tilts beta on "
                        "the synthetic instances (" + ",".join(HOPSY_TILTED) + "), or 'none'")
    p.add_argument("--tilted-walks", default=",".join(TILTED_WALKS),
                   help="comma list of the tilted walks that --tilts and --load-gammas run "
                        "(" + ",".join(TILTED_WALKS) + ")")
    p.add_argument("--hopsy-draws", type=int,
                   help="hopsy's draws per instance, if not --draws (hopsy's 30x300 "
                        "takes hours at 1e5)")
    p.add_argument("--real", action=argparse.BooleanOptionalAction,
                   help="also one real frame per fixture (on)")
    p.add_argument("--hopsy-round-max-d", type=int,
                   help="hopsy also runs after PolyRound's rounding up to this polytope "
                        "dimension (100: not at 30x300, where it takes > 15 CPU-min; "
                        "--quick: 0, unrounded only)")
    p.add_argument("--out", type=Path, help="report .md; the .csv goes beside it")
    p.add_argument("--work", type=Path, default=REPO / "target" / "peers")
    p.add_argument("--binary", type=Path, default=REPO / "target" / "release" / "musclespace")
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--fixtures", type=Path, default=shared_fixtures.shared_dir() / "fixtures")
    p.add_argument("--musclespace-python", type=Path,
                   default=REPO / "target" / "pyvenv" / "bin" / "python",
                   help="an interpreter with the musclespace package (real frames' A, b)")
    p.add_argument("--keep-samples", action="store_true", help="keep the runs' samples.mcap")
    args = p.parse_args()
    # Configs name their bundle relative to their own folder: keep paths absolute.
    args.work = args.work.resolve()
    for key, value in (QUICK if args.quick else FULL).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    args.sizes = [s for s in args.sizes.split(",") if s]
    args.walks = [w for w in args.walks.split(",") if w]
    args.hopsy = [h for h in args.hopsy.split(",") if h and h != "none"]
    args.hopsy_tilted = [h for h in args.hopsy_tilted.split(",") if h and h != "none"]
    args.tilted_walks = [w for w in args.tilted_walks.split(",") if w and w != "none"]
    try:
        args.tilts = [float(b) for b in args.tilts.split(",") if b and b != "none"]
    except ValueError:
        p.error(f"--tilts: not a list of numbers: {args.tilts}")
    try:
        args.load_gammas = [float(g) for g in args.load_gammas.split(",") if g and g != "none"]
    except ValueError:
        p.error(f"--load-gammas: not a list of numbers: {args.load_gammas}")
    if any(not (g > 0) for g in args.load_gammas):
        p.error("--load-gammas: every gamma must be > 0 (0 is the effort tilt of --tilts)")
    if args.load_gammas and not args.tilts:
        p.error("--load-gammas needs --tilts (the effort weight of the two-term target)")
    if any(not (b > 0) for b in args.tilts):
        p.error("--tilts: every beta must be > 0 (beta = 0 is the uniform target of --walks)")
    for name, got, known in (("size", args.sizes, SIZES), ("walk", args.walks, WALKS),
                             ("hopsy sampler", args.hopsy, HOPSY),
                             ("hopsy tilted sampler", args.hopsy_tilted, HOPSY_TILTED),
                             ("tilted walk", args.tilted_walks, TILTED_WALKS)):
        if set(got) - set(known):
            p.error(f"unknown {name}: {', '.join(sorted(set(got) - set(known)))}")
    return args


def main():
    args = parse_args()
    if not args.binary.is_file():
        sys.exit(f"{args.binary} not found: cargo build --release --bin musclespace")
    selftest_ess()  # the ESS code on known answers, before it is trusted
    started, load0 = datetime.datetime.now(), os.getloadavg()
    rows = []
    for label, cfg, folder, A, b, knee in instances(args):
        rows += run_instance(args, label, cfg, folder, A, b, knee)
    loads = [" / ".join(f"{x:.2f}" for x in load) for load in (load0, os.getloadavg())]
    write_report(args, rows, loads, started)
    failed = [r for r in rows if not r["ok"]]
    for r in failed:
        print(f"FAILED: {r['instance']}, {r['sampler']}: {r['note']}")
    if args.quick and failed:
        sys.exit(1)


if __name__ == "__main__":
    main()
