//! A serial chain read from a URDF: the joints from a base link to a tip
//! link, each with the rigid body it moves (docs/model.md, "Any serial
//! arm"). Fixed joints are merged: a link fixed to a moving body adds its
//! inertia to that body, and fixed joints between two moving joints
//! compose into the second one's origin. Links above the base and moving
//! joints beyond the tip are not part of the chain.

use nalgebra::{Matrix3, Rotation3, Vector3};
use std::collections::HashMap;

/// Why a URDF does not give a serial chain; each names the joint or link.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ChainError {
    /// The text is not XML, or not a `<robot>`.
    #[error("not a URDF: {0}")]
    Xml(String),
    /// An attribute is missing or not a number.
    #[error("{element} `{name}`: {what}")]
    Bad {
        /// The element kind (`joint`, `link`).
        element: &'static str,
        /// Its name.
        name: String,
        /// What is wrong.
        what: String,
    },
    /// A link named as base or tip, or in a joint, that the URDF lacks.
    #[error("no link `{0}` in the URDF")]
    UnknownLink(String),
    /// The tip is not below the base.
    #[error("link `{tip}` is not below link `{base}`")]
    NotBelow {
        /// The base link.
        base: String,
        /// The tip link.
        tip: String,
    },
    /// The tree branches into several moving joints and no tip was given.
    #[error(
        "link `{link}` has moving joints {joints:?} below it: name a tip link to pick the chain"
    )]
    Branch {
        /// The link where the tree branches.
        link: String,
        /// The moving joints below it.
        joints: Vec<String>,
    },
    /// A joint type the chain cannot hold (floating, planar).
    #[error("joint `{joint}` is {kind}: only revolute, continuous, prismatic and fixed joints can be in the chain")]
    Unsupported {
        /// The joint.
        joint: String,
        /// Its type.
        kind: String,
    },
    /// A mimic joint in the chain.
    #[error("joint `{0}` is a mimic joint: the chain takes independent joints only")]
    Mimic(String),
    /// The link a moving joint moves has no mass.
    #[error(
        "joint `{joint}` moves link `{link}`, which has no <inertial> (nor a link fixed to it)"
    )]
    MissingInertial {
        /// The joint.
        joint: String,
        /// The link it moves.
        link: String,
    },
    /// No moving joint between base and tip.
    #[error("no moving joint between link `{base}` and link `{tip}`")]
    NoJoints {
        /// The base link.
        base: String,
        /// The tip link.
        tip: String,
    },
}

/// How a joint moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// About its axis (revolute with limits, or continuous).
    Revolute,
    /// Along its axis.
    Prismatic,
}

/// A rigid body: its mass, centre of mass and rotational inertia about the
/// centre of mass, in the frame of the joint that moves it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    /// Mass (kg).
    pub mass: f64,
    /// Centre of mass (m).
    pub com: Vector3<f64>,
    /// Inertia about the centre of mass (kg m²).
    pub inertia: Matrix3<f64>,
}

impl Body {
    const NONE: Body = Body {
        mass: 0.0,
        com: Vector3::new(0.0, 0.0, 0.0),
        inertia: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// This body seen from a frame in which its frame sits at `pos` turned by `rot`.
    fn moved(&self, rot: &Matrix3<f64>, pos: &Vector3<f64>) -> Body {
        Body {
            mass: self.mass,
            com: rot * self.com + pos,
            inertia: rot * self.inertia * rot.transpose(),
        }
    }

    /// The two bodies as one (parallel-axis theorem), both in one frame.
    /// Massless bodies have no centre of mass to shift about: their
    /// rotational inertias add as they are (AKB's PUMA link 1 is one).
    fn joined(&self, other: &Body) -> Body {
        let mass = self.mass + other.mass;
        if mass == 0.0 {
            return Body {
                inertia: self.inertia + other.inertia,
                ..Body::NONE
            };
        }
        let com = (self.com * self.mass + other.com * other.mass) / mass;
        let shift = |b: &Body| {
            let d = b.com - com;
            b.inertia + (Matrix3::identity() * d.dot(&d) - d * d.transpose()) * b.mass
        };
        Body {
            mass,
            com,
            inertia: shift(self) + shift(other),
        }
    }
}

/// One moving joint of the chain and the body it moves.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainJoint {
    /// The URDF joint's name.
    pub name: String,
    /// Revolute or prismatic.
    pub kind: JointKind,
    /// Unit axis, in the joint's frame.
    pub axis: Vector3<f64>,
    /// The joint frame's orientation in the previous body's frame (at q = 0).
    pub rot: Matrix3<f64>,
    /// The joint frame's origin in the previous body's frame (at q = 0).
    pub pos: Vector3<f64>,
    /// The body it moves, links fixed to it merged, in the joint's frame.
    pub body: Body,
    /// Position limits (rad or m); infinite for a continuous joint.
    pub lower: f64,
    /// Upper position limit.
    pub upper: f64,
    /// Velocity limit (rad/s or m/s); infinite when the URDF gives none.
    pub velocity: f64,
    /// Effort limit (N m or N); infinite when the URDF gives none.
    pub effort: f64,
}

/// A serial chain of moving joints from a base link to a tip link.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    /// The base link (fixed, its z axis up against gravity).
    pub base: String,
    /// The tip link.
    pub tip: String,
    /// The moving joints, base to tip.
    pub joints: Vec<ChainJoint>,
}

/// A URDF joint as read.
struct UrdfJoint {
    name: String,
    kind: String,
    parent: String,
    child: String,
    rot: Matrix3<f64>,
    pos: Vector3<f64>,
    axis: Vector3<f64>,
    limit: [f64; 4],
    mimic: bool,
}

impl Chain {
    /// The chain of `urdf` from `base` (default: the root link) to `tip`
    /// (default: the end of the only moving path below the base).
    pub fn from_urdf(
        urdf: &str,
        base: Option<&str>,
        tip: Option<&str>,
    ) -> Result<Chain, ChainError> {
        let doc = roxmltree::Document::parse(urdf).map_err(|e| ChainError::Xml(e.to_string()))?;
        let robot = doc.root_element();
        if robot.tag_name().name() != "robot" {
            return Err(ChainError::Xml("the root element is not <robot>".into()));
        }
        let mut links = HashMap::new();
        for l in robot.children().filter(|n| n.has_tag_name("link")) {
            let name = attr(&l, "link", "name")?;
            links.insert(name.clone(), link_body(&l, &name)?);
        }
        let mut joints = Vec::new();
        for j in robot.children().filter(|n| n.has_tag_name("joint")) {
            joints.push(read_joint(&j)?);
        }
        for j in &joints {
            for l in [&j.parent, &j.child] {
                if !links.contains_key(l) {
                    return Err(ChainError::UnknownLink(l.clone()));
                }
            }
        }
        let base = match base {
            Some(b) => b.to_string(),
            None => root_link(&links, &joints)?,
        };
        for link in std::iter::once(base.as_str()).chain(tip) {
            if !links.contains_key(link) {
                return Err(ChainError::UnknownLink(link.into()));
            }
        }
        let path = path_to_tip(&joints, &base, tip)?;
        build(&links, &joints, base, path)
    }

    /// The number of moving joints.
    pub fn len(&self) -> usize {
        self.joints.len()
    }

    /// True when the chain has no moving joint (never, from [`Chain::from_urdf`]).
    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }

    /// Scales the mass and rotational inertia of the body joint `k` moves by
    /// `factor` (a model error, or a check that a comparison notices one).
    pub fn scale_body(&mut self, k: usize, factor: f64) {
        let b = &mut self.joints[k].body;
        b.mass *= factor;
        b.inertia *= factor;
    }
}

/// The link that is no joint's child.
fn root_link(links: &HashMap<String, Body>, joints: &[UrdfJoint]) -> Result<String, ChainError> {
    let mut roots: Vec<&String> = links
        .keys()
        .filter(|l| joints.iter().all(|j| &j.child != *l))
        .collect();
    roots.sort();
    match roots.as_slice() {
        [one] => Ok((*one).clone()),
        _ => Err(ChainError::Xml(format!(
            "the URDF has roots {roots:?}, not one tree"
        ))),
    }
}

/// The joints from `base` down to `tip`, in order. Without a tip, the path
/// follows the only moving joint below each link, and fixed joints when
/// no moving one is below.
fn path_to_tip<'a>(
    joints: &'a [UrdfJoint],
    base: &str,
    tip: Option<&str>,
) -> Result<Vec<&'a UrdfJoint>, ChainError> {
    let Some(tip) = tip else {
        return only_path(joints, base);
    };
    let mut path = Vec::new();
    let mut at = tip.to_string();
    while at != base {
        let Some(j) = joints.iter().find(|j| j.child == at) else {
            return Err(ChainError::NotBelow {
                base: base.into(),
                tip: tip.into(),
            });
        };
        path.push(j);
        at = j.parent.clone();
    }
    path.reverse();
    Ok(path)
}

/// The path below `base` when the tree has one moving path: at each link,
/// the one joint whose subtree holds a moving joint (fixed side branches
/// with none are merged later); two such joints are a branch.
fn only_path<'a>(joints: &'a [UrdfJoint], base: &str) -> Result<Vec<&'a UrdfJoint>, ChainError> {
    let mut path = Vec::new();
    let mut at = base.to_string();
    loop {
        let leads: Vec<(&UrdfJoint, Vec<String>)> = joints
            .iter()
            .filter(|j| j.parent == at)
            .map(|j| (j, moving_below(joints, j)))
            .filter(|(_, moving)| !moving.is_empty())
            .collect();
        match leads.as_slice() {
            [] => return Ok(path),
            [(one, _)] => {
                path.push(*one);
                at = one.child.clone();
            }
            _ => {
                let mut all: Vec<String> = leads.into_iter().flat_map(|(_, m)| m).collect();
                all.sort();
                return Err(ChainError::Branch {
                    link: at,
                    joints: all,
                });
            }
        }
    }
}

/// The moving joints in the subtree of joint `j`, itself included.
fn moving_below(joints: &[UrdfJoint], j: &UrdfJoint) -> Vec<String> {
    let mut out = Vec::new();
    if j.kind != "fixed" {
        out.push(j.name.clone());
    }
    for k in joints.iter().filter(|k| k.parent == j.child) {
        out.extend(moving_below(joints, k));
    }
    out
}

/// The chain along `path`: each moving joint with its origin composed
/// through the fixed joints before it, and its body merged with the links
/// fixed to it (on the path or hanging from it).
fn build(
    links: &HashMap<String, Body>,
    joints: &[UrdfJoint],
    base: String,
    path: Vec<&UrdfJoint>,
) -> Result<Chain, ChainError> {
    let tip = path
        .last()
        .map(|j| j.child.clone())
        .unwrap_or_else(|| base.clone());
    let on_path: Vec<&str> = path.iter().map(|j| j.name.as_str()).collect();
    let mut out: Vec<ChainJoint> = Vec::new();
    // The transform from the last moving body's frame to the current link.
    let (mut rot, mut pos) = (Matrix3::identity(), Vector3::zeros());
    for j in &path {
        check_kind(j)?;
        let (r, p) = (rot * j.rot, rot * j.pos + pos);
        if j.kind == "fixed" {
            (rot, pos) = (r, p);
        } else {
            out.push(moving_joint(j, r, p));
            (rot, pos) = (Matrix3::identity(), Vector3::zeros());
        }
        // The link's own inertia and the fixed links hanging from it (off
        // the path), all in the moving body's frame.
        let mut body = links[&j.child].moved(&rot, &pos);
        body = body.joined(&fixed_subtree(
            links, joints, &j.child, &on_path, &rot, &pos,
        ));
        // Before the first moving joint, a link is fixed to the base: the
        // ground carries it.
        if let Some(last) = out.last_mut() {
            last.body = last.body.joined(&body);
        }
    }
    for (j, cj) in path.iter().filter(|j| j.kind != "fixed").zip(&out) {
        if cj.body.mass == 0.0 && cj.body.inertia == Matrix3::zeros() {
            return Err(ChainError::MissingInertial {
                joint: j.name.clone(),
                link: j.child.clone(),
            });
        }
    }
    if out.is_empty() {
        return Err(ChainError::NoJoints { base, tip });
    }
    Ok(Chain {
        base,
        tip,
        joints: out,
    })
}

/// The links fixed (through fixed joints only) below `link`, off the path.
fn fixed_subtree(
    links: &HashMap<String, Body>,
    joints: &[UrdfJoint],
    link: &str,
    on_path: &[&str],
    rot: &Matrix3<f64>,
    pos: &Vector3<f64>,
) -> Body {
    let mut total = Body::NONE;
    for j in joints
        .iter()
        .filter(|j| j.parent == link && j.kind == "fixed" && !on_path.contains(&j.name.as_str()))
    {
        let (r, p) = (rot * j.rot, rot * j.pos + pos);
        total = total
            .joined(&links[&j.child].moved(&r, &p))
            .joined(&fixed_subtree(links, joints, &j.child, on_path, &r, &p));
    }
    total
}

fn check_kind(j: &UrdfJoint) -> Result<(), ChainError> {
    if j.mimic {
        return Err(ChainError::Mimic(j.name.clone()));
    }
    match j.kind.as_str() {
        "revolute" | "continuous" | "prismatic" | "fixed" => Ok(()),
        other => Err(ChainError::Unsupported {
            joint: j.name.clone(),
            kind: other.into(),
        }),
    }
}

fn moving_joint(j: &UrdfJoint, rot: Matrix3<f64>, pos: Vector3<f64>) -> ChainJoint {
    let [lower, upper, effort, velocity] = j.limit;
    let continuous = j.kind == "continuous";
    ChainJoint {
        name: j.name.clone(),
        kind: if j.kind == "prismatic" {
            JointKind::Prismatic
        } else {
            JointKind::Revolute
        },
        axis: j.axis.normalize(),
        rot,
        pos,
        body: Body::NONE,
        lower: if continuous { f64::NEG_INFINITY } else { lower },
        upper: if continuous { f64::INFINITY } else { upper },
        velocity,
        effort,
    }
}

fn attr(n: &roxmltree::Node, element: &'static str, key: &str) -> Result<String, ChainError> {
    n.attribute(key)
        .map(str::to_string)
        .ok_or_else(|| ChainError::Bad {
            element,
            name: n.attribute("name").unwrap_or("?").into(),
            what: format!("no `{key}` attribute"),
        })
}

/// Numbers in attribute `key` of `n`'s child `<child>`, `default` when absent.
fn numbers<const N: usize>(
    n: &roxmltree::Node,
    child: &str,
    key: &str,
    default: [f64; N],
    (element, name): (&'static str, &str),
) -> Result<[f64; N], ChainError> {
    let Some(text) = n
        .children()
        .find(|c| c.has_tag_name(child))
        .and_then(|c| c.attribute(key))
    else {
        return Ok(default);
    };
    let bad = || ChainError::Bad {
        element,
        name: name.into(),
        what: format!("<{child} {key}=\"{text}\"> is not {N} numbers"),
    };
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|s| s.parse().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    v.try_into().map_err(|_| bad())
}

/// The `<origin>` of `n`: rotation (URDF rpy: Rz(y) Ry(p) Rx(r)) and offset.
fn origin(
    n: &roxmltree::Node,
    who: (&'static str, &str),
) -> Result<(Matrix3<f64>, Vector3<f64>), ChainError> {
    let xyz = numbers(n, "origin", "xyz", [0.0; 3], who)?;
    let [r, p, y] = numbers(n, "origin", "rpy", [0.0; 3], who)?;
    let rot = Rotation3::from_euler_angles(r, p, y).into_inner();
    Ok((rot, Vector3::from(xyz)))
}

fn link_body(l: &roxmltree::Node, name: &str) -> Result<Body, ChainError> {
    let Some(inertial) = l.children().find(|c| c.has_tag_name("inertial")) else {
        return Ok(Body::NONE);
    };
    let who = ("link", name);
    let [mass] = numbers(&inertial, "mass", "value", [f64::NAN], who)?;
    let (rot, com) = origin(&inertial, who)?;
    let i = |k: &str| numbers(&inertial, "inertia", k, [f64::NAN], who).map(|[v]| v);
    let (xx, xy, xz, yy, yz, zz) = (
        i("ixx")?,
        i("ixy")?,
        i("ixz")?,
        i("iyy")?,
        i("iyz")?,
        i("izz")?,
    );
    let inertia = Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz);
    if !mass.is_finite() || mass < 0.0 || inertia.iter().any(|v| !v.is_finite()) {
        return Err(ChainError::Bad {
            element: "link",
            name: name.into(),
            what: "its <inertial> needs a finite, non-negative <mass> and all six <inertia> terms"
                .into(),
        });
    }
    Ok(Body {
        mass,
        com,
        inertia: rot * inertia * rot.transpose(),
    })
}

fn read_joint(j: &roxmltree::Node) -> Result<UrdfJoint, ChainError> {
    let name = attr(j, "joint", "name")?;
    let who = ("joint", name.as_str());
    let link_of = |tag: &str| {
        j.children()
            .find(|c| c.has_tag_name(tag))
            .and_then(|c| c.attribute("link"))
            .map(str::to_string)
            .ok_or_else(|| ChainError::Bad {
                element: "joint",
                name: name.clone(),
                what: format!("no <{tag} link=\"...\">"),
            })
    };
    let (rot, pos) = origin(j, who)?;
    let inf = f64::INFINITY;
    let limit = [
        numbers(j, "limit", "lower", [-inf], who)?[0],
        numbers(j, "limit", "upper", [inf], who)?[0],
        numbers(j, "limit", "effort", [inf], who)?[0],
        numbers(j, "limit", "velocity", [inf], who)?[0],
    ];
    Ok(UrdfJoint {
        kind: attr(j, "joint", "type")?,
        parent: link_of("parent")?,
        child: link_of("child")?,
        rot,
        pos,
        axis: Vector3::from(numbers(j, "axis", "xyz", [1.0, 0.0, 0.0], who)?),
        limit,
        mimic: j.children().any(|c| c.has_tag_name("mimic")),
        name,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const LINK: &str = r#"<inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>"#;

    /// A URDF of links `a`, `b`, `c`, ... and the joints given.
    fn urdf(links: &[&str], joints: &[(&str, &str, &str, &str, &str)]) -> String {
        let mut s = String::from("<robot name=\"t\">");
        for l in links {
            let body = if l.ends_with('!') { "" } else { LINK };
            s += &format!("<link name=\"{}\">{body}</link>", l.trim_end_matches('!'));
        }
        for (name, kind, parent, child, extra) in joints {
            s += &format!(
                "<joint name=\"{name}\" type=\"{kind}\"><parent link=\"{parent}\"/><child link=\"{child}\"/><axis xyz=\"0 0 1\"/>{extra}</joint>"
            );
        }
        s + "</robot>"
    }

    #[test]
    fn refusals_name_the_joint_or_link_and_the_rule() {
        let two = |k: &str, extra: &str| {
            urdf(
                &["a", "b", "c"],
                &[("j1", "revolute", "a", "b", ""), ("j2", k, "b", "c", extra)],
            )
        };
        let err =
            |u: &str, tip: Option<&str>| Chain::from_urdf(u, None, tip).unwrap_err().to_string();
        for kind in ["floating", "planar"] {
            assert_eq!(
                err(&two(kind, ""), None),
                format!("joint `j2` is {kind}: only revolute, continuous, prismatic and fixed joints can be in the chain")
            );
        }
        assert_eq!(
            err(&two("revolute", "<mimic joint=\"j1\"/>"), None),
            "joint `j2` is a mimic joint: the chain takes independent joints only"
        );
        let massless = urdf(&["a", "b!"], &[("j1", "revolute", "a", "b", "")]);
        assert_eq!(
            err(&massless, None),
            "joint `j1` moves link `b`, which has no <inertial> (nor a link fixed to it)"
        );
        let branch = urdf(
            &["a", "b", "c", "d"],
            &[
                ("j1", "revolute", "a", "b", ""),
                ("j2", "revolute", "b", "c", ""),
                ("j3", "fixed", "b", "x", ""),
            ],
        );
        assert!(err(&branch, None).contains("no link `x`"));
        let branch = urdf(
            &["a", "b", "c", "d", "e"],
            &[
                ("j1", "revolute", "a", "b", ""),
                ("j2", "revolute", "b", "c", ""),
                ("j3", "fixed", "b", "d", ""),
                ("j4", "prismatic", "d", "e", ""),
            ],
        );
        assert_eq!(
            err(&branch, None),
            "link `b` has moving joints [\"j2\", \"j4\"] below it: name a tip link to pick the chain"
        );
        // With a tip, the branch is left out and the chain is j1, j2.
        let c = Chain::from_urdf(&branch, None, Some("c")).unwrap();
        assert_eq!(
            c.joints.iter().map(|j| j.name.as_str()).collect::<Vec<_>>(),
            ["j1", "j2"]
        );
        assert_eq!(
            err(&branch, Some("nowhere")),
            "no link `nowhere` in the URDF"
        );
        let above = Chain::from_urdf(&branch, Some("c"), Some("a"));
        assert_eq!(
            above.unwrap_err().to_string(),
            "link `a` is not below link `c`"
        );
        assert_eq!(
            err(&urdf(&["a", "b"], &[("j1", "fixed", "a", "b", "")]), None),
            "no moving joint between link `a` and link `a`"
        );
        assert!(err("<robot><link", None).starts_with("not a URDF: "));
        let bad = two("revolute", "<origin xyz=\"0 zero 0\"/>");
        assert_eq!(
            err(&bad, None),
            "joint `j2`: <origin xyz=\"0 zero 0\"> is not 3 numbers"
        );
    }

    #[test]
    fn fixed_links_merge_into_the_body_they_hang_from() {
        // b carries c (fixed, 1 m along x): one body of 2 kg, its centre of
        // mass half-way, its inertia about it grown by the parallel axes.
        let u = urdf(
            &["a", "b", "c"],
            &[
                ("j1", "revolute", "a", "b", ""),
                ("f", "fixed", "b", "c", "<origin xyz=\"1 0 0\"/>"),
            ],
        );
        let c = Chain::from_urdf(&u, None, None).unwrap();
        let b = c.joints[0].body;
        assert_eq!((c.len(), c.tip.as_str(), b.mass), (1, "b", 2.0));
        assert_eq!(b.com, Vector3::new(0.5, 0.0, 0.0));
        assert!((b.inertia[(2, 2)] - (0.2 + 2.0 * 0.25)).abs() < 1e-15);
        assert!((b.inertia[(0, 0)] - 0.2).abs() < 1e-15);
    }
}
