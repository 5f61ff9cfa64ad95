//! A joint between two parts from their points alone: type, axis, pivot and limits, as the
//! method's robot demo took them from part bounding boxes, refined by where the parts touch.
//!
//! Everything is in the object frame, z up (gravity), metres. The parts are boxed in one frame
//! per joint, `parent_frame`: z, and the heading of the parent's smallest-area bounding
//! rectangle in the ground plane (rotating calipers over the convex hull of its points), so
//! that furniture-like parts, whose faces are vertical and horizontal, get their faces as box
//! faces whatever the object's heading. The geometric rules, per motion type:
//!
//! - translating (drawers, sliding doors): the box direction along which the child reaches
//!   furthest beyond the parent (a drawer's front is flush with the body's front or sticks out;
//!   its other faces are inside); the joint sits at the child's centre; limits from the child's
//!   depth along the axis, less how far it is already out.
//! - rotating, large (doors, lids): the hinge is an edge of the child's box parallel to a box
//!   axis across the child's thinnest direction; of those edges, the one along which most child
//!   points touch the parent (an open door keeps touching at its hinge only; a closed one, along
//!   its longest edges). Positive rotation moves the child away from the parent's centre;
//!   limits [-opening, pi/2 - opening] from a door's prior of a quarter turn, where `opening`
//!   is the child's observed angle from the nearest box face.
//! - rotating, small against its parent (knobs, wheels, caps): continuous about its axis of
//!   symmetry (of its principal axes, the one across which the other two extents are the most
//!   alike) through its centre.
//! - rotating and translating (screw caps, PartNet-Mobility's "both"): a prismatic joint and a
//!   continuous one about the same axis of symmetry through the child's centre.

use parry3d::na::{Matrix3, SymmetricEigen, Vector3};
use serde::Serialize;

/// Motion classes of the graph network and the segmentation network (`PartRecord::motion`).
pub const ROTATING: u8 = crate::kinematics::Motion::Rotating as u8;
pub const TRANSLATING: u8 = crate::kinematics::Motion::Translating as u8;
pub const BOTH: u8 = crate::kinematics::Motion::RotatingTranslating as u8;

/// A rotating child whose largest extent is under this fraction of its parent's is a knob.
const KNOB_FRACTION: f64 = 0.25;
/// A child is round about its axis of symmetry when the two spreads across that axis differ by
/// less than this fraction.
const MAX_UNLIKE: f64 = 0.15;
/// A rotating child touching its parent over less than this fraction of its extent along every
/// in-plane direction turns on a pin (in its plane), not on a hinge.
const PIN_FRACTION: f64 = 0.3;
/// Children thinner than this fraction of their middle extent are panels (doors, lids): they
/// hinge, never pin (a door seen from one side touches its frame in a spot too).
const PIN_MIN_THICKNESS: f64 = 0.2;
/// Contact distance, as a fraction of the two parts' joint bounding-box diagonal.
const CONTACT_FRACTION: f64 = 0.03;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JointKind {
    Revolute,
    Continuous,
    Prismatic,
    /// PartNet-Mobility's rotating + translating: a prismatic joint, then a continuous one,
    /// about the same axis.
    PrismaticContinuous,
}

impl JointKind {
    pub fn name(self) -> &'static str {
        match self {
            JointKind::Revolute => "revolute",
            JointKind::Continuous => "continuous",
            JointKind::Prismatic => "prismatic",
            JointKind::PrismaticContinuous => "prismatic+continuous",
        }
    }

    pub fn rotates(self) -> bool {
        self != JointKind::Prismatic
    }
}

/// Where a joint's limits come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LimitSource {
    /// The child's extent along the axis (how far a drawer can come out), less its observed
    /// opening.
    ObservedExtent,
    /// A quarter turn (doors, lids), less the observed opening angle.
    QuarterTurnPrior,
    /// Continuous: no limits.
    None,
}

/// One estimated joint, child relative to parent, in the object frame at the observed pose
/// (the URDF's zero is the configuration the cloud shows).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JointEstimate {
    pub kind: JointKind,
    /// Unit axis in the object frame; positive motion opens (moves the child away from the
    /// parent's centre).
    pub axis: [f64; 3],
    /// A point on the axis (m, object frame): the hinge for rotating joints, the child's
    /// centre otherwise.
    pub pivot_m: [f64; 3],
    /// Lower and upper limit (rad or m) of the first joint (`Continuous`: none); for
    /// `PrismaticContinuous`, of the prismatic one.
    pub limits: Option<[f64; 2]>,
    pub limit_source: LimitSource,
    /// How clearly the axis's rule picked it, 0 to 1 (not calibrated; README, "From a scan to a
    /// URDF", measures what it says): the winning slide direction's lead in reach over the
    /// runner-up, the winning hinge edge's lead in touching points, a knob's roundness; 0 for
    /// the vertical taken as a prior.
    pub axis_confidence: f64,
    /// The learned head's probability of the joint's type (continuous or revolute) for a
    /// rotating child; absent where the type is the rules' (or the only one the motion allows).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kind_confidence: Option<f64>,
    /// Child points within the contact distance of the parent (or, when none is, of the
    /// nearest child point's distance plus it), and that distance (m).
    pub contact_points: usize,
    pub contact_m: f64,
}

/// The joint that moves `child` relative to `parent`, given the child's motion class (1
/// rotating, 2 translating, 3 both), by the rules above. `None` for a static child or a part
/// without points.
pub fn estimate_joint(parent: &[[f32; 3]], child: &[[f32; 3]], motion: u8) -> Option<JointEstimate> {
    if !(ROTATING..=BOTH).contains(&motion) {
        return None;
    }
    Some(EdgeGeometry::new(parent, child)?.rule_estimate(motion))
}

/// What every estimate of one joint starts from: the two parts' points, the parent's frame,
/// both boxes in it, and where the child touches the parent.
pub(super) struct EdgeGeometry {
    pub parent: Vec<Vector3<f64>>,
    pub child: Vec<Vector3<f64>>,
    pub frame: Frame,
    pub pbox: BoxInFrame,
    pub cbox: BoxInFrame,
    /// Per child point: within the contact distance of the parent (or, apart, among the
    /// nearest to it).
    pub touching: Vec<bool>,
    pub contact_points: usize,
    pub contact_m: f64,
    /// Box centres in the object frame.
    pub child_centre: Vector3<f64>,
    pub parent_centre: Vector3<f64>,
}

impl EdgeGeometry {
    /// `None` when either part has no points.
    pub fn new(parent: &[[f32; 3]], child: &[[f32; 3]]) -> Option<Self> {
        if parent.is_empty() || child.is_empty() {
            return None;
        }
        let parent: Vec<Vector3<f64>> = parent.iter().map(to_v).collect();
        let child: Vec<Vector3<f64>> = child.iter().map(to_v).collect();
        let frame = parent_frame(&parent);
        let pbox = BoxInFrame::of(&parent, &frame);
        let cbox = BoxInFrame::of(&child, &frame);
        let diag = {
            let lo = pbox.lo.inf(&cbox.lo);
            let hi = pbox.hi.sup(&cbox.hi);
            (hi - lo).norm().max(1e-9)
        };
        let contact_m = CONTACT_FRACTION * diag;
        let mut touching = touching_points(&parent, &child, contact_m);
        let mut contact_points = touching.iter().filter(|&&t| t).count();
        if contact_points == 0 {
            // Apart (a gap at the joint, or a part seen from one side only): the child's points
            // nearest the parent stand in for the contact.
            let gap: Vec<f64> = child
                .iter()
                .map(|q| {
                    parent
                        .iter()
                        .map(|p| (p - q).norm_squared())
                        .fold(f64::INFINITY, f64::min)
                        .sqrt()
                })
                .collect();
            let nearest = gap.iter().copied().fold(f64::INFINITY, f64::min);
            touching = gap.iter().map(|&g| g <= nearest + contact_m).collect();
            contact_points = touching.iter().filter(|&&t| t).count();
        }
        let child_centre = frame_point(&frame, &cbox.centre());
        let parent_centre = frame_point(&frame, &pbox.centre());
        Some(Self {
            parent,
            child,
            frame,
            pbox,
            cbox,
            touching,
            contact_points,
            contact_m,
            child_centre,
            parent_centre,
        })
    }

    /// A rotating child under a quarter of its parent's size turns without limits (knobs,
    /// wheels); a larger one is a revolute joint.
    fn kind(&self, motion: u8) -> JointKind {
        match motion {
            TRANSLATING => JointKind::Prismatic,
            BOTH => JointKind::PrismaticContinuous,
            _ if (self.cbox.hi - self.cbox.lo).max() < KNOB_FRACTION * (self.pbox.hi - self.pbox.lo).max() => {
                JointKind::Continuous
            }
            _ => JointKind::Revolute,
        }
    }

    /// The rules of this module's header.
    pub fn rule_estimate(&self, motion: u8) -> JointEstimate {
        let Self {
            child,
            frame,
            pbox,
            cbox,
            touching,
            child_centre,
            parent_centre,
            ..
        } = self;
        let (frame, pbox, cbox, child_centre, parent_centre) = (*frame, pbox, cbox, *child_centre, *parent_centre);
        let touching = touching.as_slice();
        // Screw caps, swivelling seats, knobs, wheels: the axis of symmetry when the child has a
        // clear one (its confidence the child's roundness), else the vertical (gravity) as a prior,
        // about which seats, caps and casters turn; signed outward.
        let round_axis = || {
            let (sym, unlike) = symmetry(child);
            if unlike < MAX_UNLIKE {
                (
                    outward(snap(sym, &frame), &child_centre, &parent_centre),
                    1.0 - unlike / MAX_UNLIKE,
                )
            } else {
                (outward(Vector3::z(), &child_centre, &parent_centre), 0.0)
            }
        };
        let kind = self.kind(motion);
        let (axis, pivot, limits, limit_source, axis_confidence) = match kind {
            JointKind::Prismatic => {
                let small = (cbox.hi - cbox.lo).max() < KNOB_FRACTION * (pbox.hi - pbox.lo).max();
                let (axis, protrude, confidence) = slide_direction(&frame, pbox, cbox, !small);
                let k = frame.iter().position(|f| f.dot(&axis).abs() > 0.999).unwrap_or(0);
                let depth = cbox.hi[k] - cbox.lo[k];
                let out = protrude.max(0.0).min(depth);
                (
                    axis,
                    child_centre,
                    Some([-out, (0.9 * depth - out).max(0.0)]),
                    LimitSource::ObservedExtent,
                    confidence,
                )
            }
            JointKind::PrismaticContinuous => {
                let (axis, confidence) = round_axis();
                let k = principal_extent(child, &axis);
                (
                    axis,
                    child_centre,
                    Some([0.0, 0.5 * k]),
                    LimitSource::ObservedExtent,
                    confidence,
                )
            }
            JointKind::Continuous => {
                let (axis, confidence) = round_axis();
                (axis, child_centre, None, LimitSource::None, confidence)
            }
            JointKind::Revolute => {
                let (axis, pivot, opening, confidence) = hinge(&frame, cbox, child, touching, &parent_centre);
                (
                    axis,
                    pivot,
                    Some([-opening, std::f64::consts::FRAC_PI_2 - opening]),
                    LimitSource::QuarterTurnPrior,
                    confidence,
                )
            }
        };
        self.estimate(kind, axis, pivot, limits, limit_source, axis_confidence)
    }

    /// An estimate with this edge's contact.
    fn estimate(
        &self,
        kind: JointKind,
        axis: Vector3<f64>,
        pivot: Vector3<f64>,
        limits: Option<[f64; 2]>,
        limit_source: LimitSource,
        axis_confidence: f64,
    ) -> JointEstimate {
        JointEstimate {
            kind,
            axis: [axis.x, axis.y, axis.z],
            pivot_m: [pivot.x, pivot.y, pivot.z],
            limits,
            limit_source,
            axis_confidence,
            kind_confidence: None,
            contact_points: self.contact_points,
            contact_m: self.contact_m,
        }
    }

    /// The joint of type `kind` (the motion's; for a rotating child the rules' size test or the
    /// learned head's call) about `axis` (unit, either sign) through `pivot` (object frame):
    /// signed so that positive motion opens (a rotation moves the child's centre away from the
    /// parent's, a slide goes the way the child reaches furthest beyond the parent), limits as
    /// the rules take them for that axis.
    pub fn joint_of(&self, kind: JointKind, axis: Vector3<f64>, pivot: Vector3<f64>, confidence: f64) -> JointEstimate {
        let axis = axis.normalize();
        let (lo, hi) = range_along(&self.child, &axis);
        let (plo, phi) = range_along(&self.parent, &axis);
        let (axis, pivot, limits, limit_source) = match kind {
            JointKind::Prismatic => {
                let (out_plus, out_minus) = (hi - phi, plo - lo);
                let axis = if out_minus > out_plus { -axis } else { axis };
                let depth = hi - lo;
                let out = out_plus.max(out_minus).max(0.0).min(depth);
                (
                    axis,
                    self.child_centre,
                    Some([-out, (0.9 * depth - out).max(0.0)]),
                    LimitSource::ObservedExtent,
                )
            }
            JointKind::PrismaticContinuous => (
                outward(axis, &self.child_centre, &self.parent_centre),
                pivot,
                Some([0.0, 0.5 * (hi - lo)]),
                LimitSource::ObservedExtent,
            ),
            JointKind::Continuous | JointKind::Revolute => {
                let turned = rotate_about(&self.child_centre, &pivot, &axis, 0.3);
                let axis = if (turned - self.parent_centre).norm() < (self.child_centre - self.parent_centre).norm() {
                    -axis
                } else {
                    axis
                };
                if kind == JointKind::Continuous {
                    (axis, pivot, None, LimitSource::None)
                } else {
                    // The child's thin direction's angle from the nearest of the two directions
                    // across the axis that the parent's frame gives (0: a closed door).
                    let thin = principal_axes(&self.child).2;
                    let e1 = self
                        .frame
                        .iter()
                        .map(|f| f - axis * f.dot(&axis))
                        .max_by(|a, b| a.norm().total_cmp(&b.norm()))
                        .expect("three frame axes")
                        .normalize();
                    let e2 = axis.cross(&e1);
                    let opening = [e1, e2]
                        .iter()
                        .map(|e| e.dot(&thin).abs().min(1.0).acos())
                        .fold(f64::INFINITY, f64::min)
                        .min(std::f64::consts::FRAC_PI_2);
                    (
                        axis,
                        pivot,
                        Some([-opening, std::f64::consts::FRAC_PI_2 - opening]),
                        LimitSource::QuarterTurnPrior,
                    )
                }
            }
        };
        self.estimate(kind, axis, pivot, limits, limit_source, confidence)
    }
}

/// The points' lowest and highest coordinate along `axis`.
pub(super) fn range_along(points: &[Vector3<f64>], axis: &Vector3<f64>) -> (f64, f64) {
    points
        .iter()
        .map(|p| p.dot(axis))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), s| (lo.min(s), hi.max(s)))
}

/// The angle between two axes in degrees, whatever their signs (0 to 90).
pub fn axis_angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    let (a, b) = (Vector3::from(a), Vector3::from(b));
    let c = (a.dot(&b).abs() / (a.norm() * b.norm()).max(1e-12)).min(1.0);
    c.acos().to_degrees()
}

/// How far the predicted axis line passes from the true one where it matters: the distance
/// from the true line (`truth_point` + t `truth_axis`) to the point of the predicted line
/// nearest `near` (the child part's centroid), in metres.
pub fn pivot_distance_m(
    pred_point: [f64; 3],
    pred_axis: [f64; 3],
    truth_point: [f64; 3],
    truth_axis: [f64; 3],
    near: [f64; 3],
) -> f64 {
    let (p, a) = (Vector3::from(pred_point), Vector3::from(pred_axis).normalize());
    let foot = p + a * (Vector3::from(near) - p).dot(&a);
    let (q, b) = (Vector3::from(truth_point), Vector3::from(truth_axis).normalize());
    let d = foot - q;
    (d - b * d.dot(&b)).norm()
}

pub(super) fn to_v(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// Columns: the ground-plane heading u, v = z x u, and z.
pub(super) type Frame = [Vector3<f64>; 3];

pub(super) fn frame_point(frame: &Frame, c: &Vector3<f64>) -> Vector3<f64> {
    frame[0] * c.x + frame[1] * c.y + frame[2] * c.z
}

/// z up, and the heading of the smallest-area rectangle around the points' ground-plane
/// convex hull.
fn parent_frame(points: &[Vector3<f64>]) -> Frame {
    let xy: Vec<[f64; 2]> = points.iter().map(|p| [p.x, p.y]).collect();
    let hull = convex_hull_2d(&xy);
    let mut best = (f64::INFINITY, 0.0f64);
    for i in 0..hull.len() {
        let (a, b) = (hull[i], hull[(i + 1) % hull.len()]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = (dx * dx + dy * dy).sqrt();
        if len < 1e-12 {
            continue;
        }
        let (ux, uy) = (dx / len, dy / len);
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in &hull {
            let s = [p[0] * ux + p[1] * uy, -p[0] * uy + p[1] * ux];
            for k in 0..2 {
                lo[k] = lo[k].min(s[k]);
                hi[k] = hi[k].max(s[k]);
            }
        }
        let area = (hi[0] - lo[0]) * (hi[1] - lo[1]);
        // Headings are equivalent modulo a quarter turn: keep the one nearest +x so that an
        // axis-aligned part keeps x and y (ties within rounding go to the smaller angle).
        let angle = uy.atan2(ux).rem_euclid(std::f64::consts::FRAC_PI_2);
        let angle = if angle > std::f64::consts::FRAC_PI_4 {
            angle - std::f64::consts::FRAC_PI_2
        } else {
            angle
        };
        if area < best.0 * (1.0 - 1e-9) || ((area - best.0).abs() <= 1e-9 * best.0 && angle.abs() < best.1.abs()) {
            best = (area, angle);
        }
    }
    let (s, c) = best.1.sin_cos();
    [Vector3::new(c, s, 0.0), Vector3::new(-s, c, 0.0), Vector3::z()]
}

/// Andrew's monotone chain; counter-clockwise, no repeated end point.
fn convex_hull_2d(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut p: Vec<[f64; 2]> = points.to_vec();
    p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for &q in iter {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0 {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop();
    }
    hull
}

/// An axis-aligned box in a frame's coordinates.
pub(super) struct BoxInFrame {
    pub lo: Vector3<f64>,
    pub hi: Vector3<f64>,
}

impl BoxInFrame {
    fn of(points: &[Vector3<f64>], frame: &Frame) -> Self {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for p in points {
            let s = Vector3::new(p.dot(&frame[0]), p.dot(&frame[1]), p.dot(&frame[2]));
            lo = lo.inf(&s);
            hi = hi.sup(&s);
        }
        Self { lo, hi }
    }

    pub fn centre(&self) -> Vector3<f64> {
        (self.lo + self.hi) * 0.5
    }
}

/// Per child point: is a parent point within `radius` (a uniform grid of cell `radius`).
fn touching_points(parent: &[Vector3<f64>], child: &[Vector3<f64>], radius: f64) -> Vec<bool> {
    let cell = |p: &Vector3<f64>| {
        [
            (p.x / radius).floor() as i64,
            (p.y / radius).floor() as i64,
            (p.z / radius).floor() as i64,
        ]
    };
    let mut grid: rustc_hash::FxHashMap<[i64; 3], Vec<u32>> = Default::default();
    for (i, p) in parent.iter().enumerate() {
        grid.entry(cell(p)).or_default().push(i as u32);
    }
    let r2 = radius * radius;
    child
        .iter()
        .map(|q| {
            let c = cell(q);
            (-1..=1).any(|dx| {
                (-1..=1).any(|dy| {
                    (-1..=1).any(|dz| {
                        grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz])
                            .is_some_and(|ids| ids.iter().any(|&i| (parent[i as usize] - q).norm_squared() <= r2))
                    })
                })
            })
        })
        .collect()
}

/// Of the six box directions, the one along which the child reaches furthest beyond the parent
/// (with `prefer_horizontal`, for children as large as drawers, vertical ones pay 2 % of the
/// parent's height: drawers slide horizontally far more often; small ones, buttons, are pressed
/// every way);
/// with how far it reaches beyond (m, negative when inside).
fn slide_direction(
    frame: &Frame,
    pbox: &BoxInFrame,
    cbox: &BoxInFrame,
    prefer_horizontal: bool,
) -> (Vector3<f64>, f64, f64) {
    let mut best = (f64::NEG_INFINITY, Vector3::x(), 0.0);
    let mut second = f64::NEG_INFINITY;
    for (k, axis) in frame.iter().enumerate() {
        for sign in [1.0, -1.0] {
            let reach = if sign > 0.0 {
                cbox.hi[k] - pbox.hi[k]
            } else {
                pbox.lo[k] - cbox.lo[k]
            };
            let penalty = if k == 2 && prefer_horizontal {
                0.02 * (pbox.hi[2] - pbox.lo[2])
            } else {
                0.0
            };
            if reach - penalty > best.0 {
                second = best.0;
                best = (reach - penalty, axis * sign, reach);
            } else {
                second = second.max(reach - penalty);
            }
        }
    }
    // The lead over the runner-up against 5 % of the parent's size.
    let lead = (best.0 - second).max(0.0);
    let size = (pbox.hi - pbox.lo).max().max(1e-9);
    (best.1, best.2, lead / (lead + 0.05 * size))
}

/// The hinge of a large rotating child: axis, a point on it, and the child's observed opening
/// angle (0 to pi/2).
fn hinge(
    frame: &Frame,
    cbox: &BoxInFrame,
    child: &[Vector3<f64>],
    touching: &[bool],
    parent_centre: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>, f64, f64) {
    let thin = principal_axes(child).2;
    let local: Vec<Vector3<f64>> = child
        .iter()
        .map(|p| Vector3::new(p.dot(&frame[0]), p.dot(&frame[1]), p.dot(&frame[2])))
        .collect();
    let touch_count = touching.iter().filter(|&&t| t).count();
    // Candidates: box axes across the thin direction; each of their 4 parallel box edges.
    let mut best: Option<(f64, usize, [f64; 2])> = None;
    let mut second = 0.0f64;
    for (k, axis) in frame.iter().enumerate() {
        if axis.dot(&thin).abs() > 0.6 {
            continue;
        }
        let (i, j) = ((k + 1) % 3, (k + 2) % 3);
        let (ei, ej) = (cbox.hi[i] - cbox.lo[i], cbox.hi[j] - cbox.lo[j]);
        let band = 0.15 * ei.max(ej).max(1e-9);
        let length = cbox.hi[k] - cbox.lo[k];
        for (a, b) in [
            (cbox.lo[i], cbox.lo[j]),
            (cbox.lo[i], cbox.hi[j]),
            (cbox.hi[i], cbox.lo[j]),
            (cbox.hi[i], cbox.hi[j]),
        ] {
            // Points near this edge (within a band of the larger cross extent), touching ones
            // counting for the score; without any contact, the edge's length decides.
            let score: f64 = local
                .iter()
                .zip(touching)
                .filter(|(p, &t)| (t || touch_count == 0) && ((p[i] - a).powi(2) + (p[j] - b).powi(2)).sqrt() < band)
                .count() as f64
                + 1e-6 * length;
            if best.is_none_or(|(s, _, _)| score > s) {
                second = best.map_or(0.0, |(s, _, _)| s);
                best = Some((score, k, [a, b]));
            } else {
                second = second.max(score);
            }
        }
    }
    let (k, [a, b]) = match best {
        Some((_, k, ab)) => (k, ab),
        // The thin direction is along no box axis' complement (cannot happen for 3 axes and a
        // unit vector): hinge about z through the box's low corner.
        None => (2, [cbox.lo[0], cbox.lo[1]]),
    };
    let (i, j) = ((k + 1) % 3, (k + 2) % 3);
    // A pin, not a hinge: when the child is no thin panel (a door is) and touches its parent
    // only in a spot (under a third of its length along every hinge candidate, as a lamp's arm
    // at its joint), it turns in its own plane, about its thin direction through the spot.
    let (_, middle, _) = principal_axes(child);
    let panel = principal_extent(child, &thin) < PIN_MIN_THICKNESS * principal_extent(child, &middle);
    if touch_count > 0 && !panel {
        let touched: Vec<&Vector3<f64>> = local.iter().zip(touching).filter(|(_, &t)| t).map(|(p, _)| p).collect();
        // Each in-plane direction's contact span over a third of the child's extent along it.
        let ratio = (0..3)
            .filter(|&c| frame[c].dot(&thin).abs() <= 0.6)
            .map(|c| {
                let (lo, hi) = touched.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                    (lo.min(p[c]), hi.max(p[c]))
                });
                (hi - lo) / (PIN_FRACTION * (cbox.hi[c] - cbox.lo[c])).max(1e-12)
            })
            .fold(0.0f64, f64::max);
        let spot = ratio < 1.0;
        if spot {
            let local_spot = touched.iter().fold(Vector3::zeros(), |s, p| s + **p) / touched.len() as f64;
            let pivot = frame_point(frame, &local_spot);
            let mut axis = snap(thin, frame);
            let centre = frame_point(frame, &cbox.centre());
            if (rotate_about(&centre, &pivot, &axis, 0.3) - parent_centre).norm() < (centre - parent_centre).norm() {
                axis = -axis;
            }
            return (axis, pivot, 0.0, 1.0 - ratio);
        }
    }
    let mut local_pivot = Vector3::zeros();
    local_pivot[i] = a;
    local_pivot[j] = b;
    local_pivot[k] = 0.5 * (cbox.lo[k] + cbox.hi[k]);
    let pivot = frame_point(frame, &local_pivot);
    let mut axis = frame[k];
    // Positive rotation moves the child's centre away from the parent's.
    let centre = frame_point(frame, &cbox.centre());
    let turned = rotate_about(&centre, &pivot, &axis, 0.3);
    if (turned - parent_centre).norm() < (centre - parent_centre).norm() {
        axis = -axis;
    }
    // Opening: the angle of the child's thin direction from the nearest box axis across the
    // hinge, folded into [0, pi/2].
    let across = [frame[i], frame[j]];
    let opening = across
        .iter()
        .map(|f| f.dot(&thin).abs().min(1.0).acos())
        .fold(f64::INFINITY, f64::min)
        .min(std::f64::consts::FRAC_PI_2);
    let confidence = match best {
        Some((s, _, _)) if s >= 1.0 => ((s - second) / s).clamp(0.0, 1.0),
        _ => 0.0,
    };
    (axis, pivot, opening, confidence)
}

pub(super) fn rotate_about(p: &Vector3<f64>, pivot: &Vector3<f64>, axis: &Vector3<f64>, angle: f64) -> Vector3<f64> {
    let r = parry3d::na::Rotation3::from_axis_angle(&parry3d::na::Unit::new_normalize(*axis), angle);
    pivot + r * (p - pivot)
}

/// The points' centroid, principal axes by decreasing spread, and the spreads (standard
/// deviations, m) along them.
pub(super) struct PrincipalFrame {
    pub centre: Vector3<f64>,
    pub axes: [Vector3<f64>; 3],
    pub spread: [f64; 3],
}

pub(super) fn principal_frame(points: &[Vector3<f64>]) -> PrincipalFrame {
    let n = points.len().max(1) as f64;
    let centre = points.iter().fold(Vector3::zeros(), |s, p| s + p) / n;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p - centre;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov / n);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    PrincipalFrame {
        centre,
        axes: order.map(|k| eig.eigenvectors.column(k).into_owned()),
        spread: order.map(|k| eig.eigenvalues[k].max(0.0).sqrt()),
    }
}

/// Principal axes of the points, by decreasing spread.
pub(super) fn principal_axes(points: &[Vector3<f64>]) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let [a, b, c] = principal_frame(points).axes;
    (a, b, c)
}

/// Of the principal axes, the one across which the other two spreads are the most alike (a
/// disc's or a cylinder's axis), and how unlike those two are (0: a perfect disc or cylinder).
fn symmetry(points: &[Vector3<f64>]) -> (Vector3<f64>, f64) {
    let (a, b, c) = principal_axes(points);
    let axes = [a, b, c];
    let spread: Vec<f64> = axes.iter().map(|ax| principal_extent(points, ax)).collect();
    let mut best = (f64::INFINITY, 2usize);
    for k in 0..3 {
        let (i, j) = ((k + 1) % 3, (k + 2) % 3);
        let unlike = (spread[i] - spread[j]).abs() / spread[i].max(spread[j]).max(1e-12);
        if unlike < best.0 {
            best = (unlike, k);
        }
    }
    (axes[best.1], best.0)
}

/// The points' extent along `axis` (m).
fn principal_extent(points: &[Vector3<f64>], axis: &Vector3<f64>) -> f64 {
    let (lo, hi) = points
        .iter()
        .map(|p| p.dot(axis))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), s| (lo.min(s), hi.max(s)));
    (hi - lo).max(0.0)
}

/// `axis` replaced by the box axis within 20 degrees of it, if any.
fn snap(axis: Vector3<f64>, frame: &Frame) -> Vector3<f64> {
    for f in frame {
        let c = f.dot(&axis);
        if c.abs() > 20f64.to_radians().cos() {
            return f * c.signum();
        }
    }
    axis.normalize()
}

/// `axis` signed to point from the parent's centre towards the child's.
fn outward(axis: Vector3<f64>, child_centre: &Vector3<f64>, parent_centre: &Vector3<f64>) -> Vector3<f64> {
    if axis.dot(&(child_centre - parent_centre)) < 0.0 {
        -axis
    } else {
        axis
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    /// Points on the surface of an axis-aligned box, `n` per unit of area (deterministic grid).
    pub(in crate::infer) fn box_surface(lo: [f64; 3], hi: [f64; 3], step: f64) -> Vec<[f32; 3]> {
        let mut out = Vec::new();
        for k in 0..3 {
            let (i, j) = ((k + 1) % 3, (k + 2) % 3);
            for face in [lo[k], hi[k]] {
                let mut a = lo[i];
                while a <= hi[i] + 1e-9 {
                    let mut b = lo[j];
                    while b <= hi[j] + 1e-9 {
                        let mut p = [0.0; 3];
                        p[k] = face;
                        p[i] = a;
                        p[j] = b;
                        out.push([p[0] as f32, p[1] as f32, p[2] as f32]);
                        b += step;
                    }
                    a += step;
                }
            }
        }
        out
    }

    fn turned(points: &[[f32; 3]], pivot: [f64; 3], axis: [f64; 3], angle: f64) -> Vec<[f32; 3]> {
        points
            .iter()
            .map(|p| {
                let q = rotate_about(&to_v(p), &Vector3::from(pivot), &Vector3::from(axis), angle);
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect()
    }

    /// A cabinet body 0.5 x 0.6 x 0.8 m, its front at x = 0.25 (facing +x).
    fn body() -> Vec<[f32; 3]> {
        box_surface([-0.25, -0.3, 0.0], [0.25, 0.3, 0.8], 0.02)
    }

    #[test]
    fn an_open_door_hinges_on_its_touching_edge() {
        // A door 2 cm thick over the front, hinged at y = -0.3 about z, opened 40 degrees.
        let door = box_surface([0.25, -0.3, 0.0], [0.27, 0.3, 0.8], 0.02);
        let pivot = [0.25, -0.3, 0.4];
        let door = turned(&door, pivot, [0.0, 0.0, 1.0], -40f64.to_radians());
        let j = estimate_joint(&body(), &door, ROTATING).unwrap();
        assert_eq!(j.kind, JointKind::Revolute);
        assert!(axis_angle_deg(j.axis, [0.0, 0.0, 1.0]) < 1.0, "{j:?}");
        let d = pivot_distance_m(j.pivot_m, j.axis, pivot, [0.0, 0.0, 1.0], [0.3, 0.0, 0.4]);
        assert!(d < 0.03, "pivot {d} m off: {j:?}");
        // Opening outward is positive: about -z the door at y = -0.3 swings out (towards +x).
        assert!(j.axis[2] < 0.0, "{j:?}");
        let [lo, hi] = j.limits.unwrap();
        assert!(
            (lo + 40f64.to_radians()).abs() < 0.1 && (hi - 50f64.to_radians()).abs() < 0.1,
            "{j:?}"
        );
    }

    #[test]
    fn a_drawer_slides_out_of_the_front() {
        // A drawer 0.45 deep, 4 cm out of the body's front.
        let drawer = box_surface([-0.16, -0.25, 0.5], [0.29, 0.25, 0.7], 0.02);
        let j = estimate_joint(&body(), &drawer, TRANSLATING).unwrap();
        assert_eq!(j.kind, JointKind::Prismatic);
        assert!(
            axis_angle_deg(j.axis, [1.0, 0.0, 0.0]) < 0.5 && j.axis[0] > 0.0,
            "{j:?}"
        );
        let [lo, hi] = j.limits.unwrap();
        assert!((lo + 0.04).abs() < 0.005 && hi > 0.3, "{j:?}");
        // 4 cm out against the runner-up's -5 cm, over 5 % of the body's 0.8 m: 0.09 / 0.13.
        assert!((j.axis_confidence - 0.09 / 0.13).abs() < 0.02, "{j:?}");
    }

    #[test]
    fn the_frame_follows_the_object_heading() {
        // The same drawer and body turned 30 degrees about z: the axis turns with them.
        let angle = 30f64.to_radians();
        let drawer = box_surface([-0.16, -0.25, 0.5], [0.29, 0.25, 0.7], 0.02);
        let (b, d) = (
            turned(&body(), [0.0; 3], [0.0, 0.0, 1.0], angle),
            turned(&drawer, [0.0; 3], [0.0, 0.0, 1.0], angle),
        );
        let j = estimate_joint(&b, &d, TRANSLATING).unwrap();
        assert!(axis_angle_deg(j.axis, [angle.cos(), angle.sin(), 0.0]) < 1.0, "{j:?}");
    }

    #[test]
    fn a_knob_turns_about_its_axis_of_symmetry() {
        // A disc knob of radius 3 cm, 1 cm thick, on the front at (0.25, 0, 0.6).
        let mut knob = Vec::new();
        for r in 0..=6 {
            for a in 0..24 {
                let (s, c) = (a as f64 * std::f64::consts::TAU / 24.0).sin_cos();
                for x in [0.25, 0.26] {
                    let rr = 0.005 * r as f64;
                    knob.push([x as f32, (rr * c) as f32, (0.6 + rr * s) as f32]);
                }
            }
        }
        let j = estimate_joint(&body(), &knob, ROTATING).unwrap();
        assert_eq!(j.kind, JointKind::Continuous);
        assert!(axis_angle_deg(j.axis, [1.0, 0.0, 0.0]) < 1.0, "{j:?}");
        assert!(j.limits.is_none());
    }

    #[test]
    fn errors_are_sign_free_and_measured_where_the_part_is() {
        assert!(axis_angle_deg([0.0, 0.0, 1.0], [0.0, 0.0, -2.0]) < 1e-6);
        assert!((axis_angle_deg([1.0, 0.0, 0.0], [1.0, 1.0, 0.0]) - 45.0).abs() < 1e-9);
        // Parallel lines 5 cm apart.
        let d = pivot_distance_m(
            [0.05, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.0, 0.0, 3.0],
            [0.0, 0.0, -1.0],
            [0.0, 0.0, 0.5],
        );
        assert!((d - 0.05).abs() < 1e-12);
        // Crossing lines: measured at the part, 1 m up the predicted line, not where they cross.
        let d = pivot_distance_m([0.0; 3], [1.0, 0.0, 1.0], [0.0; 3], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]);
        assert!((d - 0.5).abs() < 1e-9, "{d}");
    }
}
