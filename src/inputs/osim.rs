//! Reads what the engine needs from an OpenSim model (`.osim`, 3.x or 4.x
//! XML): muscles (any class with `max_isometric_force`, and PathActuators)
//! and their control bounds, CoordinateActuators, the coordinates (root,
//! locked, motion type), the enforced CoordinateCouplerConstraints, and the
//! body tree with each muscle's path bodies (to tell which joints it spans).

use super::functions::{parse_num, Function};
use crate::error::InputError;
use roxmltree::{Document, Node};
use std::collections::{HashMap, HashSet};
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
    /// Rotational (rad; degrees in kinematics files) or translational (m).
    pub rotational: bool,
}

/// An enforced CoordinateCouplerConstraint: q_dep = scale · f(q_ind).
#[derive(Debug, Clone)]
pub struct OsimCoupler {
    pub name: String,
    pub independent: String,
    pub dependent: String,
    pub scale: f64,
    pub function: Function,
}

#[derive(Debug, Clone)]
pub struct OsimModel {
    pub path: PathBuf,
    pub name: String,
    pub muscles: Vec<OsimMuscle>,
    pub coordinate_actuators: Vec<OsimCoordinateActuator>,
    pub coordinates: Vec<OsimCoordinate>,
    pub couplers: Vec<OsimCoupler>,
    /// ForceSet objects of classes this reader does not know, "name (Class)".
    pub unrecognised_forces: Vec<String>,
    /// Actuators that are neither muscles nor CoordinateActuators (not modelled).
    pub other_actuators: Vec<String>,
    /// Joint name → (parent body, child body); "ground" for ground.
    pub joint_bodies: HashMap<String, (String, String)>,
    /// Per muscle (same order as `muscles`): the bodies its path points lie on.
    pub muscle_bodies: Vec<Vec<String>>,
}

/// Force classes that are neither muscles nor actuators: passive elements
/// and contact, which inverse dynamics already includes in tau.
const PASSIVE_FORCES: &[&str] = &[
    "Ligament",
    "Blankevoort1991Ligament",
    "CoordinateLimitForce",
    "SpringGeneralizedForce",
    "ExpressionBasedCoordinateForce",
    "ExpressionBasedPointToPointForce",
    "ExpressionBasedBushingForce",
    "BushingForce",
    "FunctionBasedBushingForce",
    "PointToPointSpring",
    "PrescribedForce",
    "ElasticFoundationForce",
    "HuntCrossleyForce",
    "SmoothSphereHalfSpaceForce",
    "ExternalForce",
    "PathSpring",
    "ClutchedPathSpring",
];
/// Actuators the engine does not model as muscles or reserves.
const OTHER_ACTUATORS: &[&str] = &[
    "PointActuator",
    "TorqueActuator",
    "BodyActuator",
    "PointToPointActuator",
    "ActivationCoordinateActuator",
    "McKibbenActuator",
];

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
        let forces = read_forces(force_set, path)?;
        let coordinates = read_coordinates(model);
        let couplers = read_constraints(model, &coordinates, path)?;
        let joint_bodies = model
            .descendants()
            .filter(is_joint)
            .filter_map(|j| {
                let (p, c) = joint_parent_child(j)?;
                Some((j.attribute("name")?.to_string(), (p, c)))
            })
            .collect();
        let muscles = forces.muscles;
        for (i, a) in muscles.iter().enumerate() {
            if muscles[..i].iter().any(|b| b.name == a.name) {
                return Err(err(format!(
                    "muscle name '{}' appears twice in the ForceSet: each muscle's name must be unique",
                    a.name
                )));
            }
        }
        let muscle_bodies = muscle_bodies(force_set, &muscles);
        if muscles.is_empty() {
            return Err(err(
                "model has no muscles (no ForceSet object with max_isometric_force)".into(),
            ));
        }
        Ok(OsimModel {
            path: path.to_path_buf(),
            name,
            muscles,
            coordinate_actuators: forces.coordinate_actuators,
            coordinates,
            couplers,
            unrecognised_forces: forces.unrecognised,
            other_actuators: forces.other_actuators,
            joint_bodies,
            muscle_bodies,
        })
    }

    /// Muscles whose path spans the joint of `coord` (path bodies on both
    /// sides of it in the body tree); None when the model names no path bodies.
    pub fn muscles_spanning(&self, coord: &str) -> Option<Vec<String>> {
        let c = self.coordinates.iter().find(|c| c.name == coord)?;
        let (_, child) = self.joint_bodies.get(&c.joint)?;
        if self.muscle_bodies.iter().all(Vec::is_empty) {
            return None;
        }
        // The subtree below the joint: bodies reachable from its child.
        let mut below: HashSet<&str> = HashSet::from([child.as_str()]);
        loop {
            let before = below.len();
            for (p, ch) in self.joint_bodies.values() {
                if below.contains(p.as_str()) {
                    below.insert(ch.as_str());
                }
            }
            if below.len() == before {
                break;
            }
        }
        Some(
            self.muscles
                .iter()
                .zip(&self.muscle_bodies)
                .filter(|(_, bodies)| {
                    let inside = bodies.iter().filter(|b| below.contains(b.as_str())).count();
                    inside > 0 && inside < bodies.len()
                })
                .map(|(m, _)| m.name.clone())
                .collect(),
        )
    }
}

/// Last path component of a frame or body path: "/bodyset/tibia_r" → "tibia_r".
fn body_name(path: &str) -> String {
    let p = path.trim();
    let last = p.rsplit('/').next().unwrap_or(p);
    last.to_string()
}

/// (parent body, child body) of a joint: 4.x sockets (possibly through the
/// joint's offset frames), or 3.x `parent_body` with the enclosing Body as child.
fn joint_parent_child(joint: Node) -> Option<(String, String)> {
    if let Some(pb) = child_text(joint, "parent_body") {
        let child = joint
            .ancestors()
            .find(|n| n.has_tag_name("Body"))?
            .attribute("name")?;
        return Some((body_name(pb), child.to_string()));
    }
    let resolve = |socket: &str| -> Option<String> {
        let f = child_text(joint, socket)?.trim();
        let local = f.trim_start_matches("frames/");
        for fr in joint
            .children()
            .filter(|n| n.has_tag_name("frames"))
            .flat_map(|f| f.children().filter(|n| n.is_element()))
        {
            if fr.attribute("name") == Some(local) {
                return child_text(fr, "socket_parent").map(body_name);
            }
        }
        Some(body_name(f))
    };
    Some((
        resolve("socket_parent_frame")?,
        resolve("socket_child_frame")?,
    ))
}

/// Bodies of a muscle's path points (4.x `socket_parent_frame`, 3.x `body`).
fn path_bodies(muscle: Node) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for pp in muscle.descendants().filter(|n| {
        n.is_element()
            && n.tag_name().name().ends_with("PathPoint")
            && n.attribute("name").is_some()
    }) {
        if let Some(b) = child_text(pp, "socket_parent_frame").or_else(|| child_text(pp, "body")) {
            let b = body_name(b);
            if !out.contains(&b) {
                out.push(b);
            }
        }
    }
    out
}

fn is_force_object(n: Node) -> bool {
    n.parent().is_some_and(|p| p.has_tag_name("objects"))
        && n.parent()
            .and_then(|p| p.parent())
            .is_some_and(|g| g.has_tag_name("ForceSet"))
}

/// Rotational unless the joint type or the CustomJoint axis says translational.
fn coordinate_is_rotational(joint: Node, coord: Node, name: &str) -> bool {
    if let Some(mt) = child_text(coord, "motion_type") {
        return mt.trim() != "translational";
    }
    let jt = joint.tag_name().name();
    if jt == "SliderJoint" {
        return false;
    }
    let idx = joint
        .descendants()
        .filter(|n| n.has_tag_name("Coordinate"))
        .position(|n| n == coord)
        .unwrap_or(0);
    match jt {
        "PlanarJoint" => return idx == 0,
        "FreeJoint" => return idx < 3,
        _ => {}
    }
    for ax in joint
        .descendants()
        .filter(|n| n.has_tag_name("TransformAxis"))
    {
        let names = child_text(ax, "coordinates").unwrap_or("");
        if names.split_whitespace().any(|c| c == name) {
            return !ax
                .attribute("name")
                .unwrap_or("")
                .starts_with("translation");
        }
    }
    true
}

/// Enforced CoordinateCouplerConstraints; any other enforced constraint is an
/// error (its forces are not in the equilibrium this engine solves).
fn read_constraints(
    model: Node,
    coords: &[OsimCoordinate],
    path: &Path,
) -> Result<Vec<OsimCoupler>, InputError> {
    let Some(set) = model.children().find(|n| n.has_tag_name("ConstraintSet")) else {
        return Ok(Vec::new());
    };
    let mut out = Vec::new();
    for c in set
        .children()
        .filter(|n| n.has_tag_name("objects"))
        .flat_map(|o| o.children().filter(|n| n.is_element()))
    {
        let cname = c.attribute("name").unwrap_or("").to_string();
        let class = c.tag_name().name();
        let enforced = match (child_text(c, "isEnforced"), child_text(c, "isDisabled")) {
            (Some(e), _) => e.trim() == "true",
            (None, Some(d)) => d.trim() != "true",
            (None, None) => true,
        };
        if !enforced {
            continue;
        }
        let err =
            |m: String| InputError::format(path, format!("constraint '{cname}' ({class}): {m}"));
        if class != "CoordinateCouplerConstraint" {
            return Err(err(
                "only CoordinateCouplerConstraint is supported; disable this constraint \
                 (isEnforced false) or remove it"
                    .into(),
            ));
        }
        out.push(read_coupler(c, &cname, coords, &err)?);
    }
    Ok(out)
}

/// One enforced CoordinateCouplerConstraint: one independent coordinate, a
/// known dependent one, a supported function (not Constant) and its scale.
fn read_coupler(
    c: Node,
    cname: &str,
    coords: &[OsimCoordinate],
    err: &dyn Fn(String) -> InputError,
) -> Result<OsimCoupler, InputError> {
    let independent: Vec<String> = child_text(c, "independent_coordinate_names")
        .unwrap_or("")
        .split_whitespace()
        .map(str::to_string)
        .collect();
    let dependent = child_text(c, "dependent_coordinate_name")
        .unwrap_or("")
        .trim()
        .to_string();
    if independent.len() != 1 {
        return Err(err(format!(
            "needs exactly one independent coordinate, has {:?} (several are not supported)",
            independent
        )));
    }
    for name in independent.iter().chain(std::iter::once(&dependent)) {
        if !coords.iter().any(|k| &k.name == name) {
            return Err(err(format!("names unknown coordinate '{name}'")));
        }
    }
    let func = c
        .children()
        .find(|n| n.has_tag_name("coupled_coordinates_function"))
        .and_then(|f| f.children().find(|n| n.is_element()))
        .ok_or_else(|| err("has no <coupled_coordinates_function>".into()))?;
    let function = Function::parse(func).map_err(|m| err(m))?;
    if function.is_constant() {
        return Err(err(
        "a Constant coupler function is not supported: OpenSim 4.6 does not hold the dependent \
         coordinate at scale·c with it (it holds the independent one); lock the dependent coordinate instead"
            .into(),
    ));
    }
    let scale = match child_text(c, "scale_factor") {
        None => 1.0,
        Some(t) => parse_num(t)
            .filter(|v| v.is_finite())
            .ok_or_else(|| err(format!("scale_factor '{}' is not a number", t.trim())))?,
    };
    Ok(OsimCoupler {
        name: cname.to_string(),
        independent: independent[0].clone(),
        dependent,
        scale,
        function,
    })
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

/// What a ForceSet holds: muscles (and PathActuators), CoordinateActuators,
/// and the names of actuators and forces that are not modelled.
struct Forces {
    muscles: Vec<OsimMuscle>,
    coordinate_actuators: Vec<OsimCoordinateActuator>,
    unrecognised: Vec<String>,
    other_actuators: Vec<String>,
}

fn read_forces(force_set: Node, path: &Path) -> Result<Forces, InputError> {
    let err = |m: String| InputError::format(path, m);
    let mut muscles = Vec::new();
    let mut coordinate_actuators = Vec::new();
    let mut unrecognised_forces = Vec::new();
    let mut other_actuators = Vec::new();
    for obj in force_set
        .descendants()
        .filter(|n| n.is_element() && n.attribute("name").is_some())
    {
        if !applies_force(obj) {
            continue;
        }
        let oname = obj.attribute("name").expect("filtered").to_string();
        if let Some(fmax) = child_text(obj, "max_isometric_force") {
            muscles.push(read_muscle(obj, oname, fmax, path)?);
        } else if obj.has_tag_name("PathActuator") {
            let f = child_num(obj, "optimal_force").unwrap_or(1.0);
            if !(f.is_finite() && f > 0.0) {
                return Err(err(format!(
                    "PathActuator '{oname}': optimal_force {f} must be positive and finite"
                )));
            }
            muscles.push(OsimMuscle {
                name: oname,
                class: "PathActuator".into(),
                max_isometric_force_n: f,
                min_control: child_num(obj, "min_control").unwrap_or(f64::NEG_INFINITY),
                max_control: child_num(obj, "max_control").unwrap_or(f64::INFINITY),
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
        } else if is_force_object(obj) && obj.tag_name().name().ends_with("Muscle") {
            return Err(err(format!(
                "muscle '{oname}' ({}) has no <max_isometric_force>",
                obj.tag_name().name()
            )));
        } else if is_force_object(obj) {
            let class = obj.tag_name().name();
            if OTHER_ACTUATORS.contains(&class) {
                other_actuators.push(format!("{oname} ({class})"));
            } else if !PASSIVE_FORCES.contains(&class) {
                unrecognised_forces.push(format!("{oname} ({class})"));
            }
        }
    }
    Ok(Forces {
        muscles,
        coordinate_actuators,
        unrecognised: unrecognised_forces,
        other_actuators,
    })
}

/// A muscle (a force object with `max_isometric_force`): its force must be
/// positive and finite; Thelen2003Muscle controls start at its minimum_activation.
fn read_muscle(
    obj: Node,
    oname: String,
    fmax: &str,
    path: &Path,
) -> Result<OsimMuscle, InputError> {
    let err = |m: String| InputError::format(path, m);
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
    Ok(OsimMuscle {
        name: oname,
        class,
        max_isometric_force_n: f,
        min_control,
        max_control,
    })
}

/// Every joint's own coordinates (root, locked, rotational or not).
fn read_coordinates(model: Node) -> Vec<OsimCoordinate> {
    let mut coordinates = Vec::new();
    for joint in model.descendants().filter(is_joint) {
        let jname = joint.attribute("name").unwrap_or("").to_string();
        let root = joint_is_root(joint);
        for c in joint.descendants().filter(|n| n.has_tag_name("Coordinate")) {
            // Only the joint's own coordinates, not those of nested joints (3.x layout).
            if c.ancestors().find(is_joint) != Some(joint) {
                continue;
            }
            let cname = c.attribute("name").unwrap_or("").to_string();
            let rotational = coordinate_is_rotational(joint, c, &cname);
            coordinates.push(OsimCoordinate {
                name: cname,
                joint: jname.clone(),
                is_root: root,
                locked: child_text(c, "locked").is_some_and(|t| t.trim() == "true"),
                rotational,
            });
        }
    }
    coordinates
}

/// Each muscle's path bodies (empty when its path names none).
fn muscle_bodies(force_set: Node, muscles: &[OsimMuscle]) -> Vec<Vec<String>> {
    muscles
        .iter()
        .map(|mu| {
            force_set
                .descendants()
                .find(|n| {
                    n.is_element()
                        && n.attribute("name") == Some(mu.name.as_str())
                        && applies_force(*n)
                })
                .map(path_bodies)
                .unwrap_or_default()
        })
        .collect()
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
