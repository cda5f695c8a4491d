//! The `musclespace` command line.
//!
//! Exit codes: 0 success, 2 config error, 3 input error, 4 partial (some
//! frames infeasible or in numerical trouble; their status is in the summary),
//! 1 anything else.

#![deny(dead_code)]

use clap::{Parser, Subcommand};
use musclespace::cli;
use musclespace::config::{LoadedConfig, TEMPLATE};
use musclespace::error::Result;
use musclespace::exit::Exit;
use musclespace::progress::ProgressMode;
use std::path::PathBuf;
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
    /// Fits the tilt's weights (`sampling.tilt`: effort beta, and with
    /// --gammas the joint-load gamma) to a measured joint force: the CRPS
    /// of the sampled force distribution per frame, averaged, over a
    /// (beta, gamma) grid refined by bisection; fit and held-out frames
    /// (--hold-out, --fit-window) scored apart; writes the score surface
    /// (CSV, PNG).
    Calibrate(CalibrateCli),
    /// `run` on the built-in example (gait10dof18musc walking).
    Example {
        #[arg(long, default_value = "out/example")]
        out: PathBuf,
    },
    /// From an AddBiomechanics subject folder (or OpenSim model, IK and
    /// loads files) to checked bundles and ready configs, one per gait
    /// cycle: runs `python3 -m musclespace.prepare ARGS` (the Python
    /// package, `pip install 'musclespace[opensim]'`).
    #[command(disable_help_flag = true)]
    Prepare {
        /// Everything `python -m musclespace.prepare` takes (`--help` for its own).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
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

#[derive(clap::Args)]
struct CalibrateCli {
    /// Run configs, one per trial.
    #[arg(required_unless_present = "replot")]
    configs: Vec<PathBuf>,
    /// Measured force of each trial (CSV `time,force` or .sto), in
    /// CONFIG order; one file is used for every trial.
    #[arg(long, required_unless_present_any = ["simulate", "replot"])]
    measured: Vec<PathBuf>,
    /// Joint of the measured force (a joint of the inputs' reaction maps).
    #[arg(long, required_unless_present = "replot")]
    joint: Option<String>,
    /// Unit of the measured force.
    #[arg(long, default_value = "N", value_parser = ["N", "BW"])]
    measured_unit: String,
    /// Trials scored but not fitted on (1-based, CONFIG order; e.g. 2,3).
    #[arg(long, value_delimiter = ',')]
    hold_out: Vec<usize>,
    /// The beta grid, ascending (default 0,1,3,10,30,100,300,1000).
    #[arg(long, value_delimiter = ',')]
    betas: Option<Vec<f64>>,
    /// The grid of gamma, the weight of the joint-load term
    /// (|F_joint|/BW)^2 of --joint, ascending (default 0: effort only).
    #[arg(long, value_delimiter = ',')]
    gammas: Option<Vec<f64>>,
    /// Fit the weights on the frames in this time window T0:T1 (s); the
    /// other frames are scored only (or those in --test-window).
    #[arg(long, value_parser = parse_window)]
    fit_window: Option<musclespace::commands::calibrate::Window>,
    /// Score (never fit on) the frames in this time window T0:T1 (s).
    #[arg(long, value_parser = parse_window)]
    test_window: Option<musclespace::commands::calibrate::Window>,
    /// Bisection steps around the grid's best beta.
    #[arg(long, default_value_t = musclespace::commands::calibrate::DEFAULT_REFINE)]
    refine: usize,
    /// Draws per frame (default: each config's samples_per_frame).
    #[arg(long)]
    samples_per_frame: Option<u64>,
    /// Output folder (default: `out/calibrate_<first config name>`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Instead of calibrating: write a simulated reference, per frame the
    /// joint force of one draw from the target at this beta (a test of
    /// whether the data can identify beta), as CSV `time,force` in N.
    #[arg(long, conflicts_with_all = ["measured", "hold_out"])]
    simulate: Option<f64>,
    /// Seed of the simulated reference (default: the config's seed + 1,
    /// so it is not drawn from the chains calibrate scores it with).
    #[arg(long, requires = "simulate")]
    simulate_seed: Option<u64>,
    /// Joint-load weight gamma of the simulated reference (default 0).
    #[arg(long, requires = "simulate")]
    simulate_gamma: Option<f64>,
    /// Only redraw `calibration.png` in --out from its `calibration.csv`
    /// and `calibration.json` (no sampling).
    #[arg(long, requires = "out", conflicts_with_all = ["configs", "measured", "joint", "hold_out", "simulate"])]
    replot: bool,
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
        if n == 0 || n > musclespace::config::MAX_THREADS {
            eprintln!(
                "error: --threads {n} is outside 1..={}",
                musclespace::config::MAX_THREADS
            );
            return Exit::Config.into();
        }
        if let Err(e) = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
        {
            eprintln!("error: cannot set {n} threads: {e}");
            return Exit::Other.into();
        }
    }
    let result = run(cli);
    // Whatever a command wrote and did not flush at a completion marker
    // (plans, scripts, partial outputs) reaches the disk before exit.
    musclespace::output::flush_written();
    match result {
        Ok(code) => code.into(),
        Err(e) => {
            eprintln!("error: {e:#}");
            Exit::of_error(&e).into()
        }
    }
}

fn run(cli: Cli) -> Result<Exit> {
    match cli.command {
        Command::Config {
            action: ConfigAction::Template,
        } => {
            print!("{TEMPLATE}");
            Ok(Exit::Success)
        }
        Command::Config {
            action: ConfigAction::Check { config, out },
        } => cli::config_check(&config, out, cli.threads),
        Command::Solve { config, out } => {
            let lc = LoadedConfig::load(&config)?;
            let out = out.unwrap_or_else(|| cli::default_out(&config));
            cli::solve(&lc, &out, cli.progress, cli.force)
        }
        Command::Reduce {
            files,
            out,
            measured,
            joint,
            measured_unit,
            reference_label,
            trajectories,
        } => cli::reduce(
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
        Command::Calibrate(c) => calibrate(c, cli.force),
        Command::Campaign { action } => campaign(action, cli.progress),
        Command::Shard {
            action: ShardAction::Run { dir, index },
        } => cli::campaign::shard_run(&dir, index, cli.progress),
        Command::Prepare { args } => cli::prepare(&args),
        Command::Example { out } => cli::run(
            &cli::example_config()?,
            &out,
            cli.progress,
            cli.threads,
            cli.force,
        ),
        Command::Run { config: None, out } => {
            let out = out.unwrap_or_else(|| PathBuf::from("out/example"));
            cli::run(
                &cli::example_config()?,
                &out,
                cli.progress,
                cli.threads,
                cli.force,
            )
        }
        Command::Run {
            config: Some(config),
            out,
        } => {
            let lc = LoadedConfig::load(&config)?;
            let out = out.unwrap_or_else(|| cli::default_out(&config));
            cli::run(&lc, &out, cli.progress, cli.threads, cli.force)
        }
    }
}

fn parse_window(s: &str) -> Result<musclespace::commands::calibrate::Window, String> {
    musclespace::commands::calibrate::Window::parse(s)
}

fn calibrate(c: CalibrateCli, force: bool) -> Result<Exit> {
    let CalibrateCli {
        configs,
        measured,
        joint,
        measured_unit,
        hold_out,
        betas,
        gammas,
        fit_window,
        test_window,
        refine,
        samples_per_frame,
        out,
        simulate,
        simulate_seed,
        simulate_gamma,
        replot,
    } = c;
    if replot {
        let out = out.expect("clap: --replot requires --out");
        let png = musclespace::commands::calibrate::replot(&out)?;
        println!("wrote {}", png.display());
        return Ok(Exit::Success);
    }
    let joint = joint.expect("clap: --joint is required without --replot");
    use musclespace::commands::calibrate::{CalibrateArgs, Trial, DEFAULT_BETAS, DEFAULT_GAMMAS};
    let out = out.unwrap_or_else(|| {
        let stem = configs[0]
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("run");
        PathBuf::from("out").join(format!("calibrate_{stem}"))
    });
    let trials = match simulate {
        Some(_) => Vec::new(),
        None => cli::calibrate_trials(&configs, &measured, &hold_out)?,
    };
    let args = CalibrateArgs {
        trials: trials
            .into_iter()
            .map(|(config, measured, held_out)| Trial {
                config,
                measured,
                held_out,
            })
            .collect(),
        joint,
        unit: if measured_unit == "BW" {
            musclespace::inputs::measured::ForceUnit::BodyWeight
        } else {
            musclespace::inputs::measured::ForceUnit::Newton
        },
        betas: betas.unwrap_or_else(|| DEFAULT_BETAS.to_vec()),
        gammas: gammas.unwrap_or_else(|| DEFAULT_GAMMAS.to_vec()),
        refine,
        samples_per_frame,
        fit_window,
        test_window,
    };
    match simulate {
        Some(beta) => cli::simulate_reference(
            &configs,
            &args,
            (beta, simulate_gamma.unwrap_or(0.0)),
            simulate_seed,
            &out,
            force,
        ),
        None => cli::calibrate(&args, &out, force),
    }
}

fn campaign(action: CampaignAction, progress: ProgressMode) -> Result<Exit> {
    use musclespace::cli::campaign;
    match action {
        CampaignAction::Plan {
            campaign: file,
            out,
            no_calibrate,
        } => campaign::plan(&file, &out, no_calibrate),
        CampaignAction::Run { dir, no_merge } => campaign::run(&dir, no_merge, progress),
        CampaignAction::Submit {
            dir,
            partition,
            time,
            mem,
            max_parallel,
            cpus_per_task,
        } => {
            let o = musclespace::campaign::slurm::SubmitOptions {
                partition,
                time,
                mem,
                max_parallel,
                cpus_per_task,
                exe: None,
            };
            campaign::submit(&dir, &o)
        }
        CampaignAction::Merge { dir } => campaign::merge(&dir),
        CampaignAction::Status { dir } => campaign::status(&dir),
    }
}
