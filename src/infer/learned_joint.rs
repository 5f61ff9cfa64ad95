//! The learned joint head's side of a joint: candidate axes and pivots of one tree edge, each
//! with a feature vector that the head (`learn::joint_head`) scores; the best-scored candidate
//! becomes the joint (`EdgeGeometry::joint_of`: sign and limits as the rules take them; for a
//! rotating child the head's continuous-or-revolute call, for the others the motion's type).
//!
//! Candidates, from the two parts' points (object frame, z up, m):
//! - axes: the parent frame's three directions (its heading, across it, z), and each of the
//!   child's principal axes that is not within 20 degrees of one of them;
//! - pivots, for a rotating child: on each axis, the child's centre (a knob, a wheel), the
//!   centroid of where it touches the parent (a lamp's arm on its pin), and the four edges of
//!   the child's box along the axis (a door's hinge, a lid's); a sliding or screwing child keeps
//!   its centre;
//! - the rules' own estimate (`EdgeGeometry::rule_estimate`), flagged, when no candidate above is
//!   it, so that the head can always agree with the rules.
//!
//! Features are free of the object's heading (the frame turns with the parent) and of its scale
//! (lengths over the child's or the parent's box diagonal); `FEATURES` lists them in order.
//! Training picks, per true joint, the candidate nearest to it (`cost`): axis angle over 5
//! degrees plus, for rotating joints, the pivot line's distance at the child over a tenth of the
//! child's size.

use parry3d::na::Vector3;

use super::joint::{
    axis_angle_deg, pivot_distance_m, principal_axes, range_along, rotate_about, EdgeGeometry, JointEstimate,
    JointKind, BOTH, ROTATING, TRANSLATING,
};

/// The names of the features, in order (edge, then axis, then pivot features).
pub const FEATURE_NAMES: [&str; FEATURES] = [
    // The edge (the same for every candidate).
    "motion_rotating",
    "motion_translating",
    "motion_both",
    "log_child_over_parent_size",
    "contact_fraction",
    "child_middle_over_long",
    "child_thin_over_long",
    "child_offset_heading",
    "child_offset_across",
    "child_offset_up",
    "child_over_parent_heading",
    "child_over_parent_across",
    "child_over_parent_up",
    // The axis.
    "axis_up",
    "axis_is_frame",
    "axis_along_child_long",
    "axis_along_child_middle",
    "axis_along_child_thin",
    "child_extent_along",
    "child_extent_across_max",
    "child_extent_across_min",
    "child_unround_across",
    "reach_beyond_parent_max",
    "reach_beyond_parent_min",
    "parent_extent_along",
    "contact_spread_along",
    "child_offset_along",
    // The pivot.
    "pivot_centre",
    "pivot_contact",
    "pivot_box_edge",
    "pivot_rule",
    "is_rule_estimate",
    "contact_near_line",
    "child_near_line",
    "line_to_contact",
    "line_to_child_centre",
    "line_to_parent_centre",
    "swing_inside_min",
    "swing_inside_max",
];
pub const FEATURES: usize = 39;

/// Where a candidate's pivot comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PivotKind {
    Centre,
    Contact,
    BoxEdge,
    Rule,
}

#[derive(Debug, Clone)]
pub struct Candidate {
    /// Unit axis, either sign (the joint signs it).
    pub axis: Vector3<f64>,
    pub pivot_m: Vector3<f64>,
    pub pivot: PivotKind,
    pub features: [f32; FEATURES],
    /// The frame the head's pivot offset is read in, both across the axis: towards the child's
    /// centre, and towards the parent's side of it (heading- and sign-free, as the features).
    pub offset_frame: [Vector3<f64>; 2],
}

/// One tree edge's candidates.
pub struct Candidates {
    geometry: EdgeGeometry,
    pub motion: u8,
    pub list: Vec<Candidate>,
    /// The rules' estimate and the candidate that is it.
    pub rule: JointEstimate,
    pub rule_index: usize,
}

impl Candidates {
    /// `None` for a static child or a part without points.
    pub fn new(parent: &[[f32; 3]], child: &[[f32; 3]], motion: u8) -> Option<Self> {
        if !(ROTATING..=BOTH).contains(&motion) {
            return None;
        }
        let g = EdgeGeometry::new(parent, child)?;
        let rule = g.rule_estimate(motion);
        let mut list = Vec::new();
        let edge = EdgeFeatures::of(&g, motion);
        for (axis, across, is_frame) in axes(&g, &edge) {
            let along = AxisFeatures::of(&g, &edge, axis, across, is_frame);
            for (pivot, kind) in pivots(&edge, &along, motion) {
                list.push(candidate(&g, &edge, &along, axis, pivot, kind, &rule));
            }
        }
        let rule_index = match list.iter().position(|c| c.features[FEATURE_RULE_MATCH] > 0.5) {
            Some(i) => i,
            None => {
                let axis = Vector3::from(rule.axis).normalize();
                let across = across_of(&axis);
                let along = AxisFeatures::of(&g, &edge, axis, across, false);
                let pivot = Vector3::from(rule.pivot_m);
                list.push(candidate(&g, &edge, &along, axis, pivot, PivotKind::Rule, &rule));
                list.len() - 1
            }
        };
        Some(Self {
            geometry: g,
            motion,
            list,
            rule,
            rule_index,
        })
    }

    /// Every candidate's features, one row each.
    pub fn feature_rows(&self) -> Vec<f32> {
        self.list.iter().flat_map(|c| c.features).collect()
    }

    /// The joint of candidate `k`, with `confidence` (the head's probability of it); for a
    /// rotating child, `continuous` (the head's probability that the joint is continuous)
    /// makes the type, else the rules' size test does, and `offset` (the head's pivot offset,
    /// in the candidate's `offset_frame`, over the child's size) moves the pivot.
    pub fn joint(&self, k: usize, confidence: f64, continuous: Option<f64>, offset: Option<[f64; 2]>) -> JointEstimate {
        let continuous = continuous.filter(|_| self.motion == ROTATING);
        let kind = match continuous {
            Some(p) if p > 0.5 => JointKind::Continuous,
            Some(_) => JointKind::Revolute,
            None => self.rule.kind,
        };
        if let Some(offset) = offset.filter(|_| self.motion == ROTATING) {
            let c = &self.list[k];
            let axis = if k == self.rule_index {
                Vector3::from(self.rule.axis)
            } else {
                c.axis
            };
            let pivot =
                self.pivot_of(k) + (c.offset_frame[0] * offset[0] + c.offset_frame[1] * offset[1]) * self.size();
            let mut joint = self.geometry.joint_of(kind, axis, pivot, confidence);
            joint.kind_confidence = continuous.map(|p| p.max(1.0 - p));
            return joint;
        }
        let mut joint = if k == self.rule_index && kind == self.rule.kind {
            JointEstimate {
                axis_confidence: confidence,
                ..self.rule.clone()
            }
        } else if k == self.rule_index {
            let rule = &self.rule;
            self.geometry
                .joint_of(kind, rule.axis.into(), rule.pivot_m.into(), confidence)
        } else {
            let c = &self.list[k];
            self.geometry.joint_of(kind, c.axis, c.pivot_m, confidence)
        };
        joint.kind_confidence = continuous.map(|p| p.max(1.0 - p));
        joint
    }

    /// The child's size the costs and the pivot offsets are measured in: its box's diagonal.
    fn size(&self) -> f64 {
        (self.geometry.cbox.hi - self.geometry.cbox.lo).norm().max(1e-6)
    }

    /// Candidate `k`'s pivot (the rules' own for the rule's candidate, which the joint takes).
    fn pivot_of(&self, k: usize) -> Vector3<f64> {
        if k == self.rule_index {
            Vector3::from(self.rule.pivot_m)
        } else {
            self.list[k].pivot_m
        }
    }

    /// Where the true rotating joint's line (axis and a point on it, object frame) is from
    /// candidate `k`'s pivot, across the candidate's axis, in its `offset_frame`, over the
    /// child's size: the head's pivot offset target.
    pub fn offset_target(&self, k: usize, axis: [f64; 3], origin: [f64; 3]) -> [f64; 2] {
        let c = &self.list[k];
        let d = Vector3::from(axis).normalize();
        let (o, p) = (Vector3::from(origin), self.pivot_of(k));
        let nearest = o + d * (p - o).dot(&d);
        let w = nearest - p;
        let w = w - c.axis * w.dot(&c.axis);
        [0, 1].map(|i| w.dot(&c.offset_frame[i]) / self.size())
    }

    /// How far each candidate is from the true joint (`truth_motion` its motion class; axis and
    /// a point on it in the object frame): axis angle / 5 degrees, plus for rotating joints the
    /// pivot line's distance at the child's centroid / a tenth of the child's size.
    pub fn costs(&self, truth_motion: u8, axis: [f64; 3], origin: [f64; 3]) -> Vec<f64> {
        let g = &self.geometry;
        let n = g.child.len().max(1) as f64;
        let centroid = g.child.iter().fold(Vector3::zeros(), |s, p| s + p) / n;
        let size = self.size();
        self.list
            .iter()
            .map(|c| {
                let a = [c.axis.x, c.axis.y, c.axis.z];
                let angle = axis_angle_deg(a, axis) / 5.0;
                if truth_motion == ROTATING || truth_motion == BOTH {
                    let pivot = [c.pivot_m.x, c.pivot_m.y, c.pivot_m.z];
                    angle + pivot_distance_m(pivot, a, origin, axis, centroid.into()) / (0.1 * size)
                } else {
                    angle
                }
            })
            .collect()
    }
}

/// How a tree edge gets its joint: the rules of `infer::joint`, or the learned head's choice
/// among the candidates.
#[derive(Clone, Copy)]
pub enum JointEstimator<'a> {
    Rules,
    Learned {
        head: &'a crate::learn::joint_head::JointHead,
        device: &'a crate::learn::backend::Device,
        /// A rotating child's continuous-or-revolute call from the rules instead of the head
        /// (`--joints learned-axes`).
        rules_kind: bool,
    },
}

impl JointEstimator<'_> {
    /// The joint that moves `child` relative to `parent` (`None` for a static child or a part
    /// without points).
    pub fn estimate(&self, parent: &[[f32; 3]], child: &[[f32; 3]], motion: u8) -> Option<JointEstimate> {
        match self {
            JointEstimator::Rules => super::joint::estimate_joint(parent, child, motion),
            JointEstimator::Learned {
                head,
                device,
                rules_kind,
            } => {
                let set = Candidates::new(parent, child, motion)?;
                let scores = head.scores(&set, device);
                let p = &scores.candidate;
                let best = (0..p.len())
                    .max_by(|&a, &b| p[a].total_cmp(&p[b]))
                    .unwrap_or(set.rule_index);
                Some(set.joint(
                    best,
                    p.get(best).copied().unwrap_or(0.0),
                    scores.continuous.get(best).copied().filter(|_| !rules_kind),
                    scores.offset.as_ref().and_then(|o| o.get(best).copied()),
                ))
            }
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            JointEstimator::Rules => "rules",
            JointEstimator::Learned { rules_kind: false, .. } => "learned head",
            JointEstimator::Learned { rules_kind: true, .. } => "learned head's axes and pivots, the rules' types",
        }
    }
}

/// The estimator `choice` asks for with the run's head (`None`: the run has none).
pub fn choose<'a>(
    choice: crate::cli::JointChoice,
    head: Option<&'a crate::learn::joint_head::JointHead>,
    device: &'a crate::learn::backend::Device,
    run: &std::path::Path,
) -> anyhow::Result<JointEstimator<'a>> {
    use crate::cli::JointChoice;
    Ok(match (choice, head) {
        (JointChoice::Rules, _) | (JointChoice::Auto, None) => JointEstimator::Rules,
        (_, Some(head)) => JointEstimator::Learned {
            head,
            device,
            rules_kind: choice == JointChoice::LearnedAxes,
        },
        (JointChoice::Learned | JointChoice::LearnedAxes, None) => anyhow::bail!(
            "{}: no trained `joint` stage for --joints {} (train it with `khfarm train --stage joint`)",
            run.display(),
            if choice == JointChoice::Learned {
                "learned"
            } else {
                "learned-axes"
            }
        ),
    })
}

const FEATURE_RULE_MATCH: usize = 31;
const EDGE_FEATURES: usize = 13;
const AXIS_FEATURES: usize = 14;

struct EdgeFeatures {
    values: [f32; EDGE_FEATURES],
    child_size: f64,
    parent_size: f64,
    /// The child's principal axes (long, middle, thin), and its extent along the long one.
    principal: [Vector3<f64>; 3],
    long: f64,
    touched: Vec<Vector3<f64>>,
    contact_centroid: Vector3<f64>,
    /// Every k-th child point (at most 64) for the swing test, and the share of them inside
    /// the parent's box at rest.
    probe: Vec<Vector3<f64>>,
    probe_inside: f64,
}

impl EdgeFeatures {
    fn of(g: &EdgeGeometry, motion: u8) -> Self {
        let (a1, a2, a3) = principal_axes(&g.child);
        let extent = |a: &Vector3<f64>| {
            let (lo, hi) = range_along(&g.child, a);
            (hi - lo).max(0.0)
        };
        let long = extent(&a1).max(1e-9);
        let csize = g.cbox.hi - g.cbox.lo;
        let psize = g.pbox.hi - g.pbox.lo;
        let child_size = csize.norm().max(1e-9);
        let parent_size = psize.norm().max(1e-9);
        let touched: Vec<Vector3<f64>> = g
            .child
            .iter()
            .zip(&g.touching)
            .filter(|(_, &t)| t)
            .map(|(p, _)| *p)
            .collect();
        let contact_centroid = touched.iter().fold(Vector3::zeros(), |s, p| s + p) / touched.len().max(1) as f64;
        let offset = g.child_centre - g.parent_centre;
        let local = [0, 1, 2].map(|k| offset.dot(&g.frame[k]) / (0.5 * psize[k]).max(1e-9));
        let ratio = [0, 1, 2].map(|k| (csize[k] / psize[k].max(1e-9)).min(3.0));
        let values = [
            (motion == ROTATING) as u8 as f64,
            (motion == TRANSLATING) as u8 as f64,
            (motion == BOTH) as u8 as f64,
            (child_size / parent_size).ln().max(-6.0) / 3.0,
            touched.len() as f64 / g.child.len().max(1) as f64,
            extent(&a2) / long,
            extent(&a3) / long,
            local[0].abs().min(3.0),
            local[1].abs().min(3.0),
            local[2].clamp(-3.0, 3.0),
            ratio[0],
            ratio[1],
            ratio[2],
        ]
        .map(|v| v as f32);
        let stride = g.child.len().div_ceil(64).max(1);
        let probe: Vec<Vector3<f64>> = g.child.iter().step_by(stride).copied().collect();
        Self {
            values,
            child_size,
            parent_size,
            principal: [a1, a2, a3],
            long,
            touched,
            contact_centroid,
            probe_inside: inside_parent(g, &probe),
            probe,
        }
    }
}

/// cos 20 degrees: `joint::snap`'s reach.
const SNAP_COS: f64 = 0.939_692_620_785_908_4;

/// The candidate axes: the parent's frame, then the child's principal axes that `snap` does
/// not take to one of its directions; each with two unit directions across it.
fn axes(g: &EdgeGeometry, e: &EdgeFeatures) -> Vec<(Vector3<f64>, [Vector3<f64>; 2], bool)> {
    let mut out: Vec<(Vector3<f64>, [Vector3<f64>; 2], bool)> = (0..3)
        .map(|k| (g.frame[k], [g.frame[(k + 1) % 3], g.frame[(k + 2) % 3]], true))
        .collect();
    let principal = e.principal.map(|a| a.normalize());
    for k in 0..3 {
        let a = principal[k];
        // Within 20 degrees of a frame direction, `snap` (the rules) would take that one.
        if g.frame.iter().any(|f| f.dot(&a).abs() > SNAP_COS) {
            continue;
        }
        out.push((a, [principal[(k + 1) % 3], principal[(k + 2) % 3]], false));
    }
    out
}

/// Two unit directions across `axis` (for an axis that is not a candidate's own).
fn across_of(axis: &Vector3<f64>) -> [Vector3<f64>; 2] {
    let seed = if axis.z.abs() < 0.9 { Vector3::z() } else { Vector3::x() };
    let e1 = (seed - axis * seed.dot(axis)).normalize();
    [e1, axis.cross(&e1)]
}

struct AxisFeatures {
    values: [f32; AXIS_FEATURES],
    axis: Vector3<f64>,
    across: [Vector3<f64>; 2],
    /// The child's ranges along the axis and the two directions across it.
    ranges: [(f64, f64); 3],
}

impl AxisFeatures {
    fn of(g: &EdgeGeometry, e: &EdgeFeatures, axis: Vector3<f64>, across: [Vector3<f64>; 2], is_frame: bool) -> Self {
        let ranges = [
            range_along(&g.child, &axis),
            range_along(&g.child, &across[0]),
            range_along(&g.child, &across[1]),
        ];
        let (plo, phi) = range_along(&g.parent, &axis);
        let long = e.long;
        let along = ranges[0].1 - ranges[0].0;
        let (x1, x2) = (ranges[1].1 - ranges[1].0, ranges[2].1 - ranges[2].0);
        let (wide, narrow) = (x1.max(x2), x1.min(x2));
        let reach = [ranges[0].1 - phi, plo - ranges[0].0];
        let contact_along = if e.touched.is_empty() {
            0.0
        } else {
            let (lo, hi) = range_along(&e.touched, &axis);
            ((hi - lo) / along.max(1e-9)).min(1.5)
        };
        let values = [
            axis.z.abs(),
            is_frame as u8 as f64,
            axis.dot(&e.principal[0]).abs(),
            axis.dot(&e.principal[1]).abs(),
            axis.dot(&e.principal[2]).abs(),
            along / long,
            wide / long,
            narrow / long,
            (wide - narrow) / wide.max(1e-9),
            (reach[0].max(reach[1]) / e.parent_size).clamp(-1.0, 1.0),
            (reach[0].min(reach[1]) / e.parent_size).clamp(-1.0, 1.0),
            (phi - plo) / e.parent_size,
            contact_along,
            ((g.child_centre - g.parent_centre).dot(&axis).abs() / e.parent_size).min(2.0),
        ]
        .map(|v| v as f32);
        Self {
            values,
            axis,
            across,
            ranges,
        }
    }

    /// The point of the child's box (in this axis' own frame) at `t`, `a`, `b`.
    fn point(&self, t: f64, a: f64, b: f64) -> Vector3<f64> {
        self.axis * t + self.across[0] * a + self.across[1] * b
    }
}

fn pivots(e: &EdgeFeatures, along: &AxisFeatures, motion: u8) -> Vec<(Vector3<f64>, PivotKind)> {
    let [(t0, t1), (a0, a1), (b0, b1)] = along.ranges;
    let (t, a, b) = (0.5 * (t0 + t1), 0.5 * (a0 + a1), 0.5 * (b0 + b1));
    let centre = along.point(t, a, b);
    if motion != ROTATING {
        return vec![(centre, PivotKind::Centre)];
    }
    let mut out = vec![(centre, PivotKind::Centre), (e.contact_centroid, PivotKind::Contact)];
    for (ea, eb) in [(a0, b0), (a0, b1), (a1, b0), (a1, b1)] {
        out.push((along.point(t, ea, eb), PivotKind::BoxEdge));
    }
    out
}

/// Distance of `q` from the line through `p` along unit `d`.
fn line_distance(q: &Vector3<f64>, p: &Vector3<f64>, d: &Vector3<f64>) -> f64 {
    let v = q - p;
    (v - d * v.dot(d)).norm()
}

/// Share of `points` inside the parent's box shrunk by 2 % of its size per side.
fn inside_parent(g: &EdgeGeometry, points: &[Vector3<f64>]) -> f64 {
    let margin = (g.pbox.hi - g.pbox.lo) * 0.02;
    let (lo, hi) = (g.pbox.lo + margin, g.pbox.hi - margin);
    let inside = points
        .iter()
        .filter(|p| {
            (0..3).all(|k| {
                let s = p.dot(&g.frame[k]);
                s > lo[k] && s < hi[k]
            })
        })
        .count();
    inside as f64 / points.len().max(1) as f64
}

fn candidate(
    g: &EdgeGeometry,
    e: &EdgeFeatures,
    along: &AxisFeatures,
    axis: Vector3<f64>,
    pivot: Vector3<f64>,
    kind: PivotKind,
    rule: &JointEstimate,
) -> Candidate {
    let [_, (a0, a1), (b0, b1)] = along.ranges;
    let band = 0.15 * (a1 - a0).max(b1 - b0).max(1e-9);
    let near = |points: &mut dyn Iterator<Item = &Vector3<f64>>| {
        let (mut hit, mut all) = (0usize, 0usize);
        for q in points {
            all += 1;
            if line_distance(q, &pivot, &axis) < band {
                hit += 1;
            }
        }
        hit as f64 / all.max(1) as f64
    };
    let rotates = rule.kind.rotates() && rule.kind != JointKind::PrismaticContinuous;
    let rule_axis = Vector3::from(rule.axis);
    let matches_rule = axis_angle_deg(axis.into(), rule.axis) < 2.0
        && (!rotates || line_distance(&Vector3::from(rule.pivot_m), &pivot, &axis) < 0.02 * e.child_size)
        && rule_axis.norm() > 0.0;
    // The child turned a little both ways about the line: how much more of it is then inside
    // the parent's box than at rest (a hinge on the wrong side swings into the body).
    let swung: Vec<f64> = [0.4, -0.4]
        .iter()
        .map(|&angle| {
            let turned: Vec<Vector3<f64>> = e.probe.iter().map(|p| rotate_about(p, &pivot, &axis, angle)).collect();
            inside_parent(g, &turned) - e.probe_inside
        })
        .collect();
    let pivot_features = [
        (kind == PivotKind::Centre) as u8 as f64,
        (kind == PivotKind::Contact) as u8 as f64,
        (kind == PivotKind::BoxEdge) as u8 as f64,
        (kind == PivotKind::Rule) as u8 as f64,
        (matches_rule || kind == PivotKind::Rule) as u8 as f64,
        near(&mut e.touched.iter()),
        near(&mut g.child.iter()),
        (line_distance(&e.contact_centroid, &pivot, &axis) / e.child_size).min(2.0),
        (line_distance(&g.child_centre, &pivot, &axis) / e.child_size).min(2.0),
        (line_distance(&g.parent_centre, &pivot, &axis) / e.parent_size).min(2.0),
        swung[0].min(swung[1]),
        swung[0].max(swung[1]),
    ]
    .map(|v| v as f32);
    let mut features = [0f32; FEATURES];
    features[..EDGE_FEATURES].copy_from_slice(&e.values);
    features[EDGE_FEATURES..EDGE_FEATURES + AXIS_FEATURES].copy_from_slice(&along.values);
    features[EDGE_FEATURES + AXIS_FEATURES..].copy_from_slice(&pivot_features);
    Candidate {
        axis,
        pivot_m: pivot,
        pivot: kind,
        features,
        offset_frame: offset_frame(&axis, &pivot, &g.child_centre, &g.parent_centre),
    }
}

/// Two unit directions across `axis`: towards `child_centre` from the line through `pivot`,
/// and the one across both, signed towards `parent_centre`. A line through the child's centre
/// (a knob's) takes the direction towards the parent's centre first instead, and the other
/// across it and the axis signed from the parent's centre towards the child's (or up), so that
/// the frame follows the parts, not the object's heading or the axis's sign.
fn offset_frame(
    axis: &Vector3<f64>,
    pivot: &Vector3<f64>,
    child_centre: &Vector3<f64>,
    parent_centre: &Vector3<f64>,
) -> [Vector3<f64>; 2] {
    let across = |v: Vector3<f64>| v - axis * v.dot(axis);
    let (to_child, to_parent) = (across(child_centre - pivot), across(parent_centre - pivot));
    let tiny = 1e-3 * (child_centre - parent_centre).norm().max(1e-9);
    let u = if to_child.norm() > tiny {
        to_child.normalize()
    } else if to_parent.norm() > tiny {
        // The axis signed from the parent's centre towards the child's along it, else up.
        let along = (child_centre - parent_centre).dot(axis);
        let signed = if along.abs() > tiny {
            axis * along.signum()
        } else if axis.z < 0.0 {
            -axis
        } else {
            *axis
        };
        return [to_parent.normalize(), signed.cross(&to_parent).normalize()];
    } else {
        across_of(axis)[0]
    };
    let v = axis.cross(&u);
    let v = if to_parent.dot(&v) < 0.0 { -v } else { v };
    [u, v]
}

#[cfg(test)]
mod tests {
    use super::super::joint::tests::box_surface;
    use super::*;
    use crate::learn::graph_data::rotated_about_z;

    #[test]
    fn auto_falls_back_to_the_rules_and_learned_needs_a_head() {
        use crate::cli::JointChoice;
        let device = crate::learn::backend::Backend::Flex.device().unwrap();
        let run = std::path::Path::new("runs/r");
        for choice in [JointChoice::Auto, JointChoice::Rules] {
            assert_eq!(choose(choice, None, &device, run).unwrap().name(), "rules");
        }
        let e = choose(JointChoice::Learned, None, &device, run)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("runs/r") && e.contains("--stage joint"), "{e}");
        let head = crate::learn::checkpoint::unseeded(|| {
            crate::learn::joint_head::JointHead::new(&Default::default(), &device)
        });
        assert_eq!(
            choose(JointChoice::Auto, Some(&head), &device, run).unwrap().name(),
            "learned head"
        );
        assert_eq!(
            choose(JointChoice::Rules, Some(&head), &device, run).unwrap().name(),
            "rules"
        );
        let e = choose(JointChoice::LearnedAxes, None, &device, run)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("--joints learned-axes"), "{e}");
        // learned-axes: the head's line, the rules' type, for a door and for a knob (which the
        // rules call continuous), whatever an untrained head would call them.
        let body = box_surface([-0.25, -0.3, 0.0], [0.25, 0.3, 0.8], 0.02);
        let door = box_surface([0.25, -0.3, 0.0], [0.27, 0.3, 0.8], 0.02);
        let knob = box_surface([0.25, 0.1, 0.6], [0.29, 0.14, 0.64], 0.004);
        let learned = choose(JointChoice::Learned, Some(&head), &device, run).unwrap();
        let axes = choose(JointChoice::LearnedAxes, Some(&head), &device, run).unwrap();
        assert_eq!(axes.name(), "learned head's axes and pivots, the rules' types");
        let kind = |child: &[[f32; 3]]| {
            super::super::joint::estimate_joint(&body, child, ROTATING)
                .unwrap()
                .kind
        };
        assert_ne!(kind(&door), kind(&knob), "a revolute door and a continuous knob");
        for child in [&door, &knob] {
            let rule = super::super::joint::estimate_joint(&body, child, ROTATING).unwrap();
            let (l, a) = (
                learned.estimate(&body, child, ROTATING).unwrap(),
                axes.estimate(&body, child, ROTATING).unwrap(),
            );
            assert_eq!(a.kind, rule.kind);
            assert!(
                axis_angle_deg(a.axis, l.axis) < 1e-9 && a.pivot_m == l.pivot_m,
                "{a:?} {l:?}"
            );
            assert_eq!(a.kind_confidence, None);
        }
    }

    #[test]
    fn the_names_match_the_layout() {
        assert_eq!(FEATURE_NAMES.len(), EDGE_FEATURES + AXIS_FEATURES + 12);
        assert_eq!(FEATURE_NAMES[FEATURE_RULE_MATCH], "is_rule_estimate");
        assert_eq!(FEATURE_NAMES[EDGE_FEATURES], "axis_up");
        assert_eq!(FEATURE_NAMES[EDGE_FEATURES + AXIS_FEATURES], "pivot_centre");
    }

    #[test]
    fn a_door_has_its_hinge_among_the_candidates_and_the_rule_is_one_of_them() {
        // A cabinet body with a closed door over its front (x = 0.25), hinged about z at y = -0.3.
        let body = box_surface([-0.25, -0.3, 0.0], [0.25, 0.3, 0.8], 0.02);
        let door = box_surface([0.25, -0.3, 0.0], [0.27, 0.3, 0.8], 0.02);
        let set = Candidates::new(&body, &door, ROTATING).unwrap();
        // 3 frame axes (the door's principal axes snap to them) x 6 pivots.
        assert_eq!(
            set.list.len(),
            18,
            "{:?}",
            set.list.iter().map(|c| c.pivot).collect::<Vec<_>>()
        );
        assert!(set.list.iter().all(|c| c.features.iter().all(|v| v.is_finite())));
        let costs = set.costs(ROTATING, [0.0, 0.0, 1.0], [0.26, -0.3, 0.4]);
        let best = costs
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| i)
            .unwrap();
        assert!(costs[best] < 0.2, "{costs:?}");
        assert_eq!(set.list[best].pivot, PivotKind::BoxEdge);
        // The rules' estimate is flagged on exactly one candidate, and its joint is the rules'.
        let flagged: Vec<usize> = (0..set.list.len())
            .filter(|&i| set.list[i].features[FEATURE_RULE_MATCH] > 0.5)
            .collect();
        assert!(flagged.contains(&set.rule_index), "{flagged:?}");
        assert_eq!(
            set.joint(set.rule_index, set.rule.axis_confidence, None, None),
            set.rule
        );
        // Any candidate's joint is a revolute joint on that candidate's line, opening outward.
        let j = set.joint(best, 0.9, Some(0.2), None);
        assert_eq!(j.kind, super::super::joint::JointKind::Revolute);
        assert!(axis_angle_deg(j.axis, [0.0, 0.0, 1.0]) < 1e-6);
        assert!(j.limits.unwrap()[0].abs() < 1e-6 && (j.axis_confidence - 0.9).abs() < 1e-12);
        assert_eq!(j.kind_confidence, Some(0.8));
        // The head's continuous call makes the type: no limits then, the same line.
        let c = set.joint(best, 0.9, Some(0.7), None);
        assert_eq!(c.kind, super::super::joint::JointKind::Continuous);
        assert!(c.limits.is_none() && c.pivot_m == j.pivot_m && c.kind_confidence == Some(0.7));
    }

    /// `points` turned by `angle` (rad) about z, then scaled by `scale`.
    fn turned_and_scaled(points: &[[f32; 3]], angle: f32, scale: f32) -> Vec<[f32; 3]> {
        rotated_about_z(points, angle)
            .iter()
            .map(|q| q.map(|v| scale * v))
            .collect()
    }

    // A door hinged 3 cm behind its own edge (a barrel inside the body): no candidate is on the
    // line, the offset target of each is where the line is from it, and that offset moves the
    // candidate's pivot onto the line; the target is the same at another heading and scale (in
    // child sizes).
    #[test]
    fn the_pivot_offset_puts_a_candidate_on_the_true_line_whatever_the_heading() {
        let body = box_surface([-0.25, -0.3, 0.0], [0.25, 0.3, 0.8], 0.02);
        let door = box_surface([0.25, -0.3, 0.0], [0.27, 0.3, 0.8], 0.02);
        let (axis, origin) = ([0.0, 0.0, 1.0], [0.22, -0.3, 0.4]);
        let set = Candidates::new(&body, &door, ROTATING).unwrap();
        let centroid = {
            let n = door.len() as f64;
            [0, 1, 2].map(|k| door.iter().map(|p| p[k] as f64).sum::<f64>() / n)
        };
        let angle = 0.9f32;
        let turned = |p: &[[f32; 3]]| turned_and_scaled(p, angle, 1.5);
        let other = Candidates::new(&turned(&body), &turned(&door), ROTATING).unwrap();
        let (c, s) = ((angle as f64).cos(), (angle as f64).sin());
        let turn = |v: [f64; 3], k: f64| [k * (c * v[0] - s * v[1]), k * (s * v[0] + c * v[1]), k * v[2]];
        let mut moved = 0;
        for k in 0..set.list.len() {
            if axis_angle_deg([set.list[k].axis.x, set.list[k].axis.y, set.list[k].axis.z], axis) > 1e-6 {
                continue;
            }
            let offset = set.offset_target(k, axis, origin);
            let before = pivot_distance_m(set.list[k].pivot_m.into(), axis, origin, axis, centroid);
            let j = set.joint(k, 0.9, Some(0.2), Some(offset));
            let after = pivot_distance_m(j.pivot_m, j.axis, origin, axis, centroid);
            assert!(after < 1e-9, "candidate {k}: {before} -> {after}");
            moved += (before > 0.01) as usize;
            // The turned set lists its axes and box edges in another order: the same candidate
            // is one of the same kind with the same offset.
            let same = (0..other.list.len()).any(|i| {
                let o = other.offset_target(i, turn(axis, 1.0), turn(origin, 1.5));
                other.list[i].pivot == set.list[k].pivot
                    && (o[0] - offset[0]).abs() < 2e-3
                    && (o[1] - offset[1]).abs() < 2e-3
            });
            assert!(
                same,
                "candidate {k} {:?} ({offset:?}) has no like at the other heading",
                set.list[k].pivot
            );
        }
        assert!(moved >= 6, "{moved}");
        // A sliding child ignores the offset.
        let slide = Candidates::new(&body, &door, TRANSLATING).unwrap();
        assert_eq!(
            slide.joint(0, 0.9, None, Some([0.5, 0.5])),
            slide.joint(0, 0.9, None, None)
        );
    }

    #[test]
    fn features_do_not_change_with_the_heading_or_the_scale() {
        let body = box_surface([-0.25, -0.3, 0.0], [0.25, 0.3, 0.8], 0.02);
        let drawer = box_surface([-0.16, -0.25, 0.5], [0.29, 0.25, 0.7], 0.02);
        let base = Candidates::new(&body, &drawer, TRANSLATING).unwrap();
        let scaled = |p: &[[f32; 3]]| turned_and_scaled(p, 0.7, 2.0);
        let other = Candidates::new(&scaled(&body), &scaled(&drawer), TRANSLATING).unwrap();
        assert_eq!(base.list.len(), other.list.len());
        for (a, b) in base.list.iter().zip(&other.list) {
            for (k, (x, y)) in a.features.iter().zip(&b.features).enumerate() {
                assert!((x - y).abs() < 2e-3, "{}: {x} vs {y}", FEATURE_NAMES[k]);
            }
        }
    }
}
