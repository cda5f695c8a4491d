//! One input check's verdict (`crate::checks` makes them), and the checks
//! an exporter recorded in a bundle's `meta.json`.

use crate::error::InputError;
use serde::Serialize;
use serde_json::Value;
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CheckStatus {
    Ok,
    Warn,
    Fail,
}

impl CheckStatus {
    pub fn name(self) -> &'static str {
        match self {
            CheckStatus::Ok => "ok",
            CheckStatus::Warn => "warn",
            CheckStatus::Fail => "fail",
        }
    }
    /// Ok up to `ok`, warn up to `fail`, fail beyond (and for NaN).
    pub(crate) fn grade(value: f64, (ok, fail): (f64, f64)) -> CheckStatus {
        if value <= ok {
            CheckStatus::Ok
        } else if value <= fail {
            CheckStatus::Warn
        } else {
            CheckStatus::Fail
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Check {
    pub name: String,
    pub status: CheckStatus,
    pub value: Option<f64>,
    pub limit: Option<f64>,
    pub unit: String,
    pub message: String,
    /// Frames (input frame indices) the check flags.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub frames: Vec<usize>,
    /// `engine` (made here) or `bundle` (recorded in meta.json by the exporter).
    pub source: String,
}

impl Check {
    pub(crate) fn engine(
        name: &str,
        status: CheckStatus,
        value: f64,
        limit: f64,
        unit: &str,
    ) -> Check {
        Check {
            name: name.into(),
            status,
            value: value.is_finite().then_some(value),
            limit: Some(limit),
            unit: unit.into(),
            message: String::new(),
            frames: Vec::new(),
            source: "engine".into(),
        }
    }
    pub(crate) fn not_checked(name: &str, why: String) -> Check {
        Check {
            name: name.into(),
            status: CheckStatus::Warn,
            value: None,
            limit: None,
            unit: String::new(),
            message: format!("not checked: {why}"),
            frames: Vec::new(),
            source: "engine".into(),
        }
    }
    /// One terminal line: `fail root_residual_force: 1.3 BW (limit 0.25): ...`.
    pub fn line(&self) -> String {
        let num = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
        format!(
            "{} {}: {} {} (limit {}): {}",
            self.status.name(),
            self.name,
            num(self.value),
            self.unit,
            num(self.limit),
            self.message
        )
    }
}

/// The checks a bundle's exporter recorded (`meta.json` key `input_checks`),
/// each type-checked: a malformed entry is an error naming its index and key.
pub fn read_recorded(meta: &Value, meta_path: &Path) -> Result<Vec<Check>, InputError> {
    let Some(v) = meta.get("input_checks") else {
        return Ok(Vec::new());
    };
    let bad = |i: usize, k: &str, want: &str| {
        InputError::format(meta_path, format!("key 'input_checks[{i}].{k}': {want}"))
    };
    let list = v
        .as_array()
        .ok_or_else(|| InputError::format(meta_path, "key 'input_checks': not a list"))?;
    let mut out = Vec::new();
    for (i, c) in list.iter().enumerate() {
        let text = |k: &str, required: bool| -> Result<String, InputError> {
            match c.get(k) {
                Some(Value::String(s)) => Ok(s.clone()),
                None | Some(Value::Null) if !required => Ok(String::new()),
                _ => Err(bad(i, k, "a string is required")),
            }
        };
        let num = |k: &str| -> Result<Option<f64>, InputError> {
            match c.get(k) {
                None | Some(Value::Null) => Ok(None),
                Some(Value::Number(n)) => Ok(n.as_f64()),
                _ => Err(bad(i, k, "a number or null is required")),
            }
        };
        let status = match text("status", true)?.as_str() {
            "ok" => CheckStatus::Ok,
            "warn" => CheckStatus::Warn,
            "fail" => CheckStatus::Fail,
            s => {
                return Err(bad(
                    i,
                    "status",
                    &format!("'{s}', expected ok, warn or fail"),
                ))
            }
        };
        out.push(Check {
            name: text("name", true)?,
            status,
            value: num("value")?,
            limit: num("limit")?,
            unit: text("unit", false)?,
            message: text("message", false)?,
            frames: Vec::new(),
            source: "bundle".into(),
        });
    }
    Ok(out)
}
