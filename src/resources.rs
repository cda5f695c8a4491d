//! Planned memory and disk use of a run, from the config and the problem's
//! size, checked before an output folder is touched and printed by
//! `config check`. Memory does not grow with `samples_per_frame`: stored
//! draws stream to the writer (at most `STREAM_QUEUE + 2` batches per chain
//! in flight), diagnostics keep at most `DIAG_CAP` draws per chain and the
//! reducers are histograms. The figures are upper bounds of what the
//! engine allocates (tested against the measured peak); the process and
//! its libraries add a baseline on top.

use crate::config::{Config, ConfigError, WalkKind};
use musclespace_samplers::diagnostics_sink::DIAG_CAP;
use musclespace_samplers::{ChainConfig, Walk, STREAM_QUEUE, STREAM_WIDTH};
use std::path::Path;

const MIB: f64 = 1024.0 * 1024.0;

/// Process, libraries, solver and writer buffers (zstd, 1 MiB chunks),
/// independent of the problem. Measured: about 25 MiB for `solve`.
pub const BASELINE_BYTES: u64 = 48 << 20;

/// Sizes the plan needs.
#[derive(Clone, Copy, Debug)]
pub struct ProblemSize {
    pub n_frames: usize,
    pub n_muscles: usize,
    pub n_actuators: usize,
    pub n_rows: usize,
    pub n_joints: usize,
}

/// One line of a plan: what, and how many bytes.
#[derive(Clone, Debug)]
pub struct Item {
    pub what: String,
    pub bytes: u64,
}

/// Memory and disk a run will use at most.
#[derive(Clone, Debug)]
pub struct Plan {
    pub memory: Vec<Item>,
    pub disk: Vec<Item>,
}

impl Plan {
    pub fn memory_bytes(&self) -> u64 {
        self.memory.iter().map(|i| i.bytes).sum()
    }
    pub fn disk_bytes(&self) -> u64 {
        self.disk.iter().map(|i| i.bytes).sum()
    }
    /// Human-readable lines (MiB), for `config check` and the run log.
    pub fn lines(&self) -> Vec<String> {
        let part = |items: &[Item]| {
            items
                .iter()
                .map(|i| format!("{} {:.1}", i.what, i.bytes as f64 / MIB))
                .collect::<Vec<_>>()
                .join(", ")
        };
        vec![
            format!(
                "planned memory: {:.1} MiB at most ({})",
                self.memory_bytes() as f64 / MIB,
                part(&self.memory)
            ),
            format!(
                "planned disk: {:.1} MiB at most ({})",
                self.disk_bytes() as f64 / MIB,
                part(&self.disk)
            ),
        ]
    }
}

fn item(what: &str, bytes: f64) -> Item {
    Item {
        what: what.into(),
        bytes: bytes.ceil().min(u64::MAX as f64) as u64,
    }
}

impl ProblemSize {
    pub fn of(inputs: &crate::inputs::Inputs, spec: &crate::problem::ProblemSpec) -> Self {
        ProblemSize {
            n_frames: spec.frames.len(),
            n_muscles: spec.n_muscles(),
            n_actuators: spec.n_actuators(),
            n_rows: spec.n_rows(),
            n_joints: inputs.joints.as_ref().map_or(0, |j| j.names.len()),
        }
    }
}

/// The plan of `run` (or `solve` when there is no `[sampling]`).
/// The plan of a run of `cfg` on these inputs with `threads` workers
/// (None: the current pool's).
pub fn plan_of(
    cfg: &Config,
    inputs: &crate::inputs::Inputs,
    spec: &crate::problem::ProblemSpec,
    threads: Option<usize>,
) -> Plan {
    let threads = threads.unwrap_or_else(rayon::current_num_threads);
    plan(cfg, ProblemSize::of(inputs, spec), threads)
}

pub fn plan(cfg: &Config, size: ProblemSize, threads: usize) -> Plan {
    let f = size.n_frames as f64;
    let (m, nm, nr, nj) = (
        size.n_actuators as f64,
        size.n_muscles as f64,
        size.n_rows as f64,
        size.n_joints as f64,
    );
    // Inputs, the problem, references and joint maps for every frame (a
    // few copies of each while solving).
    let inputs = 4.0 * 8.0 * f * (m * (nr + 12.0) + nj * 6.0 * (m + 1.0));
    let mut memory = vec![
        item("baseline", BASELINE_BYTES as f64),
        item("inputs and references", inputs),
    ];
    let mut disk = vec![item("tables and plots", 2.0 * MIB + f * m * 400.0)];
    let Some(s) = &cfg.sampling else {
        return Plan { memory, disk };
    };
    let c = s.chains_per_frame.max(1) as f64;
    let per_chain = (s.samples_per_frame as f64 / c).ceil();
    let store = cfg.output.store_samples;
    // Tasks whose sinks are alive at once: a group of frames (see
    // `pipeline::sample::sample_chains`); all chains of a frame at least.
    let group_frames = if store {
        (STREAM_WIDTH as f64 / c).floor().max(1.0)
    } else {
        (2.0 * threads as f64 / c).ceil().max(1.0)
    }
    .min(f.max(1.0));
    let tasks = group_frames * c;
    // Kept draws (m values each), plus the rank-normalised copies of one
    // actuator across the frame's chains while R-hat/ESS are computed.
    let kept = per_chain.min(DIAG_CAP as f64);
    let diag = tasks * (kept * m * 8.0 + 3.0 * m * 8.0) + 4.0 * c * kept * 8.0;
    memory.push(item("diagnostics", diag));
    // The billiard walk keeps the m × m projector N Nᵀ per chain, exact
    // HMC its m × m reflection matrix.
    if matches!(
        s.walk,
        WalkKind::Billiard | WalkKind::Auto | WalkKind::ExactHmc
    ) {
        memory.push(item("walk state", tasks * m * m * 8.0));
    }
    // Reducers: per chain and one merged per frame; the distance histogram
    // is at most 4096 bins.
    let checkpoints = cfg
        .reduce
        .checkpoints
        .as_ref()
        .map_or(5.0, |v| v.len() as f64 + 1.0);
    let joints = cfg.reduce.joints.as_ref().map_or(nj, |j| j.len() as f64);
    // Each joint holds a force histogram for the whole chain and one per
    // checkpoint segment.
    let reducer = checkpoints * nm * 16.0
        + 4096.0 * 8.0
        + joints * (checkpoints * cfg.reduce.force_bins as f64 * 8.0 + 3.0 * nm * 8.0 + 64.0)
        + 3.0 * nm * 8.0
        + 1024.0;
    memory.push(item("reducers", (tasks + f) * reducer));
    if store {
        let batch = ChainConfig::new(Walk::HitAndRun { rounding: false }, 1, 1, 0).batch as f64;
        let in_flight =
            tasks.min(STREAM_WIDTH as f64) * (STREAM_QUEUE as f64 + 2.0) * batch * m * 8.0;
        memory.push(item("sample stream", in_flight));
        let bytes = match cfg.output.precision {
            crate::stream::Precision::F32 => 4.0,
            crate::stream::Precision::F64 => 8.0,
        };
        // Payload, a 25-byte header and ~40 bytes of MCAP framing per
        // batch; zstd makes it ~11 % smaller (not counted: an upper bound).
        let batches = f * c * (per_chain / batch).ceil();
        disk.push(item(
            "samples.mcap",
            f * s.samples_per_frame as f64 * m * bytes + batches * 65.0 + f * m * 100.0,
        ));
    }
    Plan { memory, disk }
}

/// `MemAvailable` of `/proc/meminfo`, in bytes (None off Linux).
pub fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Bytes available to this user on the file system that holds `path` (or
/// its nearest existing ancestor).
pub fn free_disk(path: &Path) -> Option<u64> {
    let mut p = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir().ok()?.join(path)
    };
    while !p.exists() {
        p = p.parent()?.to_path_buf();
    }
    free_disk_at(&p)
}

#[cfg(unix)]
fn free_disk_at(p: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(p.as_os_str().as_bytes()).ok()?;
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a valid NUL-terminated path and `st` a valid out-pointer.
    let rc = unsafe { libc::statvfs(c.as_ptr(), &mut st) };
    (rc == 0).then(|| st.f_bavail as u64 * st.f_frsize as u64)
}

#[cfg(not(unix))]
fn free_disk_at(_: &Path) -> Option<u64> {
    None
}

/// Refuses a plan that cannot fit: memory above `max_memory_mib` (default:
/// what the machine has available), or disk above what the output folder's
/// file system has free. Unknown limits (not Linux) are not checked.
pub fn check(
    plan: &Plan,
    max_memory_mib: Option<f64>,
    config: &Path,
    out: &Path,
) -> Result<(), ConfigError> {
    let refuse = |msg: String| ConfigError::Invalid {
        path: config.to_path_buf(),
        msg,
    };
    let limit = match max_memory_mib {
        Some(mib) => Some(((mib * MIB) as u64, "output.max_memory_mib")),
        None => available_memory().map(|b| (b, "available on this machine")),
    };
    if let Some((limit, what)) = limit {
        if plan.memory_bytes() > limit {
            return Err(refuse(format!(
                "the run needs up to {:.1} MiB of memory but {:.1} MiB are {what} ({}); \
                 lower sampling.chains_per_frame or the number of frames per job",
                plan.memory_bytes() as f64 / MIB,
                limit as f64 / MIB,
                plan.lines()[0]
            )));
        }
    }
    if let Some(free) = free_disk(out) {
        if plan.disk_bytes() > free {
            return Err(refuse(format!(
                "the run writes up to {:.1} MiB into {} but its file system has {:.1} MiB free; \
                 lower sampling.samples_per_frame, set output.store_samples = false, or choose \
                 another --out",
                plan.disk_bytes() as f64 / MIB,
                out.display(),
                free as f64 / MIB
            )));
        }
    }
    Ok(())
}

/// Peak resident memory of this process so far (`VmHWM`), in bytes.
pub fn peak_rss() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// User + system CPU seconds of this process (0 if getrusage fails).
pub fn process_cpu_s() -> f64 {
    // getrusage: every thread's user + system time, at microsecond resolution
    // (/proc/self/stat counts 10 ms ticks, too coarse for small shards).
    let mut ru = std::mem::MaybeUninit::<libc::rusage>::zeroed();
    // SAFETY: getrusage writes a rusage into the pointer it is given.
    let ok = unsafe { libc::getrusage(libc::RUSAGE_SELF, ru.as_mut_ptr()) } == 0;
    if !ok {
        return 0.0;
    }
    // SAFETY: initialised by the successful call above (zeroed before).
    let ru = unsafe { ru.assume_init() };
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    secs(ru.ru_utime) + secs(ru.ru_stime)
}
