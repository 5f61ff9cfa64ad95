//! Predicted moving parts split where their points lie on two planes at an angle. A door, a
//! lid or a drawer front is a panel; when the segmentation network gives two of them one mask
//! (a short door stacked under a tall one on the same hinge, each open its own way; a tray
//! pulled out behind its open door), the mask's points lie on two planes that meet at the
//! angle between the parts, and no rigid panel does that. Each moving part (motion type not
//! static) whose points a first plane explains only in part (30 to 85 %) and whose other
//! points a second plane explains (60 %), at least 15 degrees from the first, each half a flat
//! panel at least about 17 cm wide, becomes two parts: a point on one plane goes to it, a
//! point on neither (a handle) or both (by the line where they meet) to the side of its
//! nearest point on one only. Below 45 degrees the halves must also meet at an edge, each on
//! one side of the line where the planes cross (a hinge, a fold): a door whose faces lie
//! about twice the tolerance apart is otherwise held mostly by a plane through its middle
//! and the rest by one a shallow angle off it, each half reaching across the door. The body
//! (static) is never split: it is many planes by nature. Both halves keep the part's
//! confidence, maskness, score and motion.
//!
//! The prior this adds: a moving part is one panel. It holds for doors, lids and trays, not
//! for a rigid L (a swivel seat with its back), which one snapshot cannot tell from two hinged
//! panels; `eval` and `infer` take `--no-plane-split` for such objects.
//!
//! Planes are fitted by RANSAC over seeded triples of the part's points, so a split is the
//! same run to run. The tolerance is in metres: a panel's two faces (1.5 to 2.5 cm apart)
//! count as one plane, and the Kinect's noise at 1 to 2.5 m (a few millimetres) stays inside
//! it. Measured gains and costs: README, "Real objects: the corpus" ("Trays in more kitchen
//! units ... split by planes").

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::PredictedPart;

/// How far from a plane a point may lie and still be on it, metres.
pub const PLANE_TOLERANCE_M: f32 = 0.02;
/// The least angle between the two planes of a part that is split, degrees.
pub const MIN_PLANE_ANGLE_DEG: f32 = 15.0;
/// The least spread across each half of a split part (`is_panel`), metres: panels
/// about 17 cm wide or more (doors, lids, trays), not levers, wheels or handles. On the
/// corpus's faucets, buckets and carts it kept the split from losing parts it had found
/// (README).
pub const MIN_PANEL_SPREAD_M: f32 = 0.05;
/// Below this angle between the planes (degrees), a split must also cut where the halves meet
/// at an edge (`crossing_share`): a panel whose two faces lie about twice the tolerance apart
/// (a microwave's or a safe's 3.3 to 4 cm door) is otherwise held mostly by one plane through
/// its middle, and the rest by another a shallow angle off it. On the 13-category catalog
/// that cut found doors and seats in two (README).
pub const SHALLOW_ANGLE_DEG: f32 = 45.0;
/// The most `crossing_share` a split at a shallow angle may have.
const MAX_CROSSING_SHARE: f32 = 0.25;
/// The share of a part's points its first plane must leave out (at least) and hold (at
/// least) for the part to be tried: a plain panel is left alone, and so is a part that no
/// plane explains (a handle, a knob, a box).
const FIRST_PLANE_SHARE: std::ops::RangeInclusive<f32> = 0.3..=0.85;
/// The share of the first plane's outliers the second must hold.
const SECOND_PLANE_SHARE: f32 = 0.6;
/// The fewest points a split part may have, and each of its halves half as many.
const MIN_SPLIT_POINTS: usize = 40;
/// RANSAC triples per plane.
const TRIES: usize = 200;

/// `parts` (points index `points`, metres) with every moving part that lies on two planes at
/// an angle split in two, each split part's halves where it was. `seed` seeds the triples.
pub fn split_by_planes(parts: Vec<PredictedPart>, points: &[[f32; 3]], seed: u64) -> Vec<PredictedPart> {
    let mut out = Vec::with_capacity(parts.len() + 2);
    for (k, part) in parts.into_iter().enumerate() {
        if part.motion == 0 || part.points.len() < MIN_SPLIT_POINTS {
            out.push(part);
            continue;
        }
        let own: Vec<[f32; 3]> = part.points.iter().map(|&i| points[i as usize]).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(crate::kinematics::pose::derive_seed(seed, &[k as u64]));
        match two_planes(&own, &mut rng) {
            Some(second) => {
                let on = |b: bool| -> Vec<u32> {
                    part.points
                        .iter()
                        .zip(&second)
                        .filter(|&(_, &s)| s == b)
                        .map(|(&i, _)| i)
                        .collect()
                };
                let (a, b) = (on(false), on(true));
                out.push(PredictedPart {
                    points: a,
                    ..part.clone()
                });
                out.push(PredictedPart { points: b, ..part });
            }
            None => out.push(part),
        }
    }
    out
}

/// A plane through `origin` with unit `normal`.
#[derive(Debug, Clone, Copy)]
struct Plane {
    origin: [f32; 3],
    normal: [f32; 3],
}

impl Plane {
    fn through(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> Option<Self> {
        let (u, v) = (sub(b, a), sub(c, a));
        let n = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        let len = dot(n, n).sqrt();
        (len > 1e-12).then(|| Self {
            origin: a,
            normal: n.map(|x| x / len),
        })
    }

    fn distance(&self, p: [f32; 3]) -> f32 {
        dot(sub(p, self.origin), self.normal).abs()
    }
}

/// For each point, whether it belongs to the second of two planes at an angle that explain
/// the points as described in the module's documentation; `None` when they do not.
fn two_planes(points: &[[f32; 3]], rng: &mut ChaCha8Rng) -> Option<Vec<bool>> {
    let first = ransac(points, rng)?;
    let off_first: Vec<[f32; 3]> = points
        .iter()
        .copied()
        .filter(|&p| first.distance(p) >= PLANE_TOLERANCE_M)
        .collect();
    let held = 1.0 - off_first.len() as f32 / points.len() as f32;
    if !FIRST_PLANE_SHARE.contains(&held) || off_first.len() < MIN_SPLIT_POINTS / 2 {
        return None;
    }
    let second = ransac(&off_first, rng)?;
    let on_second = off_first
        .iter()
        .filter(|&&p| second.distance(p) < PLANE_TOLERANCE_M)
        .count();
    let cos = dot(first.normal, second.normal).abs();
    if (on_second as f32) < SECOND_PLANE_SHARE * off_first.len() as f32 || cos > MIN_PLANE_ANGLE_DEG.to_radians().cos()
    {
        return None;
    }
    // A point on one plane goes to it; one on neither (a handle) or on both (near the line
    // where the planes meet: a shared hinge) to the side of its nearest point on one only.
    let on = |p: [f32; 3]| {
        let (a, b) = (
            first.distance(p) < PLANE_TOLERANCE_M,
            second.distance(p) < PLANE_TOLERANCE_M,
        );
        (a != b).then_some(b)
    };
    let planar: Vec<([f32; 3], bool)> = points.iter().filter_map(|&p| Some((p, on(p)?))).collect();
    let side: Vec<bool> = points
        .iter()
        .map(|&p| {
            on(p).unwrap_or_else(|| {
                planar
                    .iter()
                    .min_by(|x, y| dot(sub(x.0, p), sub(x.0, p)).total_cmp(&dot(sub(y.0, p), sub(y.0, p))))
                    .is_some_and(|x| x.1)
            })
        })
        .collect();
    let on_b = side.iter().filter(|&&s| s).count();
    if on_b < MIN_SPLIT_POINTS / 2 || points.len() - on_b < MIN_SPLIT_POINTS / 2 {
        return None;
    }
    let half = |b: bool| -> Vec<[f32; 3]> {
        points
            .iter()
            .zip(&side)
            .filter(|&(_, &s)| s == b)
            .map(|(&p, _)| p)
            .collect()
    };
    if cos > SHALLOW_ANGLE_DEG.to_radians().cos() && crossing_share(&first, &second, points, &side) > MAX_CROSSING_SHARE
    {
        return None;
    }
    (is_panel(&half(false)) && is_panel(&half(true))).then_some(side)
}

/// The larger share, over the two halves (`side`: on `second`), of a half's points that lie on
/// the smaller side of the line where the planes cross, measured in the half's own plane. Two
/// panels a hinge or a fold joins meet at an edge, each on one side of the line (0); a panel
/// cut across, each half reaching both sides of the line, gives up to 0.5.
fn crossing_share(first: &Plane, second: &Plane, points: &[[f32; 3]], side: &[bool]) -> f32 {
    use parry3d::na::{Matrix3, Vector3};
    let v = |a: [f32; 3]| Vector3::new(a[0] as f64, a[1] as f64, a[2] as f64);
    let (n1, n2) = (v(first.normal), v(second.normal));
    let along = n1.cross(&n2).normalize();
    // A point on both planes (the one nearest the origin along the line).
    let rows = Matrix3::from_rows(&[n1.transpose(), n2.transpose(), along.transpose()]);
    let Some(on_line) = rows
        .lu()
        .solve(&Vector3::new(n1.dot(&v(first.origin)), n2.dot(&v(second.origin)), 0.0))
    else {
        return 0.0;
    };
    let share = |b: bool, normal: Vector3<f64>| {
        let across = normal.cross(&along);
        let (mut above, mut below) = (0usize, 0usize);
        for (p, _) in points.iter().zip(side).filter(|&(_, &s)| s == b) {
            let t = (v(*p) - on_line).dot(&across);
            above += usize::from(t > 0.0);
            below += usize::from(t < 0.0);
        }
        above.min(below) as f32 / (above + below).max(1) as f32
    };
    share(false, n1).max(share(true, n2))
}

/// Whether `points` are a panel: spread (standard deviation) across their second principal
/// axis at least `MIN_PANEL_SPREAD_M` (a uniform panel w wide spreads w / sqrt(12) across),
/// and through their third at most half that (flat, not a blob or two parts together).
fn is_panel(points: &[[f32; 3]]) -> bool {
    use parry3d::na::{Matrix3, SymmetricEigen, Vector3};
    let n = points.len().max(1) as f64;
    let v: Vec<Vector3<f64>> = points
        .iter()
        .map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64))
        .collect();
    let mean = v.iter().fold(Vector3::zeros(), |s, p| s + p) / n;
    let cov = v
        .iter()
        .fold(Matrix3::zeros(), |c, p| c + (p - mean) * (p - mean).transpose())
        / n;
    let mut variance = SymmetricEigen::new(cov).eigenvalues.as_slice().to_vec();
    variance.sort_by(|a, b| b.total_cmp(a));
    let [width, thickness] = [variance[1], variance[2]].map(|v| v.max(0.0).sqrt());
    width >= MIN_PANEL_SPREAD_M as f64 && thickness <= 0.5 * width
}

/// The plane through three of `points` that holds the most of them within the tolerance
/// (the first such among `TRIES` seeded triples).
fn ransac(points: &[[f32; 3]], rng: &mut ChaCha8Rng) -> Option<Plane> {
    let n = points.len();
    if n < 3 {
        return None;
    }
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..TRIES {
        let a = rng.random_range(0..n);
        let b = rng.random_range(0..n - 1);
        let c = rng.random_range(0..n - 2);
        // Three distinct indices from three uniform draws.
        let b = b + usize::from(b >= a);
        let (lo, hi) = (a.min(b), a.max(b));
        let c = c + usize::from(c >= lo);
        let c = c + usize::from(c >= hi);
        let Some(plane) = Plane::through(points[a], points[b], points[c]) else {
            continue;
        };
        let held = points
            .iter()
            .filter(|&&p| plane.distance(p) < PLANE_TOLERANCE_M)
            .count();
        if best.is_none_or(|(most, _)| held > most) {
            best = Some((held, plane));
        }
    }
    best.map(|(_, plane)| plane)
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn part(points: Vec<u32>, motion: u8) -> PredictedPart {
        PredictedPart {
            points,
            confidence: 0.9,
            maskness: 0.8,
            score: 0.72,
            motion,
            motion_p: [0.0, 1.0, 0.0, 0.0],
        }
    }

    /// A 2 cm thick panel `w` x `h` (metres) hinged on the z axis at the origin, open by
    /// `angle` (radians) from the x axis: points on both faces and on a bar handle, seeded.
    fn panel(w: f32, h: f32, angle: f32, n: usize, rng: &mut ChaCha8Rng) -> Vec<[f32; 3]> {
        let (c, s) = (angle.cos(), angle.sin());
        (0..n)
            .map(|k| {
                let (mut u, z) = (rng.random_range(0.0..w), rng.random_range(0.0..h));
                // One point in ten on a bar handle 4 cm proud of the face near the edge away
                // from the hinge, the rest on a face.
                let depth = if k % 10 == 0 {
                    u = w * rng.random_range(0.85..0.9);
                    -0.04
                } else if k % 2 == 0 {
                    0.0
                } else {
                    0.02
                };
                [u * c - depth * s, u * s + depth * c, z]
            })
            .collect()
    }

    /// A short door (0.4 m high, `short` points) under a tall one (1.2 m, `tall` points) on the
    /// same hinge line, open by the two angles (degrees): the short door's points first.
    fn stacked_doors(angles_deg: [f32; 2], [short, tall]: [usize; 2], rng: &mut ChaCha8Rng) -> Vec<[f32; 3]> {
        let mut points = panel(0.5, 0.4, angles_deg[0].to_radians(), short, rng);
        points.extend(
            panel(0.5, 1.2, angles_deg[1].to_radians(), tall, rng)
                .into_iter()
                .map(|p| [p[0], p[1], p[2] + 0.42]),
        );
        points
    }

    /// One moving part holding every point.
    fn whole(points: &[[f32; 3]]) -> Vec<PredictedPart> {
        vec![part((0..points.len() as u32).collect(), 1)]
    }

    #[test]
    fn two_doors_at_an_angle_in_one_mask_become_two_parts() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let points = stacked_doors([20.0, 75.0], [90, 210], &mut rng);
        // A static body's points, which are never split, and a second mask of the short door alone.
        let parts = vec![
            part((0..300).collect(), 1),
            part((0..300).collect(), 0),
            part((0..90).collect(), 1),
        ];
        let split = split_by_planes(parts, &points, 0);
        assert_eq!(
            split.len(),
            4,
            "the first part split, the body and the plain panel kept"
        );
        // Which half is which depends on which plane RANSAC found first.
        let (mut short, mut tall) = (&split[0].points, &split[1].points);
        if short.iter().filter(|&&i| i < 90).count() < tall.iter().filter(|&&i| i < 90).count() {
            std::mem::swap(&mut short, &mut tall);
        }
        let short_right = short.iter().filter(|&&i| i < 90).count();
        let tall_right = tall.iter().filter(|&&i| i >= 90).count();
        assert!(
            short_right >= 85 && short.len() <= 95,
            "short door {} of {} points",
            short_right,
            short.len()
        );
        assert!(
            tall_right >= 205 && tall.len() <= 215,
            "tall door {} of {} points",
            tall_right,
            tall.len()
        );
        assert_eq!((split[0].score, split[1].score, split[1].motion), (0.72, 0.72, 1));
        assert_eq!(split[2].points.len(), 300, "a static part is never split");
        assert_eq!(split[3].points, (0..90).collect::<Vec<_>>(), "one panel is one part");
        // At a shallow angle (25 degrees) hinged doors still come apart: they meet at an edge.
        let shallow = stacked_doors([30.0, 55.0], [90, 210], &mut rng);
        assert_eq!(split_by_planes(whole(&shallow), &shallow, 0).len(), 2);
        // The same seed, the same split.
        assert_eq!(
            split_by_planes(whole(&points), &points, 0),
            split_by_planes(whole(&points), &points, 0)
        );
    }

    #[test]
    fn doors_that_open_alike_and_parts_off_any_plane_stay_whole() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        // Two doors open within 10 degrees of each other: one plane for the test's purposes.
        let points = stacked_doors([40.0, 48.0], [100, 200], &mut rng);
        assert_eq!(split_by_planes(whole(&points), &points, 0).len(), 1);
        // A blob (a knob, a handle): no plane holds 30 % of it.
        let blob: Vec<[f32; 3]> = (0..200)
            .map(|_| [0, 1, 2].map(|_| rng.random_range(-0.2f32..0.2)))
            .collect();
        assert_eq!(split_by_planes(whole(&blob), &blob, 0).len(), 1);
        // What a half must be: a door is a panel; a lever 4 cm wide and the blob are not.
        assert!(is_panel(&panel(0.4, 0.6, 0.3, 200, &mut rng)));
        assert!(!is_panel(&panel(0.3, 0.04, 0.3, 200, &mut rng)));
        assert!(!is_panel(&blob));
        // Too few points to split.
        let few = panel(0.5, 0.5, 0.0, 20, &mut rng);
        assert_eq!(split_by_planes(whole(&few), &few, 0).len(), 1);
    }

    /// A closed door `w` x `h` x `t` (metres): points on its two faces and four edges, seeded.
    fn slab(w: f32, h: f32, t: f32, n: usize, rng: &mut ChaCha8Rng) -> Vec<[f32; 3]> {
        (0..n)
            .map(|k| {
                let (u, z, d) = (
                    rng.random_range(0.0..w),
                    rng.random_range(0.0..h),
                    rng.random_range(0.0..t),
                );
                match k % 20 {
                    1 => [0.0, z, d],
                    11 => [w, z, d],
                    3 => [u, 0.0, d],
                    13 => [u, h, d],
                    k if k % 2 == 0 => [u, z, 0.0],
                    _ => [u, z, t],
                }
            })
            .collect()
    }

    #[test]
    fn a_thick_door_cut_across_its_diagonals_stays_whole() {
        let split = (0..40)
            .filter(|&seed| {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let door = slab(0.3, 0.3, 0.037, 120, &mut rng);
                split_by_planes(whole(&door), &door, seed).len() > 1
            })
            .collect::<Vec<_>>();
        assert!(split.is_empty(), "split with seeds {split:?}");
    }
}
