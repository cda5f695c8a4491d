//! The `musclespace` command line.
//!
//! Exit codes: 0 success, 2 config error, 3 input error, 4 partial (some
//! frames infeasible or in numerical trouble; their status is in the summary),
//! 1 anything else.

#![deny(dead_code)]

use anyhow::Result;
use clap::{Parser, Subcommand};
use musclespace::commands::solve;
use musclespace::config::{LoadedConfig, TEMPLATE};
use musclespace::exit::Exit;
use musclespace::progress::ProgressMode;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "musclespace",
    version,
    about = "Samples the solution space of muscle activations in gait simulations"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Worker threads (default: all cores).
    #[arg(long, global = true)]
    threads: Option<usize>,
    /// Progress display: a bar on a terminal, log lines otherwise.
    #[arg(long, global = true, value_enum, default_value = "auto")]
    progress: ProgressMode,
    /// Replace an --out folder that holds another config's output.
    #[arg(long, global = true)]
    force: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Static optimization (J_act) and the LP range of every muscle, per frame.
    Solve {
        config: PathBuf,
        /// Output folder (default: `out/<config name>`).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Samples every frame's solution space (needs a [sampling] table);
    /// without CONFIG, the built-in example.
    Run {
        config: Option<PathBuf>,
        /// Output folder (default: `out/<config name>`).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Reduces stored samples (one or more shards of one run) to tables and plots.
    Reduce {
        #[arg(required = true)]
        files: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// Measured joint force (CSV `time,force` or .sto) for Met_close, J_met, RMSE/R².
        #[arg(long)]
        measured: Option<PathBuf>,
        /// Joint of the measured force (default: the run's first reduced joint).
        #[arg(long)]
        joint: Option<String>,
        /// Unit of the measured force.
        #[arg(long, default_value = "N", value_parser = ["N", "BW"])]
        measured_unit: String,
        /// Label of the `--measured` force in tables and plots (default
        /// "reference"; say "measured" only for measured data).
        #[arg(long)]
        reference_label: Option<String>,
        /// Further force trajectories for the RMSE/R² table, as NAME=FILE
        /// (CSV `time,force` in N), e.g. `--trajectory j_fmatch=forces.csv`.
        #[arg(long = "trajectory", value_name = "NAME=FILE")]
        trajectories: Vec<String>,
    },
    /// `run` on the built-in example (gait10dof18musc walking).
    Example {
        #[arg(long, default_value = "out/example")]
        out: PathBuf,
    },
    /// Config helpers.
    Config {
        #[command(subcommand)]
        action: ConfigAction,
    },
    /// Sharded campaigns: plan, run locally, submit to Slurm, merge, status.
    Campaign {
        #[command(subcommand)]
        action: CampaignAction,
    },
    /// One shard of a campaign (what a Slurm array task runs).
    Shard {
        #[command(subcommand)]
        action: ShardAction,
    },
}

#[derive(Subcommand)]
enum CampaignAction {
    /// Expands a campaign file into a folder of shards (manifest.json) and
    /// prints the shard count and an estimated core-hours figure.
    Plan {
        campaign: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Skip the calibration (no estimate.json).
        #[arg(long)]
        no_calibrate: bool,
    },
    /// Runs every not-done shard here (all cores), then merges.
    Run {
        dir: PathBuf,
        /// Do not merge at the end.
        #[arg(long)]
        no_merge: bool,
    },
    /// Submits the not-done shards as a Slurm array plus an afterok merge job.
    Submit {
        dir: PathBuf,
        #[arg(long)]
        partition: Option<String>,
        /// Time limit per task (sbatch --time, e.g. 02:00:00).
        #[arg(long)]
        time: Option<String>,
        /// Memory per task (sbatch --mem, e.g. 4G).
        #[arg(long)]
        mem: Option<String>,
        /// At most K tasks at once (--array=...%K).
        #[arg(long)]
        max_parallel: Option<usize>,
        /// CPUs per task (threads of each shard).
        #[arg(long, default_value_t = 1)]
        cpus_per_task: usize,
    },
    /// Merges the shards' reducer states (every shard must be done).
    Merge { dir: PathBuf },
    /// Done / running / failed / missing shards, plus squeue when available.
    Status { dir: PathBuf },
}

#[derive(Subcommand)]
enum ShardAction {
    /// Runs shard K (skipped when already done).
    Run {
        dir: PathBuf,
        #[arg(long)]
        index: usize,
    },
}

#[derive(Subcommand)]
enum ConfigAction {
    /// Prints the commented default config.
    Template,
    /// Validates a config and the inputs it points at, and prints the
    /// planned memory and disk use (refused when it cannot fit).
    Check {
        config: PathBuf,
        /// Output folder whose file system the disk plan is checked against
        /// (default: the one `run` would use).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Some(n) = cli.threads {
        if let Err(e) = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
        {
            eprintln!("error: cannot set {n} threads: {e}");
            return Exit::Other.into();
        }
    }
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            Exit::of_error(&e).into()
        }
    }
}

fn default_out(config: &Path) -> PathBuf {
    let stem = config.file_stem().and_then(|s| s.to_str()).unwrap_or("run");
    Path::new("out").join(stem)
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Config {
            action: ConfigAction::Template,
        } => {
            print!("{TEMPLATE}");
            Ok(Exit::Success.into())
        }
        Command::Config {
            action: ConfigAction::Check { config, out },
        } => config_check(&config, out, cli.threads),
        Command::Solve { config, out } => {
            let lc = LoadedConfig::load(&config)?;
            let out = out.unwrap_or_else(|| default_out(&config));
            solve_and_write(&lc, &out, cli.progress, cli.force)
        }
        Command::Reduce {
            files,
            out,
            measured,
            joint,
            measured_unit,
            reference_label,
            trajectories,
        } => reduce_cmd(
            &files,
            &out,
            measured.map(|path| musclespace::commands::reduce::MeasuredArg {
                path,
                unit: if measured_unit == "BW" {
                    musclespace::inputs::measured::ForceUnit::BodyWeight
                } else {
                    musclespace::inputs::measured::ForceUnit::Newton
                },
                joint,
                label: reference_label,
            }),
            &trajectories,
            cli.force,
        ),
        Command::Campaign { action } => campaign(action, cli.progress),
        Command::Shard {
            action: ShardAction::Run { dir, index },
        } => shard_run(&dir, index, cli.progress),
        Command::Example { out } => run_and_write(
            &example_config()?,
            &out,
            cli.progress,
            cli.threads.is_some(),
            cli.force,
        ),
        Command::Run { config: None, out } => {
            let out = out.unwrap_or_else(|| PathBuf::from("out/example"));
            run_and_write(
                &example_config()?,
                &out,
                cli.progress,
                cli.threads.is_some(),
                cli.force,
            )
        }
        Command::Run {
            config: Some(config),
            out,
        } => {
            let lc = LoadedConfig::load(&config)?;
            let out = out.unwrap_or_else(|| default_out(&config));
            run_and_write(&lc, &out, cli.progress, cli.threads.is_some(), cli.force)
        }
    }
}

/// `config check`: the problem size, notes, and the resource plan (refused
/// when it cannot fit).
fn config_check(config: &Path, out: Option<PathBuf>, threads: Option<usize>) -> Result<ExitCode> {
    let lc = LoadedConfig::load(config)?;
    let (inputs, spec) = musclespace::load::problem(&lc)?;
    let out = out.unwrap_or_else(|| default_out(config));
    let plan = resource_plan(&lc, &inputs, &spec, threads);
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
    musclespace::resources::check(&plan, lc.config.output.max_memory_mib, &lc.path, &out)?;
    Ok(Exit::Success.into())
}

/// `reduce`: tables, plots and manifest of stored samples into `out`.
fn reduce_cmd(
    files: &[PathBuf],
    out: &Path,
    m: Option<musclespace::commands::reduce::MeasuredArg>,
    trajectories: &[String],
    force: bool,
) -> Result<ExitCode> {
    use musclespace::commands::reduce::{
        reduce_files, run_frames_of, supplied_trajectory, write_tables_with, RunFrames,
    };
    let (tables, notes) = reduce_files(files, m.as_ref())?;
    for n in &notes {
        eprintln!("warning: {n}");
    }
    let mut supplied = Vec::new();
    for t in trajectories {
        let Some((name, file)) = t.split_once('=') else {
            anyhow::bail!("--trajectory '{t}': expected NAME=FILE");
        };
        supplied.push(supplied_trajectory(&tables, name, Path::new(file))?);
    }
    let (frames, muscles) = run_frames_of(files)?;
    // The folder is replaced whole, so it must not hold an input.
    let out_abs = std::fs::canonicalize(out).ok();
    if let Some(f) = files.iter().find(|f| {
        let f = std::fs::canonicalize(f).unwrap_or_else(|_| f.to_path_buf());
        out_abs.as_ref().is_some_and(|o| f.starts_with(o))
    }) {
        anyhow::bail!(
            "--out {} holds the input {}; reduce into another folder",
            out.display(),
            f.display()
        );
    }
    let _lock = musclespace::output::OutputLock::acquire(out)?;
    // What identifies "the same reduction" for the folder's run.json.
    let what = format!(
        "reduce {files:?} measured={:?} trajectories={trajectories:?}",
        m.as_ref().map(|m| (&m.path, m.unit, &m.joint, &m.label))
    );
    musclespace::output::claim_output(out, "reduce", &what, None, force)?;
    write_tables_with(
        &tables,
        out,
        Some(RunFrames {
            frames: &frames,
            muscle_names: &muscles,
        }),
        &supplied,
    )?;
    println!(
        "reduced {} frames from {} file(s); tables, plots and manifest.json in {}",
        tables.frames.len(),
        files.len(),
        out.display()
    );
    // An incomplete file or frames short of their draws: partial (exit 4).
    let partial = !notes.is_empty();
    musclespace::output::finish_output(out, "reduce", &what, None, !partial)?;
    Ok(Exit::partial_unless(!partial).into())
}

fn campaign(action: CampaignAction, progress: ProgressMode) -> Result<ExitCode> {
    use musclespace::campaign::{merge, slurm};
    match action {
        CampaignAction::Plan {
            campaign,
            out,
            no_calibrate,
        } => campaign_plan(&campaign, &out, no_calibrate),
        CampaignAction::Run { dir, no_merge } => campaign_run(&dir, no_merge, progress),
        CampaignAction::Submit {
            dir,
            partition,
            time,
            mem,
            max_parallel,
            cpus_per_task,
        } => {
            let o = slurm::SubmitOptions {
                partition,
                time,
                mem,
                max_parallel,
                cpus_per_task,
                exe: None,
            };
            let s = slurm::submit(&dir, &o)?;
            match &s.array_job {
                Some(a) => println!(
                    "submitted array job {a} (shards {}) and merge job {} (afterok:{a})",
                    s.array_spec, s.merge_job
                ),
                None => println!("every shard is done; submitted merge job {}", s.merge_job),
            }
            Ok(Exit::Success.into())
        }
        CampaignAction::Merge { dir } => {
            let o = merge::merge(&dir)?;
            println!(
                "merged {} runs into {}; per-shard summary in summary.csv",
                o.runs.len(),
                dir.join("results").display()
            );
            Ok(Exit::Success.into())
        }
        CampaignAction::Status { dir } => campaign_status(&dir),
    }
}

/// `shard run`: one shard of a campaign, unless it is done.
fn shard_run(dir: &Path, index: usize, progress: ProgressMode) -> Result<ExitCode> {
    use musclespace::campaign::shard::{run_shard, ShardOutcome};
    match run_shard(dir, index, progress)? {
        ShardOutcome::AlreadyDone => println!("shard {index}: already done"),
        ShardOutcome::Ran(r) => println!(
            "shard {index} ({}: frames {}..{}, chains {}..{}): {} frames sampled, {} skipped, {:.2} s wall, {:.2} s core",
            r.run, r.frames[0], r.frames[1], r.chains[0], r.chains[1],
            r.frames_sampled, r.frames_skipped, r.wall_s, r.core_s
        ),
    }
    Ok(Exit::Success.into())
}

/// `campaign plan`: the shard manifest and, calibrated, the cost estimate.
fn campaign_plan(campaign: &Path, out: &Path, no_calibrate: bool) -> Result<ExitCode> {
    use musclespace::campaign::plan;
    let p = plan::plan(campaign, out, !no_calibrate)?;
    let m = &p.manifest;
    println!(
        "{}: {} runs, {} shards ({} frames x {} chains per shard) in {}",
        m.name,
        m.runs.len(),
        m.shards.len(),
        m.shard_size.frames,
        m.shard_size.chains,
        out.display()
    );
    if let Some(e) = &p.estimate {
        println!(
            "estimated {:.4} core-hours ({:.0} core-s; calibration: {} chain steps per walk and input)",
            e.core_hours,
            e.core_hours * 3600.0,
            e.calibration_steps
        );
    }
    Ok(Exit::Success.into())
}

/// `campaign run`: every shard that is not done, here, then the merge.
fn campaign_run(dir: &Path, no_merge: bool, progress: ProgressMode) -> Result<ExitCode> {
    use musclespace::campaign::run_all;
    let o = run_all(dir, progress, !no_merge)?;
    for (k, s) in &o.ran {
        println!("shard {k}: done in {s:.2} s");
    }
    for (k, e) in &o.failed {
        eprintln!("shard {k}: failed: {e}");
    }
    println!(
        "{} shards run, {} already done, {} failed{}",
        o.ran.len(),
        o.already_done,
        o.failed.len(),
        if o.merged.is_some() {
            format!("; merged into {}", dir.join("results").display())
        } else {
            String::new()
        }
    );
    Ok(if o.failed.is_empty() {
        Exit::Success.into()
    } else {
        Exit::Other.into()
    })
}

/// `campaign status`: every shard's state from the files, and the queue.
fn campaign_status(dir: &Path) -> Result<ExitCode> {
    use musclespace::campaign::{plan, shard, slurm};
    let m = plan::Manifest::load(dir)?;
    let st = shard::states(&m, dir);
    let mut counts: std::collections::BTreeMap<&str, usize> = Default::default();
    for (k, s) in st.iter().enumerate() {
        *counts.entry(s.name()).or_default() += 1;
        let sh = &m.shards[k];
        let detail = match s {
            shard::ShardState::Done(r) => {
                format!(
                    "{:.2} s wall, {:.2} s core on {}",
                    r.wall_s, r.core_s, r.host
                )
            }
            shard::ShardState::Running(o) | shard::ShardState::Interrupted(o) => o.clone(),
            shard::ShardState::Failed(e) | shard::ShardState::Damaged(e) => e.clone(),
            shard::ShardState::Missing => String::new(),
        };
        println!(
            "shard {k:4} {} frames {}..{} chains {}..{}: {} {detail}",
            m.runs[sh.run].entry.id,
            sh.frames[0],
            sh.frames[1],
            sh.chains[0],
            sh.chains[1],
            s.name()
        );
    }
    let c: Vec<String> = counts.iter().map(|(k, v)| format!("{v} {k}")).collect();
    println!("{} shards: {}", st.len(), c.join(", "));
    match slurm::squeue(dir) {
        None => println!("squeue: not available"),
        Some(lines) if lines.is_empty() => println!("squeue: no recorded jobs queued"),
        Some(lines) => {
            for l in lines {
                println!("squeue: {l}");
            }
        }
    }
    // Failed or damaged shards make the status a partial result (exit 4), for scripts.
    let failed = st.iter().any(|s| {
        matches!(
            s,
            shard::ShardState::Failed(_) | shard::ShardState::Damaged(_)
        )
    });
    Ok(Exit::partial_unless(!failed).into())
}

fn example_config() -> Result<LoadedConfig> {
    Ok(LoadedConfig::from_str(
        musclespace::example::EXAMPLE_CONFIG,
        Path::new("builtin:configs/example.toml"),
        Path::new("."),
    )?)
}

fn run_and_write(
    lc: &LoadedConfig,
    out: &Path,
    progress: ProgressMode,
    threads_set: bool,
    force: bool,
) -> Result<ExitCode> {
    let started = std::time::Instant::now();
    // Bad inputs are input errors (exit 3), and a plan that cannot fit a
    // config error (exit 2), before the folder is created or touched.
    let (inputs, spec) = musclespace::load::problem(lc)?;
    let threads = lc.config.sampling.as_ref().and_then(|s| s.threads);
    let plan = resource_plan(lc, &inputs, &spec, if threads_set { None } else { threads });
    drop((inputs, spec));
    musclespace::resources::check(&plan, lc.config.output.max_memory_mib, &lc.path, out)?;
    let _lock = musclespace::output::OutputLock::acquire(out)?;
    let seed = lc.config.sampling.as_ref().map(|s| s.seed);
    musclespace::output::claim_output(out, "run", &lc.text, seed, force)?;
    announce(out, progress);
    if progress != ProgressMode::None {
        for line in plan.lines() {
            eprintln!("{line}");
        }
    }
    let outcome = match threads {
        // The config's thread count applies unless --threads was given.
        Some(n) if !threads_set => rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()?
            .install(|| musclespace::commands::run::run_to_dir(lc, out, progress))?,
        _ => musclespace::commands::run::run_to_dir(lc, out, progress)?,
    };
    for line in musclespace::commands::run::frame_lines(&outcome) {
        println!("{line}");
    }
    for n in &outcome.solved.inputs.notes {
        eprintln!("note: {n}");
    }
    for line in solve::report_problems(&outcome.solved) {
        eprintln!("warning: {line}");
    }
    let skipped = outcome
        .frames
        .iter()
        .filter(|f| matches!(f, musclespace::commands::run::FrameRun::Skipped(_)))
        .count();
    println!(
        "sampled {} of {} frames ({} actuators) in {:.2} s; diagnostics in {}",
        outcome.frames.len() - skipped,
        outcome.frames.len(),
        outcome.solved.spec.n_actuators(),
        started.elapsed().as_secs_f64(),
        out.join("diagnostics.csv").display()
    );
    // Draws beyond the equality tolerance make the run partial, like a skipped frame.
    let drifted = outcome.frames.iter().any(|f| match f {
        musclespace::commands::run::FrameRun::Sampled {
            diagnostics,
            reports,
            ..
        } => {
            musclespace::commands::run::FrameVerdict::of(diagnostics, reports).residual_failures > 0
        }
        _ => false,
    });
    if let Some(peak) = musclespace::resources::peak_rss() {
        eprintln!(
            "peak memory: {:.1} MiB (planned at most {:.1} MiB)",
            peak as f64 / 1048576.0,
            plan.memory_bytes() as f64 / 1048576.0
        );
    }
    println!("{}", musclespace::commands::run::convergence_line(&outcome));
    musclespace::output::finish_output(out, "run", &lc.text, seed, skipped == 0 && !drifted)?;
    Ok(Exit::partial_unless(skipped == 0 && !drifted).into())
}

/// The plan of a run of `lc` with `threads` (None: the global pool's).
fn resource_plan(
    lc: &LoadedConfig,
    inputs: &musclespace::inputs::Inputs,
    spec: &musclespace::problem::ProblemSpec,
    threads: Option<usize>,
) -> musclespace::resources::Plan {
    let size = musclespace::resources::ProblemSize::of(inputs, spec);
    let threads = threads.unwrap_or_else(rayon::current_num_threads);
    musclespace::resources::plan(&lc.config, size, threads)
}

/// With progress on, says where the output goes (once its lock is held).
fn announce(out: &Path, progress: ProgressMode) {
    if progress != ProgressMode::None {
        eprintln!("writing into {} (locked)", out.display());
    }
}

fn solve_and_write(
    lc: &LoadedConfig,
    out: &Path,
    progress: ProgressMode,
    force: bool,
) -> Result<ExitCode> {
    let started = std::time::Instant::now();
    let _lock = musclespace::output::OutputLock::acquire(out)?;
    announce(out, progress);
    let outcome = solve::solve(lc, progress)?;
    musclespace::output::claim_output(out, "solve", &lc.text, None, force)?;
    solve::write(&outcome, lc, out)?;
    for n in &outcome.inputs.notes {
        eprintln!("note: {n}");
    }
    for line in solve::report_problems(&outcome) {
        eprintln!("warning: {line}");
    }
    let bad = outcome.n_not_optimal();
    musclespace::output::finish_output(out, "solve", &lc.text, None, bad == 0)?;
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
    Ok(Exit::partial_unless(bad == 0).into())
}
