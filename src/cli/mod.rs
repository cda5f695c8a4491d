//! The terminal side of the commands: output locks and `run.json`, what a
//! command prints, and its exit code. The computation is in `pipeline`,
//! the files in `commands`; `main.rs` parses arguments and dispatches here.

pub mod campaign;
mod reduce;

pub use reduce::reduce;

use crate::commands::solve;
use crate::config::LoadedConfig;
use crate::error::Result;
use crate::exit::Exit;
use crate::progress::ProgressMode;
use std::path::{Path, PathBuf};

/// Pairs `configs` with their measured files (one file for all, or one
/// each) and marks the 1-based `hold_out` trials.
pub fn calibrate_trials(
    configs: &[PathBuf],
    measured: &[PathBuf],
    hold_out: &[usize],
) -> Result<Vec<(PathBuf, PathBuf, bool)>> {
    if measured.len() != 1 && measured.len() != configs.len() {
        return Err(crate::commands::calibrate::arg_error(format!(
            "--measured given {} times for {} configs: give one file for every trial, or one per config in CONFIG order",
            measured.len(),
            configs.len()
        )));
    }
    if let Some(&k) = hold_out.iter().find(|&&k| k == 0 || k > configs.len()) {
        return Err(crate::commands::calibrate::arg_error(format!(
            "--hold-out {k}: trials are numbered 1..={} in CONFIG order",
            configs.len()
        )));
    }
    Ok(configs
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let m = &measured[if measured.len() == 1 { 0 } else { i }];
            (c.clone(), m.clone(), hold_out.contains(&(i + 1)))
        })
        .collect())
}

/// What a calibrate folder was written from (its `run.json` hash): every
/// config's text and the command's arguments.
fn calibrate_identity(configs: &[PathBuf], args: &str) -> Result<String> {
    let mut text = String::new();
    for c in configs {
        text.push_str(&LoadedConfig::load(c)?.text);
        text.push('\n');
    }
    text.push_str(args);
    Ok(text)
}

/// `calibrate`: runs it, prints each evaluation and the chosen weights,
/// writes its files.
pub fn calibrate(
    args: &crate::commands::calibrate::CalibrateArgs,
    out: &Path,
    force: bool,
) -> Result<Exit> {
    use crate::commands::calibrate as cal;
    let configs: Vec<PathBuf> = args.trials.iter().map(|t| t.config.clone()).collect();
    let identity = calibrate_identity(&configs, &format!("{args:?}"))?;
    // A folder it may not write is refused before the long work; the folder
    // is locked and claimed only once that work succeeded, so refused
    // arguments or a failed calibration create or change nothing.
    if out.is_dir() {
        crate::output::check_claim(out, "calibrate", &identity, force)?;
    }
    let c = cal::calibrate(args, &mut |line| eprintln!("{line}"))?;
    let _lock = crate::output::OutputLock::acquire(out)?;
    crate::output::claim_output(out, "calibrate", &identity, None, force)?;
    let files = cal::write(&c, args, out)?;
    crate::output::finish_output(out, "calibrate", &identity, None, true)?;
    let e = &c.evaluations[c.best];
    let with_gamma = args.gammas.iter().any(|&g| g > 0.0);
    let gamma = if with_gamma {
        format!(
            ", gamma = {} (in [{}, {}])",
            e.gamma, c.bracket_gamma.0, c.bracket_gamma.1
        )
    } else {
        String::new()
    };
    println!(
        "chosen beta = {}{gamma} (CRPS {:.4} BW over {} fit frames, measured force inside q05-q95 on {:.2} of them; the beta minimum lies in [{}, {}]){}",
        e.beta,
        e.fit.crps_bw,
        e.fit.frames,
        e.fit.inside_q05_q95,
        c.bracket.0,
        c.bracket.1,
        if c.at_edge {
            "; at the edge of the grid: widen --betas / --gammas"
        } else {
            ""
        }
    );
    if e.held_out.frames > 0 {
        println!(
            "held-out frames ({}) at those weights: CRPS {:.4} BW, measured force inside q05-q95 on {:.2}, inside min-max on {:.2}",
            e.held_out.frames, e.held_out.crps_bw, e.held_out.inside_q05_q95, e.held_out.inside_min_max
        );
    }
    let bad: Vec<String> = c
        .evaluations
        .iter()
        .filter(|e| !e.converged())
        .map(|e| cal::weights_label(e.beta, e.gamma, with_gamma))
        .collect();
    if !bad.is_empty() {
        println!(
            "not converged at {} (some frames miss the R-hat / ESS targets: see calibration.csv; more draws per frame or a stop rule help)",
            bad.join(", ")
        );
    }
    for f in files {
        println!("wrote {}", f.display());
    }
    Ok(Exit::Success)
}

/// `calibrate --simulate BETA [--simulate-gamma G]`: one simulated
/// reference per config, in `out`.
pub fn simulate_reference(
    configs: &[PathBuf],
    args: &crate::commands::calibrate::CalibrateArgs,
    (beta, gamma): (f64, f64),
    seed: Option<u64>,
    out: &Path,
    force: bool,
) -> Result<Exit> {
    use crate::commands::calibrate as cal;
    for (flag, v) in [("--simulate", beta), ("--simulate-gamma", gamma)] {
        if !(v.is_finite() && (0.0..=cal::MAX_SIMULATED_WEIGHT).contains(&v)) {
            return Err(cal::arg_error(format!(
                "{flag} must be a finite weight in [0, {:e}], got {v}",
                cal::MAX_SIMULATED_WEIGHT
            )));
        }
    }
    // Every config is checked before the folder is touched: a refused one
    // leaves nothing.
    for c in configs {
        let lc = LoadedConfig::load(c)?;
        crate::pipeline::RunPlan::from_config(&lc, &Default::default())?;
        crate::pipeline::preflight::check(&lc, &crate::load::problem(&lc)?.0)?;
    }
    // Simulated references gather in one folder (one file per weights and
    // seed), so the folder is locked but not claimed; another command's
    // folder (a run's) is refused.
    let _lock = crate::output::OutputLock::acquire(out)?;
    crate::output::refuse_other_command(out, "calibrate --simulate", force)?;
    for c in configs {
        let lc = LoadedConfig::load(c)?;
        let plan = crate::pipeline::RunPlan::from_config(&lc, &Default::default())?;
        let seed = seed.unwrap_or_else(|| plan.sampling().seed() + 1);
        let rows = cal::simulate_reference(c, args, (beta, gamma), seed)?;
        let stem = c.file_stem().and_then(|s| s.to_str()).unwrap_or("run");
        let g = if gamma > 0.0 {
            format!("_gamma{gamma}")
        } else {
            String::new()
        };
        let path = out.join(format!(
            "simulated_{}_{stem}_beta{beta}{g}_seed{seed}.csv",
            args.joint
        ));
        let mut csv = String::from("time,force\n");
        for (t, f) in rows {
            csv.push_str(&format!("{t},{f}\n"));
        }
        crate::output::write_atomic(&path, csv.as_bytes())?;
        println!(
            "wrote {} (simulated at beta = {beta}{}, seed {seed}: not measured data)",
            path.display(),
            if gamma > 0.0 {
                format!(", gamma = {gamma}")
            } else {
                String::new()
            }
        );
    }
    Ok(Exit::Success)
}

/// `musclespace prepare ARGS`: `$MUSCLESPACE_PYTHON` (default `python3`)
/// `-m musclespace.prepare ARGS`, its exit code passed on; without the
/// package, says how to install it (exit 1).
pub fn prepare(args: &[std::ffi::OsString]) -> Result<Exit> {
    let python = std::env::var_os("MUSCLESPACE_PYTHON").unwrap_or_else(|| "python3".into());
    let probe = std::process::Command::new(&python)
        .args(["-c", "import musclespace.prepare"])
        .output();
    let missing = match &probe {
        Err(e) => Some(format!("cannot start {}: {e}", python.to_string_lossy())),
        Ok(o) if !o.status.success() => Some(String::from_utf8_lossy(&o.stderr).trim().to_string()),
        Ok(_) => None,
    };
    if let Some(why) = missing {
        crate::bail!(
            "prepare is the Python package's (musclespace.prepare), and {} cannot import it: {}\n\
             install it with: pip install 'musclespace[opensim]' (from this repository: \
             pip install maturin && maturin build --release -m python/Cargo.toml -o target/wheels \
             && pip install 'target/wheels/musclespace-<version>.whl[opensim]'); \
             MUSCLESPACE_PYTHON names another interpreter",
            python.to_string_lossy(),
            why.lines().last().unwrap_or("")
        );
    }
    let status = std::process::Command::new(&python)
        .args(["-m", "musclespace.prepare"])
        .args(args)
        .status()?;
    Ok(match status.code() {
        Some(0) => Exit::Success,
        Some(2) => Exit::Config,
        Some(3) => Exit::Input,
        Some(4) => Exit::Partial,
        _ => Exit::Other,
    })
}

pub fn default_out(config: &Path) -> PathBuf {
    let stem = config.file_stem().and_then(|s| s.to_str()).unwrap_or("run");
    Path::new("out").join(stem)
}

pub fn example_config() -> Result<LoadedConfig> {
    Ok(LoadedConfig::from_str(
        crate::example::EXAMPLE_CONFIG,
        Path::new("builtin:configs/example.toml"),
        Path::new("."),
    )?)
}

/// `config check`: the problem size, notes, and the resource plan (refused
/// when it cannot fit).
pub fn config_check(config: &Path, out: Option<PathBuf>, threads: Option<usize>) -> Result<Exit> {
    let lc = LoadedConfig::load(config)?;
    let (inputs, spec) = crate::load::problem(&lc)?;
    crate::pipeline::tilt::check_inputs(&lc, &inputs)?;
    crate::pipeline::preflight::check(&lc, &inputs)?;
    let out = out.unwrap_or_else(|| default_out(config));
    let plan = crate::resources::plan_of(&lc.config, &inputs, &spec, threads);
    println!(
        "{}: ok; {} frames ({}..{} s), {} muscles, {} coordinates ({}), {} reserves, {} root residuals ({})",
        config.display(),
        spec.frames.len(),
        inputs.times_s[spec.frames[0]],
        inputs.times_s[*spec.frames.last().expect("non-empty")],
        spec.n_muscles(),
        spec.n_rows(),
        spec.coord_names.join(", "),
        spec.reserves.len(),
        spec.root_names.len(),
        spec.root_names.join(", ")
    );
    for n in &inputs.notes {
        println!("note: {n}");
    }
    for line in plan.lines() {
        println!("{line}");
    }
    crate::resources::check(&plan, lc.config.output.max_memory_mib, &lc.path, &out)?;
    Ok(Exit::Success)
}

pub fn solve(lc: &LoadedConfig, out: &Path, progress: ProgressMode, force: bool) -> Result<Exit> {
    let started = std::time::Instant::now();
    // A refused config or bad input leaves no folder: it is created, locked
    // and claimed once the solve succeeded.
    let outcome = solve::solve(lc, progress)?;
    let _lock = crate::output::OutputLock::acquire(out)?;
    announce(out, progress);
    crate::output::claim_output(out, "solve", &lc.text, None, force)?;
    crate::files::solve::write(&outcome, lc, out)?;
    print_notes_and_warnings(&outcome);
    let bad = outcome.n_not_optimal();
    let failed = outcome.failed_checks();
    crate::output::finish_output(out, "solve", &lc.text, None, bad == 0)?;
    println!(
        "solved {} frames ({} muscles, {} coordinates) in {:.2} s: {} optimal, {} not; results in {}",
        outcome.solutions.len(),
        outcome.spec.n_muscles(),
        outcome.spec.n_rows(),
        started.elapsed().as_secs_f64(),
        outcome.solutions.len() - bad,
        bad,
        out.display()
    );
    say_failed_checks(&failed);
    Ok(Exit::partial_unless(bad == 0 && failed.is_empty()))
}

pub fn run(
    lc: &LoadedConfig,
    out: &Path,
    progress: ProgressMode,
    threads: Option<usize>,
    force: bool,
) -> Result<Exit> {
    let started = std::time::Instant::now();
    let done = crate::commands::run::run_folder(lc, out, progress, threads, force)?;
    let outcome = &done.outcome;
    for line in crate::commands::run::frame_lines(outcome) {
        println!("{line}");
    }
    print_notes_and_warnings(&outcome.solved);
    println!(
        "sampled {} of {} frames ({} actuators) in {:.2} s; diagnostics in {}",
        outcome.frames.len() - done.skipped,
        outcome.frames.len(),
        outcome.solved.spec.n_actuators(),
        started.elapsed().as_secs_f64(),
        out.join("diagnostics.csv").display()
    );
    if let Some(peak) = crate::resources::peak_rss() {
        eprintln!(
            "peak memory: {:.1} MiB (planned at most {:.1} MiB)",
            peak as f64 / 1048576.0,
            done.plan.memory_bytes() as f64 / 1048576.0
        );
    }
    println!("{}", crate::commands::run::convergence_line(outcome));
    say_failed_checks(&outcome.solved.failed_checks());
    Ok(done.exit)
}

/// The inputs' notes, the frames that are not optimal and the input checks
/// that are not ok, on stderr.
fn print_notes_and_warnings(outcome: &crate::pipeline::SolveOutcome) {
    for n in &outcome.inputs.notes {
        eprintln!("note: {n}");
    }
    for line in solve::report_problems(outcome) {
        eprintln!("warning: {line}");
    }
    for line in solve::report_checks(outcome) {
        eprintln!("warning: {line}");
    }
}

/// The last word on failed input checks (they make the exit code 4).
fn say_failed_checks(failed: &[&str]) {
    if !failed.is_empty() {
        println!(
            "input checks failed: {} (solve_summary.json 'input_checks'); these results rest on inputs that do not make physical sense",
            failed.join(", ")
        );
    }
}

/// With progress on, says where the output goes (once its lock is held).
fn announce(out: &Path, progress: ProgressMode) {
    if progress != ProgressMode::None {
        eprintln!("writing into {} (locked)", out.display());
    }
}
