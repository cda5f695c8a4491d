//! Every shipped config parses and validates; the template is one of them.

use musclespace::config::{LoadedConfig, TEMPLATE};
use std::path::Path;

#[test]
fn every_shipped_config_loads() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().and_then(|x| x.to_str()) == Some("toml") {
            LoadedConfig::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            n += 1;
        }
    }
    assert!(n >= 2, "configs/ holds {n} configs");
    LoadedConfig::from_str(TEMPLATE, Path::new("template.toml"), Path::new(".")).unwrap();
}

#[test]
fn builtin_example_solves() {
    let lc = LoadedConfig::from_str(
        musclespace::example::EXAMPLE_CONFIG,
        Path::new("example.toml"),
        Path::new("."),
    )
    .unwrap();
    let out = musclespace::commands::solve::solve(&lc, musclespace::progress::ProgressMode::None)
        .unwrap();
    assert_eq!(out.spec.n_muscles(), 18);
    assert_eq!(out.solutions.len(), 51);
    assert_eq!(out.n_not_optimal(), 0);
}

/// The schema's fields of the table at `table` (e.g. "sampling.stop"), read
/// from the strict parser's refusal of an unknown field there.
fn schema_fields(table: &str) -> Vec<String> {
    let text = match table.split_once('.') {
        None if table.is_empty() => "zzz_unknown = 1\n".to_string(),
        None => format!("[{table}]\nzzz_unknown = 1\n"),
        Some((t, inner)) => format!("[{t}]\n{inner} = {{ zzz_unknown = 1 }}\n"),
    };
    let err = musclespace::config::parse_toml::<musclespace::config::Config>(
        &text,
        Path::new("probe.toml"),
    )
    .unwrap_err()
    .to_string();
    let list = err
        .split_once("expected ")
        .unwrap_or_else(|| panic!("{table}: {err}"))
        .1;
    list.split('`')
        .skip(1)
        .step_by(2)
        .map(String::from)
        .collect()
}

/// The template's text of table `name` (its `[name]` or `# [name]` header
/// to the next header), and the top of the file for "".
fn template_section(name: &str) -> String {
    let header = |l: &str| {
        let t = l.trim_start_matches('#').trim_start();
        t.starts_with('[')
            .then(|| t[1..].split(']').next().unwrap_or("").to_string())
    };
    let mut cur = String::new();
    let mut out = String::new();
    for l in TEMPLATE.lines() {
        if let Some(h) = header(l) {
            cur = h;
            continue;
        }
        if cur == name {
            out.push_str(l);
            out.push('\n');
        }
    }
    out
}

/// `key =` in `text`, commented or not, not as part of a longer name.
fn names_key(text: &str, key: &str) -> bool {
    text.match_indices(key).any(|(i, _)| {
        let before = text[..i].chars().last();
        let after = text[i + key.len()..].trim_start();
        !before.is_some_and(|c| c.is_alphanumeric() || c == '_') && after.starts_with('=')
    })
}

/// `configs/default.toml` documents every key of the schema, each table's
/// fields read from the parser itself (the reverse, every key the template
/// shows is in the schema, is the parse of the template with its examples
/// uncommented table by table below).
#[test]
fn the_template_documents_every_key_of_the_schema() {
    let top = schema_fields("");
    assert!(top.contains(&"sampling".to_string()), "{top:?}");
    let mut missing = Vec::new();
    let mut checked = 0;
    for t in top.iter().filter(|t| *t != "schema_version") {
        let section = template_section(t);
        assert!(!section.is_empty(), "the template has no [{t}] table");
        for f in schema_fields(t) {
            checked += 1;
            if !names_key(&section, &f) {
                missing.push(format!("{t}.{f}"));
            }
        }
    }
    for nested in ["sampling.stop", "sampling.warm_start", "sampling.tilt"] {
        let section = template_section(nested.split('.').next().unwrap());
        for f in schema_fields(nested) {
            checked += 1;
            if !names_key(&section, &f) {
                missing.push(format!("{nested}.{f}"));
            }
        }
    }
    assert!(names_key(TEMPLATE, "schema_version"));
    assert!(checked > 60, "only {checked} keys checked");
    assert!(
        missing.is_empty(),
        "configs/default.toml does not document {missing:?}"
    );
    // The check sees a missing key.
    assert!(!names_key(&template_section("frames"), "zzz_unknown"));
    // Every example the template shows, uncommented alone in its table, is
    // a key of the schema (other errors, such as a missing seed, are fine).
    let mut shown = 0;
    for t in top.iter().filter(|t| *t != "schema_version") {
        for l in template_section(t).lines() {
            let l = l.trim_start_matches('#').trim_start();
            let Some((key, rest)) = l.split_once('=') else {
                continue;
            };
            let key = key.trim();
            if key.is_empty() || !key.chars().all(|c| c.is_ascii_lowercase() || c == '_') {
                continue;
            }
            let value = rest.split("  #").next().unwrap().trim();
            let text = format!("[{t}]\n{key} = {value}\n");
            if let Err(e) = musclespace::config::parse_toml::<musclespace::config::Config>(
                &text,
                Path::new("t.toml"),
            ) {
                let e = e.to_string();
                assert!(
                    !e.contains("unknown field"),
                    "template example {t}.{key}: {e}"
                );
            }
            shown += 1;
        }
    }
    assert!(shown > 50, "only {shown} examples read");
}
