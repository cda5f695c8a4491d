//! Reads what the engine needs from an OpenSim model (`.osim`, 3.x or 4.x
//! XML): muscles (any class with `max_isometric_force`) and their control
//! bounds, CoordinateActuators, and the coordinates with the root
//! (ground-attached) joint marked.

use crate::error::InputError;
use roxmltree::{Document, Node};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone)]
pub struct OsimMuscle {
    pub name: String,
    pub class: String,
    pub max_isometric_force_n: f64,
    pub min_control: f64,
    pub max_control: f64,
}

#[derive(Debug, Clone)]
pub struct OsimCoordinateActuator {
    pub name: String,
    pub coordinate: String,
    pub optimal_force: f64,
    pub min_control: f64,
    pub max_control: f64,
}

#[derive(Debug, Clone)]
pub struct OsimCoordinate {
    pub name: String,
    pub joint: String,
    pub is_root: bool,
    pub locked: bool,
}

#[derive(Debug, Clone)]
pub struct OsimModel {
    pub path: PathBuf,
    pub name: String,
    pub muscles: Vec<OsimMuscle>,
    pub coordinate_actuators: Vec<OsimCoordinateActuator>,
    pub coordinates: Vec<OsimCoordinate>,
}

impl OsimModel {
    pub fn read(path: &Path) -> Result<OsimModel, InputError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                InputError::MissingFile {
                    path: path.to_path_buf(),
                    what: "OpenSim model".into(),
                }
            } else {
                InputError::io(path, e)
            }
        })?;
        Self::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<OsimModel, InputError> {
        let err = |m: String| InputError::format(path, m);
        let doc = Document::parse(text).map_err(|e| err(format!("invalid XML: {e}")))?;
        let model = doc
            .descendants()
            .find(|n| n.has_tag_name("Model"))
            .ok_or_else(|| err("no <Model> element".into()))?;
        let name = model.attribute("name").unwrap_or("").to_string();
        let force_set = model
            .children()
            .find(|n| n.has_tag_name("ForceSet"))
            .ok_or_else(|| err("model has no <ForceSet>".into()))?;
        let mut muscles = Vec::new();
        let mut coordinate_actuators = Vec::new();
        for obj in force_set
            .descendants()
            .filter(|n| n.is_element() && n.attribute("name").is_some())
        {
            if !applies_force(obj) {
                continue;
            }
            let oname = obj.attribute("name").expect("filtered").to_string();
            if let Some(fmax) = child_text(obj, "max_isometric_force") {
                let f = parse_num(fmax).ok_or_else(|| {
                    err(format!(
                        "muscle '{oname}': max_isometric_force '{fmax}' is not a number"
                    ))
                })?;
                if !(f.is_finite() && f > 0.0) {
                    return Err(err(format!(
                        "muscle '{oname}': max_isometric_force {f} must be positive and finite"
                    )));
                }
                let class = obj.tag_name().name().to_string();
                let mut min_control = child_num(obj, "min_control").unwrap_or(0.0);
                let max_control = child_num(obj, "max_control").unwrap_or(1.0);
                // OpenSim refuses Thelen2003Muscle controls below its minimum_activation.
                if class == "Thelen2003Muscle" {
                    let floor = child_num(obj, "minimum_activation").unwrap_or(0.01);
                    min_control = min_control.max(floor);
                }
                muscles.push(OsimMuscle {
                    name: oname,
                    class,
                    max_isometric_force_n: f,
                    min_control,
                    max_control,
                });
            } else if obj.has_tag_name("CoordinateActuator") {
                let coordinate = child_text(obj, "coordinate")
                    .unwrap_or("")
                    .trim()
                    .to_string();
                if coordinate.is_empty() {
                    continue;
                }
                coordinate_actuators.push(OsimCoordinateActuator {
                    name: oname,
                    coordinate,
                    optimal_force: child_num(obj, "optimal_force").unwrap_or(1.0),
                    min_control: child_num(obj, "min_control").unwrap_or(f64::NEG_INFINITY),
                    max_control: child_num(obj, "max_control").unwrap_or(f64::INFINITY),
                });
            }
        }
        let mut coordinates = Vec::new();
        for joint in model.descendants().filter(is_joint) {
            let jname = joint.attribute("name").unwrap_or("").to_string();
            let root = joint_is_root(joint);
            for c in joint.descendants().filter(|n| n.has_tag_name("Coordinate")) {
                // Only the joint's own coordinates, not those of nested joints (3.x layout).
                if c.ancestors().find(is_joint) != Some(joint) {
                    continue;
                }
                coordinates.push(OsimCoordinate {
                    name: c.attribute("name").unwrap_or("").to_string(),
                    joint: jname.clone(),
                    is_root: root,
                    locked: child_text(c, "locked").is_some_and(|t| t.trim() == "true"),
                });
            }
        }
        if muscles.is_empty() {
            return Err(err(
                "model has no muscles (no ForceSet object with max_isometric_force)".into(),
            ));
        }
        Ok(OsimModel {
            path: path.to_path_buf(),
            name,
            muscles,
            coordinate_actuators,
            coordinates,
        })
    }
}

fn is_joint(n: &Node) -> bool {
    n.is_element()
        && n.tag_name().name().ends_with("Joint")
        && n.attribute("name").is_some()
        && n.parent().is_some_and(|p| {
            p.has_tag_name("objects") || p.has_tag_name("Body") || p.has_tag_name("Joint")
        })
}

/// A joint is the root when its parent frame is ground (4.x: the socket parent
/// frame, or the offset frame it names, points at ground; 3.x: `parent_body`).
fn joint_is_root(joint: Node) -> bool {
    if joint.has_tag_name("FreeJoint") && child_text(joint, "parent_body").is_none() {
        // FreeJoint in 4.x still names its parent; fall through to the checks below.
    }
    let is_ground = |s: &str| {
        let s = s.trim();
        s == "ground" || s == "/ground" || s.ends_with("/ground")
    };
    if let Some(pb) = child_text(joint, "parent_body") {
        return is_ground(pb);
    }
    if let Some(pf) = child_text(joint, "socket_parent_frame") {
        if is_ground(pf) {
            return true;
        }
        let pf = pf.trim().trim_start_matches("frames/");
        for fr in joint
            .children()
            .filter(|n| n.has_tag_name("frames"))
            .flat_map(|f| f.children().filter(|n| n.is_element()))
        {
            if fr.attribute("name") == Some(pf) {
                return child_text(fr, "socket_parent").is_some_and(is_ground);
            }
        }
    }
    false
}

fn applies_force(n: Node) -> bool {
    if child_text(n, "appliesForce").is_some_and(|t| t.trim() == "false") {
        return false;
    }
    !child_text(n, "isDisabled").is_some_and(|t| t.trim() == "true")
}

fn child_text<'a>(n: Node<'a, 'a>, tag: &str) -> Option<&'a str> {
    n.children()
        .find(|c| c.has_tag_name(tag))
        .and_then(|c| c.text())
}

fn child_num(n: Node, tag: &str) -> Option<f64> {
    child_text(n, tag).and_then(parse_num)
}

pub(crate) fn parse_num(s: &str) -> Option<f64> {
    match s.trim() {
        "Inf" | "inf" | "+Inf" | "Infinity" => Some(f64::INFINITY),
        "-Inf" | "-inf" | "-Infinity" => Some(f64::NEG_INFINITY),
        t => t.parse().ok(),
    }
}
