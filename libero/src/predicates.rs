//! LIBERO's goal predicates as pure functions of what MuJoCo gives (body
//! and site poses, site sizes, the contact list), and a problem's goal as
//! LIBERO decides success: the conjunction of its top-level atoms
//! (`Libero_Floor_Manipulation._check_success`). The checks, thresholds
//! and quirks are libero 0.1.1's `envs/predicates/base_predicates.py`,
//! `envs/object_states/base_object_states.py` and
//! `envs/objects/site_object.py` / `target_zones.py`.
//!
//! ```
//! use ata_libero::predicates::{in_box, SitePose};
//! // basket_1_contain_region: a box site 6.1 x 6.1 x 6.9 cm (half sizes).
//! let site = SitePose { pos: [0.0, 0.26, 0.07], mat: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]] };
//! let size = [0.06108, 0.06108, 0.06949];
//! assert!(in_box(&site, size, [0.01, 0.25, 0.03]));
//! assert!(!in_box(&site, size, [0.10, 0.26, 0.03]));
//! ```

use crate::bddl::{Formula, ObjectName, Predicate, PredicateKind, Problem};

/// A body of the compiled model, by MuJoCo id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct BodyId(pub usize);

/// A site of the compiled model, by MuJoCo id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct SiteId(pub usize);

/// A site's `site_xpos` and `site_xmat` (rows first).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SitePose {
    pub pos: [f64; 3],
    pub mat: [[f64; 3]; 3],
}

/// How far `Up` lifts: `body_xpos.z >= 1.0` (`base_predicates.Up`), metres.
pub const UP_HEIGHT: f64 = 1.0;
/// `In` tolerates the object's origin this far below the region's box
/// (`SiteObject.in_box`, `lb[2] -= 0.01`), metres.
pub const IN_BOX_BELOW: f64 = 0.01;
/// `On` an object: the two origins within this horizontal distance
/// (`ObjectState.check_ontop`), metres.
pub const ON_TOP_XY: f64 = 0.03;
/// `On` a region: the origin from 5 mm below the box's top face
/// (`SiteObject.under`, `total_size[2] - 0.005`) ...
pub const UNDER_BELOW: f64 = 0.005;
/// ... to `other_height` 0.10 above it.
pub const UNDER_ABOVE: f64 = 0.10;

fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
}

/// `SiteObject.in_box` (and `TargetZone.in_box`, the same): the box of half
/// extents `|site_xmat @ size|` around the site, its floor lowered by 1 cm;
/// true iff `point` is strictly inside on all three axes. The size is
/// rotated, not the point: LIBERO's "a little bit hacky" axis-aligned box.
pub fn in_box(site: &SitePose, size: [f64; 3], point: [f64; 3]) -> bool {
    let half = mat_vec(&site.mat, size).map(f64::abs);
    (0..3).all(|i| {
        let lb = site.pos[i] - half[i] - if i == 2 { IN_BOX_BELOW } else { 0.0 };
        let ub = site.pos[i] + half[i];
        point[i] > lb && point[i] < ub
    })
}

/// `SiteObject.under`: `d = site_xmat @ (point - site_pos)` (as written:
/// the matrix, not its transpose), `size.z - 0.005 < d.z < size.z + 0.10`
/// and `|d.x| < size.x`, `|d.y| < size.y`.
pub fn under(site: &SitePose, size: [f64; 3], point: [f64; 3]) -> bool {
    let d = mat_vec(&site.mat, [0, 1, 2].map(|i| point[i] - site.pos[i]));
    size[2] - UNDER_BELOW < d[2]
        && d[2] < size[2] + UNDER_ABOVE
        && d[0].abs() < size[0]
        && d[1].abs() < size[1]
}

/// `ObjectState.check_ontop` of `below` about `above` (body origins):
/// `z(below) <= z(above)`, the two in contact, and their origins less than
/// 3 cm apart horizontally.
pub fn on_top(below: [f64; 3], above: [f64; 3], touching: bool) -> bool {
    let xy = ((below[0] - above[0]).powi(2) + (below[1] - above[1]).powi(2)).sqrt();
    below[2] <= above[2] && touching && xy < ON_TOP_XY
}

/// `base_predicates.Up`.
pub fn up(pos: [f64; 3]) -> bool {
    pos[2] >= UP_HEIGHT
}

/// Which object each geom counts for in robosuite's `check_contact`: an
/// object's `contact_geoms` are the geoms of its body tree in group 0
/// (`mjcf_utils._element_filter`: group unset or "0"); visual geoms and
/// other groups never count. Objects are identified by their root body
/// (MuJoCo's `body_rootid`), which for a LIBERO object is `{name}_main`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ContactGeoms(Vec<Option<BodyId>>);

impl ContactGeoms {
    /// From the model's `geom_bodyid`, `body_rootid` and `geom_group`.
    pub fn new(geom_body: &[i32], body_root: &[i32], geom_group: &[i32]) -> Self {
        Self(
            geom_body
                .iter()
                .zip(geom_group)
                .map(|(&b, &group)| {
                    let root = usize::try_from(b).ok().and_then(|b| body_root.get(b));
                    match (group, root) {
                        (0, Some(&r)) => usize::try_from(r).ok().map(BodyId),
                        _ => None,
                    }
                })
                .collect(),
        )
    }

    fn owner(&self, geom: i32) -> Option<BodyId> {
        usize::try_from(geom)
            .ok()
            .and_then(|g| self.0.get(g).copied().flatten())
    }

    /// robosuite's `MujocoEnv.check_contact(a, b)`: some active contact
    /// (`data.contact[:ncon]`, its `geom` pairs) joins a contact geom of
    /// `a` to one of `b`, either way round.
    pub fn touching(
        &self,
        contacts: impl IntoIterator<Item = [i32; 2]>,
        a: BodyId,
        b: BodyId,
    ) -> bool {
        contacts.into_iter().any(|[g1, g2]| {
            let (o1, o2) = (self.owner(g1), self.owner(g2));
            (o1 == Some(a) && o2 == Some(b)) || (o1 == Some(b) && o2 == Some(a))
        })
    }
}

/// The model's names, for resolving a goal once.
pub trait ModelNames {
    fn body(&self, name: &str) -> Option<BodyId>;
    /// A site's id and `site_size`.
    fn site(&self, name: &str) -> Option<(SiteId, [f64; 3])>;
}

/// What the goal reads on each check.
pub trait SimState {
    fn body_pos(&self, body: BodyId) -> [f64; 3];
    fn site_pose(&self, site: SiteId) -> SitePose;
    /// [`ContactGeoms::touching`] on the current contacts.
    fn touching(&self, a: BodyId, b: BodyId) -> bool;
}

/// A region predicates refer to by `{target}_{name}`: its site, the
/// site's size, and the object whose XML defines it, if any.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegionSite {
    pub site: SiteId,
    pub size: [f64; 3],
    /// `SiteObject.parent_name`: the object for sites of an object's XML
    /// (`basket_1` for `basket_1_contain_region`); none for the floor's
    /// `TargetZone`s.
    pub parent: Option<BodyId>,
}

/// One goal atom, its names resolved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Atom {
    /// `In(object, region)`: `SiteObjectState.check_contact` is always true,
    /// so this is [`in_box`] of the object's origin.
    InRegion { object: BodyId, region: RegionSite },
    /// `On(object, region)`: [`under`], and contact with the region's parent
    /// when it has one (`SiteObjectState.check_ontop`).
    OnRegion { object: BodyId, region: RegionSite },
    /// `On(above, below)` for two objects: [`on_top`].
    OnObject { above: BodyId, below: BodyId },
    /// `Up(object)`.
    Up { object: BodyId },
}

impl Atom {
    pub fn holds(&self, sim: &impl SimState) -> bool {
        match *self {
            Self::InRegion { object, region } => in_box(
                &sim.site_pose(region.site),
                region.size,
                sim.body_pos(object),
            ),
            Self::OnRegion { object, region } => {
                under(
                    &sim.site_pose(region.site),
                    region.size,
                    sim.body_pos(object),
                ) && region.parent.is_none_or(|p| sim.touching(p, object))
            }
            Self::OnObject { above, below } => on_top(
                sim.body_pos(below),
                sim.body_pos(above),
                sim.touching(below, above),
            ),
            Self::Up { object } => up(sim.body_pos(object)),
        }
    }
}

/// Why a goal could not be resolved.
#[derive(Debug, thiserror::Error)]
pub enum PredicateError {
    #[error("line {line}: {name} is neither an object nor a region of the problem")]
    UnknownName { line: usize, name: String },
    #[error("the model has no body {body}")]
    MissingBody { body: String },
    #[error("the model has no site {site}")]
    MissingSite { site: String },
    #[error("line {line}: {kind:?} takes {expected} arguments, found {found}")]
    Arity {
        line: usize,
        kind: PredicateKind,
        expected: usize,
        found: usize,
    },
    #[error("line {line}: {what} is not evaluated yet")]
    Unsupported { line: usize, what: String },
    #[error("the goal is not a conjunction of atoms, which is all LIBERO evaluates")]
    NotConjunction,
}

/// A problem's goal: LIBERO's success is every atom holding.
#[derive(Debug, Clone, PartialEq)]
pub struct Goal {
    atoms: Vec<Atom>,
}

/// An argument of a predicate: a movable object or a region.
enum Arg {
    Object(BodyId),
    Region(RegionSite),
}

impl Goal {
    /// Resolves `problem`'s goal in the composed model. LIBERO evaluates
    /// only the atoms under the top-level `And` (bddl's `package_predicates`
    /// strips it; `_eval_predicate` takes 2- and 3-element atoms), so Or,
    /// Not and nesting are refused.
    pub fn resolve(problem: &Problem, model: &impl ModelNames) -> Result<Self, PredicateError> {
        let atoms: Vec<&Predicate> = match &problem.goal {
            Formula::Atom(p) => vec![p],
            Formula::And(fs) => fs
                .iter()
                .map(|f| match f {
                    Formula::Atom(p) => Ok(p),
                    _ => Err(PredicateError::NotConjunction),
                })
                .collect::<Result<_, _>>()?,
            _ => return Err(PredicateError::NotConjunction),
        };
        let atoms = atoms
            .into_iter()
            .map(|p| resolve_atom(problem, model, p))
            .collect::<Result<_, _>>()?;
        Ok(Self { atoms })
    }

    pub fn atoms(&self) -> &[Atom] {
        &self.atoms
    }

    /// `_check_success`: all atoms hold.
    pub fn satisfied(&self, sim: &impl SimState) -> bool {
        self.atoms.iter().all(|a| a.holds(sim))
    }
}

fn resolve_atom(
    problem: &Problem,
    model: &impl ModelNames,
    p: &Predicate,
) -> Result<Atom, PredicateError> {
    let arity = |expected: usize| {
        if p.args.len() == expected {
            Ok(())
        } else {
            Err(PredicateError::Arity {
                line: p.line,
                kind: p.kind,
                expected,
                found: p.args.len(),
            })
        }
    };
    let unsupported = |what: String| PredicateError::Unsupported { line: p.line, what };
    match p.kind {
        PredicateKind::In | PredicateKind::On => {
            arity(2)?;
            let Arg::Object(object) = resolve_arg(problem, model, &p.args[0], p.line)? else {
                return Err(unsupported(format!(
                    "a region as the first argument of {:?}",
                    p.kind
                )));
            };
            match (p.kind, resolve_arg(problem, model, &p.args[1], p.line)?) {
                (PredicateKind::In, Arg::Region(region)) => Ok(Atom::InRegion { object, region }),
                (PredicateKind::On, Arg::Region(region)) => Ok(Atom::OnRegion { object, region }),
                (PredicateKind::On, Arg::Object(below)) => Ok(Atom::OnObject {
                    above: object,
                    below,
                }),
                _ => Err(unsupported(format!("In an object ({})", p.args[1]))),
            }
        }
        PredicateKind::Up => {
            arity(1)?;
            match resolve_arg(problem, model, &p.args[0], p.line)? {
                Arg::Object(object) => Ok(Atom::Up { object }),
                Arg::Region(_) => Err(unsupported("Up of a region".to_string())),
            }
        }
        kind => Err(unsupported(format!(
            "{kind:?} (articulated objects' joints and constant predicates)"
        ))),
    }
}

/// An object's body: robosuite's `root_body`, `{name}_main`.
fn object_body(model: &impl ModelNames, name: &ObjectName) -> Result<BodyId, PredicateError> {
    let body = format!("{name}_main");
    model
        .body(&body)
        .ok_or(PredicateError::MissingBody { body })
}

fn resolve_arg(
    problem: &Problem,
    model: &impl ModelNames,
    name: &ObjectName,
    line: usize,
) -> Result<Arg, PredicateError> {
    if problem.objects.iter().any(|o| &o.name == name) {
        return Ok(Arg::Object(object_body(model, name)?));
    }
    let Some(region) = problem.regions.iter().find(|r| r.key() == name.0) else {
        return Err(PredicateError::UnknownName {
            line,
            name: name.0.clone(),
        });
    };
    let (site, size) = model
        .site(&name.0)
        .ok_or_else(|| PredicateError::MissingSite {
            site: name.0.clone(),
        })?;
    // A region on a movable object is a site of that object's XML; regions
    // on fixtures (the floor) are TargetZones without a parent.
    let parent = if problem.objects.iter().any(|o| o.name == region.target) {
        Some(object_body(model, &region.target)?)
    } else {
        None
    };
    Ok(Arg::Region(RegionSite { site, size, parent }))
}

#[cfg(test)]
mod tests {
    use super::*;

    const I3: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    #[test]
    fn in_box_is_strict_and_lets_the_origin_sit_a_centimetre_below() {
        let site = SitePose {
            pos: [0.0, 0.0, 0.1],
            mat: I3,
        };
        let size = [0.05, 0.05, 0.05];
        assert!(in_box(&site, size, [0.0, 0.0, 0.1]));
        assert!(in_box(&site, size, [0.0, 0.0, 0.045]));
        assert!(!in_box(&site, size, [0.0, 0.0, 0.035]));
        assert!(!in_box(&site, size, [0.05, 0.0, 0.1]));
        assert!(!in_box(&site, size, [0.0, 0.0, 0.16]));
    }

    #[test]
    fn in_box_rotates_the_size_not_the_point() {
        // 90 degrees about x: the box's y and z extents swap.
        let site = SitePose {
            pos: [0.0; 3],
            mat: [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
        };
        let size = [0.01, 0.02, 0.05];
        assert!(in_box(&site, size, [0.0, 0.04, 0.0]));
        assert!(!in_box(&site, size, [0.0, 0.0, 0.04]));
    }

    #[test]
    fn under_takes_five_millimetres_below_the_top_to_ten_centimetres_above() {
        let site = SitePose {
            pos: [0.0, 0.0, 0.02],
            mat: I3,
        };
        let size = [0.1, 0.1, 0.007];
        assert!(under(&site, size, [0.05, -0.05, 0.03]));
        assert!(!under(&site, size, [0.0, 0.0, 0.021]));
        assert!(!under(&site, size, [0.0, 0.0, 0.13]));
        assert!(!under(&site, size, [0.11, 0.0, 0.03]));
    }

    #[test]
    fn on_top_needs_contact_height_order_and_three_centimetres() {
        assert!(on_top([0.0, 0.0, 0.0], [0.02, 0.0, 0.05], true));
        assert!(!on_top([0.0, 0.0, 0.0], [0.02, 0.0, 0.05], false));
        assert!(!on_top([0.0, 0.0, 0.06], [0.02, 0.0, 0.05], true));
        assert!(!on_top([0.0, 0.0, 0.0], [0.03, 0.0, 0.05], true));
        assert!(up([0.0, 0.0, 1.0]) && !up([0.0, 0.0, 0.99]));
    }

    #[test]
    fn contacts_count_only_group_zero_geoms_of_each_root_body() {
        // Bodies: 0 world, 1 object a, 2 its child, 3 object b.
        let body_root = [0, 1, 1, 3];
        // Geoms: a's collision geom on its child, a visual geom of b, b's
        // collision geom.
        let geoms = ContactGeoms::new(&[2, 3, 3], &body_root, &[0, 1, 0]);
        let (a, b) = (BodyId(1), BodyId(3));
        assert!(geoms.touching([[2, 0]], b, a));
        assert!(geoms.touching([[0, 2]], a, b));
        assert!(!geoms.touching([[0, 1]], a, b));
        assert!(!geoms.touching(Vec::<[i32; 2]>::new(), a, b));
    }
}
