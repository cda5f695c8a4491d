//! The code's shape, kept by tests: no import cycles between modules, and
//! committed results regenerate byte for byte.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn rs_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rs_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// `src/a/b.rs` and `src/a/b/mod.rs` → `a::b`; `lib.rs`/`main.rs` → "".
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if matches!(
        parts.last().map(String::as_str),
        Some("mod" | "lib" | "main")
    ) {
        parts.pop();
    }
    parts.join("::")
}

fn join(parent: &str, child: &str) -> String {
    if parent.is_empty() {
        child.to_string()
    } else {
        format!("{parent}::{child}")
    }
}

fn parent_of(m: &str) -> String {
    m.rsplit_once("::").map_or(String::new(), |(p, _)| p.into())
}

/// Identifier paths (`a::b::C`) starting at `from` in `text`.
fn paths_after<'a>(text: &'a str, from: &str) -> Vec<&'a str> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find(from) {
        let before = rest[..i].chars().last();
        let tail = &rest[i + from.len()..];
        rest = tail;
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
            continue;
        }
        let end = tail
            .find(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':'))
            .unwrap_or(tail.len());
        out.push(tail[..end].trim_end_matches(':'));
        // `super::{a, b}` groups: each name is a path.
        if tail[end..].starts_with('{') {
            if let Some(close) = tail[end..].find('}') {
                for name in tail[end + 1..end + close].split(',') {
                    let name = name.trim().split("::").next().unwrap_or("").trim();
                    if !name.is_empty() {
                        out.push(name);
                    }
                }
            }
        }
    }
    out
}

/// A file's code without comments and without its `#[cfg(test)]` items
/// (each cut to its closing brace, so code after a test module counts).
fn code_of(text: &str) -> String {
    let code: String = text
        .lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n");
    let mut out = String::new();
    let mut rest = code.as_str();
    while let Some(i) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..i]);
        let after = &rest[i..];
        // The item ends at its first `;` before any `{`, or at the brace
        // that closes its first `{`.
        let (semi, open) = (after.find(';'), after.find('{'));
        let end = match (semi, open) {
            (Some(s), Some(o)) if s < o => s + 1,
            (_, Some(o)) => {
                let mut depth = 0usize;
                let mut end = after.len();
                for (k, c) in after[o..].char_indices() {
                    match c {
                        '{' => depth += 1,
                        '}' => {
                            depth -= 1;
                            if depth == 0 {
                                end = o + k + 1;
                                break;
                            }
                        }
                        _ => {}
                    }
                }
                end
            }
            (Some(s), None) => s + 1,
            (None, None) => after.len(),
        };
        rest = &after[end..];
    }
    out.push_str(rest);
    out
}

/// Module graph of a crate: an edge a → b when a's code (tests excluded)
/// names an item of b (`crate::`, `super::` or a child's relative path;
/// items a parent re-exports with `pub use child::…` resolve to the child).
/// Edges from a module to its own ancestors are lexical scope, not
/// dependencies, and are left out; every other cycle is a design error.
fn module_graph(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut files = Vec::new();
    rs_files(src, &mut files);
    let texts: BTreeMap<String, String> = files
        .iter()
        .map(|f| {
            let text = std::fs::read_to_string(f).unwrap();
            (module_of(src, f), code_of(&text))
        })
        .collect();
    let mut reexports: BTreeMap<String, String> = BTreeMap::new();
    for (m, code) in &texts {
        for p in paths_after(code, "pub use ") {
            let mut it = p.splitn(2, "::");
            let (Some(child), Some(_)) = (it.next(), it.next()) else {
                continue;
            };
            let child = join(m, child);
            if texts.contains_key(&child) {
                let line = code[code.find(&format!("pub use {p}")).unwrap_or(0)..]
                    .split(';')
                    .next()
                    .unwrap_or("");
                for name in line
                    .split(|c: char| !(c.is_alphanumeric() || c == '_'))
                    .filter(|n| n.chars().next().is_some_and(|c| c.is_alphabetic()))
                {
                    reexports.entry(join(m, name)).or_insert(child.clone());
                }
            }
        }
    }
    let resolve = |path: &str| -> Option<String> {
        let parts: Vec<&str> = path.split("::").filter(|s| !s.is_empty()).collect();
        for i in (0..=parts.len()).rev() {
            let m = parts[..i].join("::");
            if texts.contains_key(&m) {
                if let Some(next) = parts.get(i) {
                    if let Some(c) = reexports.get(&join(&m, next)) {
                        return Some(c.clone());
                    }
                }
                return Some(m);
            }
        }
        None
    };
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (me, code) in &texts {
        let parent = parent_of(me);
        let mut targets: Vec<String> = paths_after(code, "crate::")
            .into_iter()
            .filter_map(|p| resolve(p))
            .collect();
        targets.extend(
            paths_after(code, "super::")
                .into_iter()
                .filter_map(|p| resolve(&join(&parent, p))),
        );
        for child in texts
            .keys()
            .filter(|k| parent_of(k) == *me && !k.is_empty())
        {
            let name = child.rsplit("::").next().unwrap();
            if !paths_after(code, &format!("{name}::")).is_empty() {
                targets.push(child.clone());
            }
        }
        let edges = g.entry(me.clone()).or_default();
        for t in targets {
            let ancestor = me == &t || me.starts_with(&format!("{t}::")) || t.is_empty();
            if !ancestor {
                edges.insert(t);
            }
        }
    }
    g
}

/// Strongly connected components with more than one module.
fn cycles(g: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    // Reachability closure is enough at this size (~60 modules).
    let reach = |from: &str| -> BTreeSet<String> {
        let mut seen = BTreeSet::new();
        let mut todo = vec![from.to_string()];
        while let Some(v) = todo.pop() {
            for w in g.get(&v).into_iter().flatten() {
                if seen.insert(w.clone()) {
                    todo.push(w.clone());
                }
            }
        }
        seen
    };
    let closure: BTreeMap<&String, BTreeSet<String>> = g.keys().map(|k| (k, reach(k))).collect();
    let mut out: Vec<Vec<String>> = Vec::new();
    for (a, ra) in &closure {
        let comp: Vec<String> = ra
            .iter()
            .filter(|b| *b != *a && closure.get(b).is_some_and(|rb| rb.contains(*a)))
            .cloned()
            .chain(std::iter::once((*a).clone()))
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        if comp.len() > 1 && !out.contains(&comp) {
            out.push(comp);
        }
    }
    out
}

#[test]
fn no_import_cycles_between_modules() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for src in [root.join("src"), root.join("samplers/src")] {
        let g = module_graph(&src);
        assert!(
            g.len() > 10,
            "{}: only {} modules found",
            src.display(),
            g.len()
        );
        let c = cycles(&g);
        assert!(c.is_empty(), "{}: import cycles {c:?}", src.display());
    }
    // Top-level layering (ARCHITECTURE.md): a module uses only its layer or
    // layers before it.
    const LAYERS: &[&[&str]] = &[
        &["error", "output", "progress"],
        &["inputs", "stream", "reducers"],
        &["config"],
        &["example", "problem", "load"],
        &["static_opt"],
        &["joint_force"],
        &["checks"],
        &["pipeline"],
        &["plot", "resources", "exit"],
        &["files"],
        &["commands"],
        &["campaign"],
        &["cli"],
        &[""],
    ];
    let layer = |m: &str| {
        let top = m.split("::").next().unwrap_or("");
        LAYERS
            .iter()
            .position(|l| l.contains(&top))
            .unwrap_or_else(|| panic!("module {m} is in no layer of ARCHITECTURE.md"))
    };
    let child = |m: &str, of: &str| -> Option<String> {
        let rest = m.strip_prefix(of)?.strip_prefix("::")?;
        Some(rest.split("::").next().unwrap_or("").to_string())
    };
    for (from, tos) in module_graph(&root.join("src")) {
        for to in tos {
            assert!(
                layer(&to) <= layer(&from),
                "{from} uses {to}, a later layer (see ARCHITECTURE.md, Layering)"
            );
            // Commands are file writers over pipeline results: none calls another.
            if let (Some(a), Some(b)) = (child(&from, "commands"), child(&to, "commands")) {
                assert_eq!(a, b, "{from} uses {to}: a command calls another command");
            }
            assert!(
                !(from.starts_with("campaign") && to.starts_with("commands")),
                "{from} uses {to}: campaigns call the pipeline and files, never commands"
            );
        }
    }
    // Inline paths count as well as `use` lines, and code after a test
    // module is read.
    let planted = "use crate::a::{b, c};\n#[cfg(test)]\nmod t { use crate::x; }\nfn f() { crate::commands::run::go(); } // crate::y\n";
    assert_eq!(
        paths_after(&code_of(planted), "crate::"),
        ["a", "b", "c", "commands::run::go"]
    );
    // The check sees cycles: a planted one is found.
    let mut g = module_graph(&root.join("src"));
    g.entry("stream::scan".into())
        .or_default()
        .insert("stream::reader".into());
    g.entry("stream::reader".into())
        .or_default()
        .insert("stream::scan".into());
    assert!(!cycles(&g).is_empty());
}

/// Every file in `dir` except the run's own bookkeeping.
fn output_files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut v = Vec::new();
    fn walk(d: &Path, v: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, v)
            } else {
                v.push(p)
            }
        }
    }
    walk(dir, &mut v);
    v.into_iter()
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy();
            n != "run.json" && n != ".musclespace.lock" && n != "README.md"
        })
        .map(|p| {
            (
                p.strip_prefix(dir).unwrap().display().to_string(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect()
}

/// `results/joint_load/{right,left}` regenerate byte for byte (tables,
/// plots, summaries) from their configs and the shared fixtures.
#[test]
fn committed_joint_load_results_regenerate_byte_identical() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    if !crate::fixtures::fixtures_at_default_location() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    for side in ["right", "left"] {
        let out = tmp.path().join(side);
        // From the repository root with a relative config path, as the
        // results' README says (solve_summary.json names the inputs).
        let r = std::process::Command::new(env!("CARGO_BIN_EXE_musclespace"))
            .current_dir(root)
            .args(["--progress", "none", "solve"])
            .arg(format!("configs/gait2392_joint_load_{side}.toml"))
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        let want = output_files(&root.join(format!("results/joint_load/{side}")));
        let have = output_files(&out);
        assert_eq!(
            want.keys().collect::<Vec<_>>(),
            have.keys().collect::<Vec<_>>(),
            "{side}: file list"
        );
        for (name, bytes) in &want {
            assert!(
                have[name] == *bytes,
                "{side}/{name} differs from the committed result"
            );
        }
    }
}

/// The library's errors are typed (`musclespace::error`): no file of the
/// engine, the samplers or the Python package names `anyhow`, whose
/// strings would reach the exit code as "other" (1) whatever they say.
#[test]
fn no_untyped_errors_below_the_command_line() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    for d in ["src", "samplers/src", "python/src"] {
        rs_files(&root.join(d), &mut files);
    }
    assert!(files.len() > 50, "{} files", files.len());
    let cli = root.join("src/cli");
    let untyped: Vec<String> = files
        .iter()
        .filter(|f| !f.starts_with(&cli) && !f.ends_with("src/main.rs"))
        .filter(|f| code_of(&std::fs::read_to_string(f).unwrap()).contains("anyhow"))
        .map(|f| f.display().to_string())
        .collect();
    assert!(untyped.is_empty(), "anyhow below cli/: {untyped:?}");
    for manifest in ["Cargo.toml", "python/Cargo.toml", "samplers/Cargo.toml"] {
        let text = std::fs::read_to_string(root.join(manifest)).unwrap();
        assert!(!text.contains("anyhow"), "{manifest} depends on anyhow");
    }
}

/// Errors carry their class to the exit code (`musclespace::exit::Exit`):
/// a bad config key 2, a bad input or sample file 3 (a damaged or missing
/// `.mcap` was 1 before sample-file errors were typed).
#[test]
fn error_types_give_their_exit_codes() {
    use musclespace::exit::Exit;
    let tmp = tempfile::tempdir().unwrap();
    let code = |args: &[&std::ffi::OsStr]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_musclespace"))
            .args(args)
            .output()
            .unwrap()
            .status
            .code()
    };
    let bad_cfg = tmp.path().join("c.toml");
    std::fs::write(
        &bad_cfg,
        "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[solver]\ntolerance = -1\n",
    )
    .unwrap();
    assert_eq!(
        code(&["config".as_ref(), "check".as_ref(), bad_cfg.as_os_str()]),
        Some(Exit::Config as i32)
    );
    // The same sample file twice is not two shards of one run.
    let cfg = tmp.path().join("s.toml");
    std::fs::write(
        &cfg,
        "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nend_s = 0.7\n[sampling]\nseed = 1\nsamples_per_frame = 400\n",
    )
    .unwrap();
    let run_out = tmp.path().join("o");
    assert_eq!(
        code(&[
            "--progress".as_ref(),
            "none".as_ref(),
            "run".as_ref(),
            cfg.as_os_str(),
            "--out".as_ref(),
            run_out.as_os_str()
        ]),
        Some(Exit::Success as i32)
    );
    let mcap = run_out.join("samples.mcap");
    let twice_out = tmp.path().join("r2");
    assert_eq!(
        code(&[
            "reduce".as_ref(),
            mcap.as_os_str(),
            mcap.as_os_str(),
            "--out".as_ref(),
            twice_out.as_os_str()
        ]),
        Some(Exit::Input as i32)
    );
    let junk = tmp.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all").unwrap();
    let out = tmp.path().join("r");
    for file in [junk.clone(), tmp.path().join("missing.mcap")] {
        assert_eq!(
            code(&[
                "reduce".as_ref(),
                file.as_os_str(),
                "--out".as_ref(),
                out.as_os_str()
            ]),
            Some(Exit::Input as i32),
            "{}",
            file.display()
        );
    }
}

/// Lines of every function in `text` (tests excluded): from its `fn` line
/// to the brace that closes it, braces in strings and comments ignored.
fn function_lengths(text: &str) -> Vec<(usize, usize, String)> {
    let code = text.split("#[cfg(test)]").next().unwrap_or("");
    let lines: Vec<&str> = code.lines().collect();
    let strip = |l: &str| -> String {
        let mut out = String::new();
        let mut in_str = false;
        let mut prev = ' ';
        for ch in l.chars() {
            if in_str {
                if ch == '"' && prev != '\\' {
                    in_str = false;
                }
            } else if ch == '"' {
                in_str = true;
            } else if ch == '/' && prev == '/' {
                out.pop();
                break;
            } else {
                out.push(ch);
            }
            prev = if prev == '\\' && ch == '\\' { ' ' } else { ch };
        }
        out.replace("'{'", "").replace("'}'", "")
    };
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        let t = l.trim_start();
        let t = t
            .strip_prefix("pub(crate) ")
            .or(t.strip_prefix("pub(super) "))
            .unwrap_or(t);
        let t = t.strip_prefix("pub ").unwrap_or(t);
        let Some(rest) = t.strip_prefix("fn ") else {
            continue;
        };
        let name: String = rest
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect();
        let (mut depth, mut started) = (0i64, false);
        for (j, l2) in lines.iter().enumerate().skip(i) {
            let s = strip(l2);
            for ch in s.chars() {
                match ch {
                    '{' => {
                        depth += 1;
                        started = true;
                    }
                    '}' => depth -= 1,
                    _ => {}
                }
            }
            if !started && s.trim_end().ends_with(';') {
                break;
            }
            if started && depth == 0 {
                out.push((j - i + 1, i + 1, name.clone()));
                break;
            }
        }
    }
    out
}

/// Every function of both crates is under 80 lines (a stage of work each).
#[test]
fn every_function_is_under_80_lines() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    rs_files(&root.join("src"), &mut files);
    rs_files(&root.join("samplers/src"), &mut files);
    let mut long = Vec::new();
    let mut seen = 0;
    for f in &files {
        for (n, line, name) in function_lengths(&std::fs::read_to_string(f).unwrap()) {
            seen += 1;
            if n >= 80 {
                long.push(format!("{}:{line} {name} ({n} lines)", f.display()));
            }
        }
    }
    assert!(seen > 300, "only {seen} functions found");
    assert!(long.is_empty(), "functions of 80 lines or more: {long:#?}");
    // The measure sees length: a planted 90-line function is found.
    let planted = format!("fn planted() {{\n{}}}\n", "    let _x = 1;\n".repeat(88));
    assert_eq!(function_lengths(&planted)[0].0, 90);
}

/// Every test and bench reaches `../shared` through the one helper
/// (`tests/common/shared_fixtures.rs` with `tests/integration/fixtures.rs`,
/// `tests/shared_fixtures.py`), so a
/// clone without it skips instead of failing. Comments and docstrings may
/// name the folder; code may not build a path to it.
#[test]
fn tests_reach_the_fixtures_only_through_the_helper() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let helpers = [
        "tests/common/shared_fixtures.rs",
        "tests/integration/fixtures.rs",
        "tests/shared_fixtures.py",
    ];
    let needles = [
        "\"../shared",
        "\"../../shared",
        "/ \"shared\"",
        "join(\"shared\")",
        "\"MUSCLESPACE_SHARED\"",
        "shared/fixtures/",
    ];
    fn walk(d: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, out);
            } else if matches!(p.extension().and_then(|x| x.to_str()), Some("rs" | "py")) {
                out.push(p);
            }
        }
    }
    let mut files = Vec::new();
    for d in ["tests", "benches", "samplers/tests", "samplers/benches"] {
        if root.join(d).is_dir() {
            walk(&root.join(d), &mut files);
        }
    }
    assert!(files.len() > 20, "found {} files", files.len());
    let mut bad = Vec::new();
    for f in &files {
        let rel = f.strip_prefix(root).unwrap().to_string_lossy().to_string();
        if helpers.contains(&rel.as_str()) || rel.ends_with("architecture.rs") {
            continue;
        }
        let text = std::fs::read_to_string(f).unwrap();
        let py = rel.ends_with(".py");
        let mut in_doc = false;
        for (i, line) in text.lines().enumerate() {
            let t = line.trim_start();
            if py {
                let quotes = t.matches("\"\"\"").count();
                let doc_line = in_doc || quotes > 0;
                if quotes % 2 == 1 {
                    in_doc = !in_doc;
                }
                if doc_line || t.starts_with('#') {
                    continue;
                }
            } else if t.starts_with("//") {
                continue;
            }
            let code = if py {
                t.split(" #").next().unwrap()
            } else {
                t.split("//").next().unwrap()
            };
            if needles.iter().any(|n| code.contains(n)) {
                bad.push(format!("{rel}:{}: {}", i + 1, line.trim()));
            }
        }
    }
    assert!(
        bad.is_empty(),
        "paths to ../shared outside the helper:\n{}",
        bad.join("\n")
    );
}

/// The sampling path reads the resolved plan (`pipeline::RunPlan`,
/// `config::SamplingPlan`), never the serde `[sampling]` table: each
/// default and per-frame rule is decided in one place. Only the plan's
/// constructor and the input check of the config's tilt read the table.
#[test]
fn the_sampling_path_reads_only_the_run_plan() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    for d in [
        "src/pipeline",
        "src/files",
        "src/commands",
        "src/campaign",
        "src/cli",
        "python/src",
    ] {
        rs_files(&root.join(d), &mut files);
    }
    assert!(files.len() > 30, "{} files", files.len());
    // `c.sampling` as a whole name (`spec.sampling()` is the plan's).
    let short = |code: &str| {
        code.match_indices("c.sampling").any(|(i, _)| {
            i == 0
                || !code.as_bytes()[i - 1].is_ascii_alphanumeric() && code.as_bytes()[i - 1] != b'_'
        })
    };
    let reads_table = |code: &str| {
        code.contains("SamplingConfig") || code.contains("config.sampling") || short(code)
    };
    assert!(reads_table("let s = lc.config.sampling.as_ref();"));
    assert!(reads_table("let r = c.sampling.radius;"));
    assert!(!reads_table("let s = spec.sampling();"));
    let allowed = ["src/pipeline/spec.rs", "src/pipeline/tilt.rs"];
    let readers: Vec<String> = files
        .iter()
        .filter(|f| !allowed.iter().any(|a| f.ends_with(a)))
        .filter(|f| reads_table(&code_of(&std::fs::read_to_string(f).unwrap())))
        .map(|f| f.display().to_string())
        .collect();
    assert!(
        readers.is_empty(),
        "read the [sampling] table, not the plan: {readers:?}"
    );
}
