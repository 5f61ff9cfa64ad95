//! Joint metrics over matched tree edges (`eval`): a predicted tree edge whose parent and child
//! are the true parent and child gets a joint from the estimator (the rules or the learned
//! head, with the predicted motion type), compared with the true joint: type, axis angle (degrees, sign-free), and for
//! rotating joints the pivot line's distance from the true axis at the child part (m).

use std::collections::BTreeMap;

use serde::Serialize;

use super::joint::{axis_angle_deg, pivot_distance_m, JointKind};
use super::learned_joint::JointEstimator;
use crate::dataset::KinematicsRecord;

/// The true joint's type as `JointKind::name` spells it: a chain of a prismatic and a rotating
/// joint (PartNet-Mobility's "both") is one pair.
pub fn truth_kind(joint_type: &str) -> &str {
    let kinds: Vec<&str> = joint_type.split('+').collect();
    if kinds.contains(&"prismatic") && kinds.iter().any(|k| *k == "revolute" || *k == "continuous") {
        JointKind::PrismaticContinuous.name()
    } else {
        kinds.last().copied().unwrap_or("none")
    }
}

#[derive(Debug, Default, Clone)]
struct Acc {
    edges: usize,
    type_right: usize,
    axis_deg: Vec<f64>,
    pivot_m: Vec<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct JointRow {
    /// Matched tree edges with a moving true child.
    pub edges: usize,
    pub type_accuracy: f64,
    pub median_axis_error_deg: f64,
    pub mean_axis_error_deg: f64,
    /// Rotating true joints only.
    pub pivots: usize,
    pub median_pivot_m: f64,
}

#[derive(Debug, Default)]
pub struct JointTable {
    rows: BTreeMap<String, Acc>,
}

impl JointTable {
    /// One sample: `parts[n]` is node n's part id, `parent` the predicted tree over nodes,
    /// `motion` the predicted motion per node; points and labels from the cloud the nodes came
    /// from (part ids as labels).
    #[allow(clippy::too_many_arguments)]
    pub fn add(
        &mut self,
        joints: &JointEstimator,
        record: &KinematicsRecord,
        points: &[[f32; 3]],
        labels: &[u16],
        parts: &[u16],
        parent: &[Option<usize>],
        motion: &[u8],
    ) {
        let mut members: BTreeMap<u16, Vec<[f32; 3]>> = BTreeMap::new();
        for (p, &l) in points.iter().zip(labels) {
            members.entry(l).or_default().push(*p);
        }
        for (child, pn) in parent.iter().enumerate() {
            let Some(pn) = *pn else { continue };
            let (pp, cp) = (parts[pn], parts[child]);
            if cp as usize >= record.parts.len() {
                continue;
            }
            let truth = &record.parts[cp as usize];
            if truth.parent != Some(pp) || truth.motion == 0 {
                continue;
            }
            let (Some(axis), Some(origin)) = (truth.axis, truth.origin) else {
                continue;
            };
            let (Some(pp_pts), Some(cp_pts)) = (members.get(&pp), members.get(&cp)) else {
                continue;
            };
            let estimate = joints.estimate(pp_pts, cp_pts, motion[child]);
            for key in [record.category.as_str(), crate::learn::metrics::OVERALL] {
                let acc = self.rows.entry(key.to_string()).or_default();
                acc.edges += 1;
                let Some(e) = &estimate else { continue };
                if e.kind.name() == truth_kind(&truth.joint_type) {
                    acc.type_right += 1;
                }
                acc.axis_deg.push(axis_angle_deg(e.axis, axis));
                if truth.motion == 1 || truth.motion == 3 {
                    let centroid = centroid(cp_pts);
                    acc.pivot_m
                        .push(pivot_distance_m(e.pivot_m, e.axis, origin, axis, centroid));
                }
            }
        }
    }

    pub fn rows(&self) -> BTreeMap<String, JointRow> {
        self.rows
            .iter()
            .map(|(k, a)| {
                (
                    k.clone(),
                    JointRow {
                        edges: a.edges,
                        type_accuracy: a.type_right as f64 / a.edges.max(1) as f64,
                        median_axis_error_deg: median(&a.axis_deg),
                        mean_axis_error_deg: a.axis_deg.iter().sum::<f64>() / a.axis_deg.len().max(1) as f64,
                        pivots: a.pivot_m.len(),
                        median_pivot_m: median(&a.pivot_m),
                    },
                )
            })
            .collect()
    }
}

fn centroid(p: &[[f32; 3]]) -> [f64; 3] {
    let n = p.len().max(1) as f64;
    [0, 1, 2].map(|k| p.iter().map(|q| q[k] as f64).sum::<f64>() / n)
}

fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let m = s.len() / 2;
    if s.len() % 2 == 1 {
        s[m]
    } else {
        0.5 * (s[m - 1] + s[m])
    }
}

/// The table as text: per category, matched edges, type accuracy, axis and pivot errors.
pub fn format_joints(rows: &BTreeMap<String, JointRow>, title: &str) -> String {
    let mut out = format!("{title}\n");
    out.push_str(&format!(
        "{:<20} {:>6} {:>8} {:>12} {:>12} {:>7} {:>13}\n",
        "category", "edges", "type %", "axis med °", "axis mean °", "pivots", "pivot med cm"
    ));
    let mut keys: Vec<&String> = rows
        .keys()
        .filter(|k| k.as_str() != crate::learn::metrics::OVERALL)
        .collect();
    keys.extend(rows.keys().filter(|k| k.as_str() == crate::learn::metrics::OVERALL));
    for k in keys {
        let r = &rows[k];
        out.push_str(&format!(
            "{:<20} {:>6} {:>8.2} {:>12.2} {:>12.2} {:>7} {:>13.2}\n",
            k,
            r.edges,
            100.0 * r.type_accuracy,
            r.median_axis_error_deg,
            r.mean_axis_error_deg,
            r.pivots,
            100.0 * r.median_pivot_m
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chains_of_a_slide_and_a_turn_are_one_pair() {
        assert_eq!(truth_kind("prismatic+revolute"), "prismatic+continuous");
        assert_eq!(truth_kind("continuous+prismatic"), "prismatic+continuous");
        assert_eq!(truth_kind("revolute"), "revolute");
        assert_eq!(truth_kind("prismatic"), "prismatic");
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
    }
}
