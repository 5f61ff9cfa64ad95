//! Telescoping sleeves: a moving part that continues its parent's line, thinner than it, and
//! comes out past its end slides along that line. End to end (`eval` from predicted parts,
//! `infer`), a tree edge whose child the networks call rotating is called translating when its
//! two parts' points look so (`is_sleeve`; `--no-sleeve-rule` keeps the networks' call).
//!
//! Why a rule: both networks miss it. On the catalog's noisy scans the lamps' telescoping
//! sleeves (a thinner box sliding out of an arm's end) were called rotating on 55 of their 74
//! matched edges of the train split and 18 of 22 of the test split (the likely reason: the
//! segmentation branch sees the sleeve's points as more of the arm, the graph network a stick
//! like the arms that turn). Their shape against the parent is plain, though (README, "From a scan to a
//! URDF": the sleeve rule). The thresholds were read off the train split's edges (a grid over
//! them, most edges fixed net of those broken) and only then run on the test split.
//!
//! All measures are in the parent's principal frame, free of heading and scale:
//! - `coaxial`: |cos| between the two parts' longest principal axes;
//! - `off_line`: the child's centroid's distance from the parent's long axis, over the spread
//!   (standard deviation) of the parent's points along it;
//! - `beyond`: the share of the child's points that lie past either end of the parent along
//!   that axis;
//! - `thinner`: the child's spread along its second axis over the parent's;
//! - `child_slender`, `parent_slender`: each part's second spread over its first.

use parry3d::na::Vector3;

use super::joint::{principal_frame, to_v, ROTATING, TRANSLATING};

/// At least this |cos| between the long axes (about 16 degrees).
pub const MIN_COAXIAL: f64 = 0.96;
/// At most this far off the parent's line (in spreads of the parent along it).
pub const MAX_OFF_LINE: f64 = 0.2;
/// At least half of the child's points past the parent's end.
pub const MIN_BEYOND: f64 = 0.5;
/// The child at most 0.9 as thick as the parent.
pub const MAX_THINNER: f64 = 0.9;
/// Both parts sticks: second spread at most 0.7 of the first for the child, 0.35 for the parent.
pub const MAX_CHILD_SLENDER: f64 = 0.7;
pub const MAX_PARENT_SLENDER: f64 = 0.35;
/// Parts with fewer points are not judged.
const MIN_POINTS: usize = 8;

/// The measures `is_sleeve` judges (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SleeveMeasures {
    pub coaxial: f64,
    pub off_line: f64,
    pub beyond: f64,
    pub thinner: f64,
    pub child_slender: f64,
    pub parent_slender: f64,
}

/// The measures of a child's points against its parent's (object frame, m); `None` when either
/// part has too few points or no extent.
pub fn measures(parent: &[[f32; 3]], child: &[[f32; 3]]) -> Option<SleeveMeasures> {
    if parent.len() < MIN_POINTS || child.len() < MIN_POINTS {
        return None;
    }
    let (parent, child): (Vec<Vector3<f64>>, Vec<Vector3<f64>>) =
        (parent.iter().map(to_v).collect(), child.iter().map(to_v).collect());
    let (p, c) = (principal_frame(&parent), principal_frame(&child));
    if p.spread[0] <= 0.0 || c.spread[0] <= 0.0 || p.spread[1] <= 0.0 {
        return None;
    }
    let line = p.axes[0];
    let d = c.centre - p.centre;
    let off_line = (d - line * d.dot(&line)).norm() / p.spread[0];
    let along = |q: &Vector3<f64>| (q - p.centre).dot(&line);
    let (lo, hi) = parent
        .iter()
        .map(along)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), s| (lo.min(s), hi.max(s)));
    let past = child
        .iter()
        .filter(|q| {
            let s = along(q);
            s < lo || s > hi
        })
        .count();
    Some(SleeveMeasures {
        coaxial: c.axes[0].dot(&line).abs(),
        off_line,
        beyond: past as f64 / child.len() as f64,
        thinner: c.spread[1] / p.spread[1],
        child_slender: c.spread[1] / c.spread[0],
        parent_slender: p.spread[1] / p.spread[0],
    })
}

impl SleeveMeasures {
    /// Whether the child is a sleeve sliding out of its parent (module docs).
    pub fn is_sleeve(&self) -> bool {
        self.coaxial > MIN_COAXIAL
            && self.off_line < MAX_OFF_LINE
            && self.beyond > MIN_BEYOND
            && self.thinner < MAX_THINNER
            && self.child_slender < MAX_CHILD_SLENDER
            && self.parent_slender < MAX_PARENT_SLENDER
    }
}

/// Calls translating every rotating child of a tree edge whose points make it a sleeve of its
/// parent's (`parent[k]`: node k's parent in the tree; `points[k]`: node k's points). Returns
/// the children it changed.
pub fn slide_sleeves(motion: &mut [u8], parent: &[Option<usize>], points: &[&[[f32; 3]]]) -> Vec<usize> {
    let mut changed = Vec::new();
    for (child, up) in parent.iter().enumerate() {
        let Some(up) = *up else { continue };
        if motion[child] != ROTATING {
            continue;
        }
        if measures(points[up], points[child]).is_some_and(|m| m.is_sleeve()) {
            motion[child] = TRANSLATING;
            changed.push(child);
        }
    }
    changed
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::infer::joint::tests::box_surface;

    /// `points` turned by `angle` about z and by `tilt` about y, scaled, then moved.
    fn placed(points: &[[f32; 3]], angle: f64, tilt: f64, scale: f64, shift: [f64; 3]) -> Vec<[f32; 3]> {
        let r = parry3d::na::Rotation3::from_euler_angles(0.0, tilt, angle);
        points
            .iter()
            .map(|p| {
                let q = r * Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) * scale;
                [
                    (q.x + shift[0]) as f32,
                    (q.y + shift[1]) as f32,
                    (q.z + shift[2]) as f32,
                ]
            })
            .collect()
    }

    #[test]
    fn a_sleeve_out_of_an_arm_is_one_at_any_heading_tilt_and_scale() {
        // An arm 3 cm square, 30 cm long, up z; a sleeve 2 cm square coming 15 cm out of its
        // top (as the catalog's lamps build them).
        let arm = box_surface([-0.015, -0.015, 0.0], [0.015, 0.015, 0.3], 0.004);
        let sleeve = box_surface([-0.01, -0.01, 0.3], [0.01, 0.01, 0.45], 0.004);
        for (angle, tilt, scale) in [(0.0, 0.0, 1.0), (0.7, 0.4, 1.0), (2.5, 1.2, 3.0), (-1.0, 1.57, 0.3)] {
            let m = measures(
                &placed(&arm, angle, tilt, scale, [0.2, -0.1, 0.5]),
                &placed(&sleeve, angle, tilt, scale, [0.2, -0.1, 0.5]),
            )
            .unwrap();
            assert!(m.coaxial > 0.999 && m.off_line < 0.01 && m.beyond > 0.9, "{m:?}");
            assert!((m.thinner - 2.0 / 3.0).abs() < 0.05, "{m:?}");
            assert!(m.is_sleeve(), "{m:?} at {angle} {tilt} {scale}");
        }
    }

    #[test]
    fn arms_doors_and_same_width_sticks_are_not_sleeves() {
        let arm = box_surface([-0.015, -0.015, 0.0], [0.015, 0.015, 0.3], 0.004);
        // A second arm as thick, straight on: coaxial and past the end, but not thinner.
        let next = box_surface([-0.015, -0.015, 0.3], [0.015, 0.015, 0.5], 0.004);
        let m = measures(&arm, &next).unwrap();
        assert!(m.coaxial > 0.999 && m.beyond > 0.9 && !m.is_sleeve(), "{m:?}");
        // A thinner arm bent 40 degrees at the top: not coaxial.
        let bent = placed(
            &box_surface([-0.01, -0.01, 0.0], [0.01, 0.01, 0.2], 0.004),
            0.0,
            0.7,
            1.0,
            [0.0, 0.0, 0.3],
        );
        assert!(!measures(&arm, &bent).unwrap().is_sleeve());
        // A thin rod beside the arm (off its line) and one inside its length (not past it).
        let beside = box_surface([0.03, -0.005, 0.1], [0.04, 0.005, 0.4], 0.004);
        assert!(!measures(&arm, &beside).unwrap().is_sleeve());
        let inside = box_surface([-0.005, -0.005, 0.05], [0.005, 0.005, 0.25], 0.004);
        assert!(measures(&arm, &inside).unwrap().beyond < 0.05);
        assert!(!measures(&arm, &inside).unwrap().is_sleeve());
        // A cabinet's door: the body is no stick.
        let body = box_surface([0.0, 0.0, 0.0], [0.5, 0.4, 0.8], 0.02);
        let door = box_surface([-0.02, 0.0, 0.0], [0.0, 0.4, 0.8], 0.02);
        assert!(!measures(&body, &door).unwrap().is_sleeve());
        // Too few points: not judged.
        assert!(measures(&arm, &next[..5]).is_none());
    }

    #[test]
    fn only_rotating_children_of_tree_edges_slide() {
        let arm = box_surface([-0.015, -0.015, 0.0], [0.015, 0.015, 0.3], 0.004);
        let sleeve = box_surface([-0.01, -0.01, 0.3], [0.01, 0.01, 0.45], 0.004);
        let points: Vec<&[[f32; 3]]> = vec![&arm, &sleeve, &sleeve, &sleeve];
        // Node 1 rotating under the arm: slides. Node 2 static, node 3 both: kept. The root
        // has no parent.
        let mut motion = vec![ROTATING, ROTATING, 0, crate::infer::joint::BOTH];
        let parent = vec![None, Some(0), Some(0), Some(0)];
        assert_eq!(slide_sleeves(&mut motion, &parent, &points), vec![1]);
        assert_eq!(motion, vec![ROTATING, TRANSLATING, 0, crate::infer::joint::BOTH]);
    }
}
