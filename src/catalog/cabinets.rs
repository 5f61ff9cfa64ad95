//! Storage furniture with the PartNet-Mobility corpus's proportions (`--storage-style kitchen`):
//! the corpus's cabinets are kitchen units (sink bases, upper and tall cabinets, mini-fridge
//! bases) with one or two large doors covering the front, sometimes a row of shallow, wide
//! drawers above them or drawers alone: 2.9 parts an object, 81 % of moving parts rotating, a
//! door about an eighth of the cloud and a drawer a fifth (README, "Real objects"), against the
//! method's generator (`storage`): a grid of up to 12 small cells, deep drawers, 5.1 parts.
//! Grips are part of their door or drawer, as in the corpus. Layouts that the corpus's test
//! cabinets fail on are drawn on purpose: a pair of doors of unequal width (three pairs in
//! ten), a column of drawers beside a door (one unit in ten), two doors stacked on one hinge
//! line, the lower a quarter to under a half of the height (one tall unit in two; corpus
//! 46456), and one or two pull-out trays inside behind a door (about one unit in ten; corpus
//! 46120). Front faces -y, z up, metres.

use rand::Rng;

use super::fronts::{drawer, open_box, wide_door, Grip, Hinge, Opening};
use super::{Mesh, Object, GAP};

const BODY: (&str, [f64; 3]) = ("link_0", [0.0; 3]);

/// The unit a cabinet is: width, depth and height ranges (m) and whether it stands on a
/// recessed plinth.
fn unit<R: Rng>(rng: &mut R) -> ([f64; 3], bool) {
    match rng.random_range(0..10u8) {
        // A base unit (sink base, drawer base).
        0..=4 => (
            [
                rng.random_range(0.45..1.2),
                rng.random_range(0.5..0.65),
                rng.random_range(0.7..0.92),
            ],
            true,
        ),
        // A wall unit: shallow.
        5..=7 => (
            [
                rng.random_range(0.35..0.95),
                rng.random_range(0.3..0.4),
                rng.random_range(0.35..0.9),
            ],
            false,
        ),
        // A tall unit.
        _ => (
            [
                rng.random_range(0.4..0.9),
                rng.random_range(0.45..0.65),
                rng.random_range(1.3..2.1),
            ],
            rng.random_bool(0.5),
        ),
    }
}

pub(super) fn kitchen_cabinet<R: Rng>(rng: &mut R) -> Object {
    let ([w, d, h], plinth) = unit(rng);
    let t = 0.018;
    let front = -d / 2.0;
    let mut body = Mesh::default();
    let z_base = if plinth { rng.random_range(0.06..0.11) } else { 0.0 };
    open_box(&mut body, w, d, h - z_base, t, z_base);
    if plinth {
        // The toe kick: a board set back under the carcass.
        let back = rng.random_range(0.04..0.07);
        body.cuboid(
            [-w / 2.0 + t, front + back, 0.0],
            [w / 2.0 - t, front + back + t, z_base],
        );
        body.cuboid([-w / 2.0, front + back, 0.0], [-w / 2.0 + t, d / 2.0, z_base]);
        body.cuboid([w / 2.0 - t, front + back, 0.0], [w / 2.0, d / 2.0, z_base]);
    }
    let (x0, x1, z0, z1) = (-w / 2.0 + t, w / 2.0 - t, z_base + t, h - t);
    let rail = |body: &mut Mesh, z: f64| {
        body.cuboid([x0, front, z - t / 2.0], [x1, d / 2.0 - t, z + t / 2.0]);
    };
    let stile = |body: &mut Mesh, x: f64, za: f64, zb: f64| {
        body.cuboid([x - t / 2.0, front, za], [x + t / 2.0, d / 2.0 - t, zb]);
    };
    let side = |rng: &mut R| {
        if rng.random_bool(0.5) {
            Hinge::Left
        } else {
            Hinge::Right
        }
    };
    let mut doors: Vec<(Opening, Hinge)> = Vec::new();
    let mut drawers: Vec<Opening> = Vec::new();
    // Doors across the front between xa and xb, za and zb: one (or a bottom-hinged flap on a
    // wall unit) when narrow, a pair hinged at the outer edges when wide; three pairs in ten
    // of unequal width (a narrow door beside a wide one, as corpus object 46456 has).
    let door_row =
        |rng: &mut R, body: &mut Mesh, doors: &mut Vec<(Opening, Hinge)>, [xa, xb]: [f64; 2], za: f64, zb: f64| {
            if xb - xa > 0.55 && rng.random_bool(0.8) {
                let f = if rng.random_bool(0.3) {
                    let narrow = rng.random_range(0.3..0.42);
                    if rng.random_bool(0.5) {
                        narrow
                    } else {
                        1.0 - narrow
                    }
                } else {
                    0.5
                };
                let xs = xa + (xb - xa) * f;
                if f != 0.5 || rng.random_bool(0.5) {
                    stile(body, xs, za, zb);
                }
                for (x0, x1, hinge) in [(xa, xs - t / 2.0, Hinge::Left), (xs + t / 2.0, xb, Hinge::Right)] {
                    doors.push((Opening { x0, x1, z0: za, z1: zb }, hinge));
                }
            } else {
                let hinge = if !plinth && h < 0.6 && rng.random_bool(0.3) {
                    Hinge::Bottom
                } else {
                    side(rng)
                };
                doors.push((
                    Opening {
                        x0: xa,
                        x1: xb,
                        z0: za,
                        z1: zb,
                    },
                    hinge,
                ));
            }
        };
    // Two or three drawers (fewer where they would be under 15 cm high) stacked between za and
    // zb, xa and xb, rails between them.
    let drawer_stack =
        |rng: &mut R, body: &mut Mesh, drawers: &mut Vec<Opening>, [xa, xb]: [f64; 2], za: f64, zb: f64| {
            let n = rng.random_range(2..=3usize).min(((zb - za) / 0.15) as usize).max(1);
            let ch = (zb - za - (n - 1) as f64 * t) / n as f64;
            for k in 0..n {
                let z = za + k as f64 * (ch + t);
                if k > 0 {
                    body.cuboid([xa, front, z - t], [xb, d / 2.0 - t, z]);
                }
                drawers.push(Opening {
                    x0: xa,
                    x1: xb,
                    z0: z,
                    z1: z + ch,
                });
            }
        };
    match rng.random_range(0..20u8) {
        // Doors alone.
        0..=14 => door_row(rng, &mut body, &mut doors, [x0, x1], z0, z1),
        // A column of drawers on one side, a door on the other hinged at its outer edge (a
        // drawer base beside a cupboard).
        15..=16 if x1 - x0 > 0.6 => {
            let cw = (x1 - x0) * rng.random_range(0.35..0.5);
            let left = rng.random_bool(0.5);
            let xs = if left { x0 + cw } else { x1 - cw };
            stile(&mut body, xs, z0, z1);
            let (column, door, hinge) = if left {
                ([x0, xs - t / 2.0], [xs + t / 2.0, x1], Hinge::Right)
            } else {
                ([xs + t / 2.0, x1], [x0, xs - t / 2.0], Hinge::Left)
            };
            drawer_stack(rng, &mut body, &mut drawers, column, z0, z1);
            let [xa, xb] = door;
            doors.push((Opening { x0: xa, x1: xb, z0, z1 }, hinge));
        }
        15..=16 => door_row(rng, &mut body, &mut doors, [x0, x1], z0, z1),
        // One or two drawers above doors.
        17..=18 => {
            let zs = z1 - rng.random_range(0.14..0.22);
            rail(&mut body, zs);
            if x1 - x0 > 0.7 && rng.random_bool(0.5) {
                let xs = (x0 + x1) / 2.0;
                stile(&mut body, xs, zs + t / 2.0, z1);
                drawers.push(Opening {
                    x0,
                    x1: xs - t / 2.0,
                    z0: zs + t / 2.0,
                    z1,
                });
                drawers.push(Opening {
                    x0: xs + t / 2.0,
                    x1,
                    z0: zs + t / 2.0,
                    z1,
                });
            } else {
                drawers.push(Opening {
                    x0,
                    x1,
                    z0: zs + t / 2.0,
                    z1,
                });
            }
            door_row(rng, &mut body, &mut doors, [x0, x1], z0, zs - t / 2.0);
        }
        // Drawers alone, stacked (one unit in twenty: with the trays behind doors, the moving
        // parts stay about 70 % rotating).
        _ => drawer_stack(rng, &mut body, &mut drawers, [x0, x1], z0, z1),
    }
    // A shelf or two behind the doors (part of the body), never through a drawer's tray.
    let mut lowest_shelf = f64::INFINITY;
    if let Some(top) = doors.iter().map(|(opening, _)| opening.z1).reduce(f64::max) {
        let shelves = rng.random_range(0..3u32);
        for k in 1..=shelves {
            let z = z0 + (top - z0) * k as f64 / (shelves + 1) as f64;
            body.cuboid([x0, front + 0.03, z - t / 2.0], [x1, d / 2.0 - t, z + t / 2.0]);
            lowest_shelf = lowest_shelf.min(z - t / 2.0);
        }
    }
    let grip = Grip::random(rng);
    let ft = rng.random_range(0.016..0.022);
    let mut upper = if rng.random_bool(0.25) {
        rng.random_range(2.2..3.1)
    } else {
        rng.random_range(1.55..1.75)
    };
    // Shallow, wide drawers (thinness about 0.3 in the corpus): depth, tray height, travel.
    let drawers: Vec<(Opening, [f64; 3])> = drawers
        .into_iter()
        .map(|opening| {
            let depth = (d - 2.0 * t) * rng.random_range(0.6..0.9);
            let tray_h = (opening.z1 - opening.z0) * rng.random_range(0.4..0.7);
            let travel = depth * rng.random_range(0.5..0.85);
            (opening, [depth, tray_h, travel])
        })
        .collect();
    // The two layouts below are drawn after everything else, so that a unit that has neither
    // is what it was before them (same draws, same links in the same order).
    // Stacked doors (corpus 46456): on one tall unit in two, every side-hinged door over 90 cm
    // high becomes two on the same hinge line, a rail between them, the lower (or, one in
    // four, the upper) a quarter to under a half of the height.
    // Parts stay within the corpus's 2 to 5.
    let parts = |doors: &[(Opening, Hinge)]| 1 + doors.len() + drawers.len();
    let splits = doors
        .iter()
        .filter(|(opening, hinge)| *hinge != Hinge::Bottom && opening.z1 - opening.z0 >= 0.9)
        .count();
    if h > 1.2 && rng.random_bool(0.5) && parts(&doors) + splits <= 5 {
        let share = if rng.random_bool(0.75) {
            rng.random_range(0.2..0.45)
        } else {
            rng.random_range(0.55..0.8)
        };
        let mut stacked = Vec::with_capacity(doors.len() * 2);
        for (opening, hinge) in doors {
            if hinge == Hinge::Bottom || opening.z1 - opening.z0 < 0.9 {
                stacked.push((opening, hinge));
                continue;
            }
            let zs = opening.z0 + (opening.z1 - opening.z0) * share;
            body.cuboid(
                [opening.x0, front, zs - t / 2.0],
                [opening.x1, d / 2.0 - t, zs + t / 2.0],
            );
            lowest_shelf = lowest_shelf.min(zs - t / 2.0);
            stacked.push((
                Opening {
                    z1: zs - t / 2.0,
                    ..opening
                },
                hinge,
            ));
            stacked.push((
                Opening {
                    z0: zs + t / 2.0,
                    ..opening
                },
                hinge,
            ));
        }
        doors = stacked;
    }
    // Pull-out trays behind doors (corpus 46120): in one unit in four with a side-hinged door
    // at least 30 cm high below the lowest shelf, behind one such door (two trays stacked
    // where there is room, one time in two) or, one time in two where there are several,
    // one tray behind each of two, at the same height, as 46120 has behind its pair of doors.
    // A tray is blocked by its door until the door opens past about 95 degrees and the pose
    // sampler redraws those poses, so a tray unit's doors open 125 to 180 degrees. The first
    // tray stands 5 to 30 % of the way up its door's room (46120's at 27 %).
    let mut trays = Vec::new();
    let tall: Vec<Opening> = doors
        .iter()
        .filter(|(opening, hinge)| *hinge != Hinge::Bottom && opening.z1.min(lowest_shelf) - opening.z0 > 0.3)
        .map(|(opening, _)| *opening)
        .collect();
    if !tall.is_empty() && rng.random_bool(0.25) {
        if upper < 2.2 {
            upper = rng.random_range(2.2..3.1);
        }
        let first = rng.random_range(0..tall.len());
        let behind: Vec<Opening> = if tall.len() > 1 && rng.random_bool(0.5) {
            let second = (first + rng.random_range(1..tall.len())) % tall.len();
            vec![tall[first], tall[second]]
        } else {
            vec![tall[first]]
        };
        let budget = 5 - parts(&doors).min(5);
        let setback = rng.random_range(0.025..0.045);
        let tray_d = (d / 2.0 - t - GAP - (front + setback)) * rng.random_range(0.8..1.0);
        let wall_h = rng.random_range(0.04..0.09);
        let height = rng.random_range(0.05..0.3);
        for opening in &behind {
            let room = opening.z1.min(lowest_shelf) - opening.z0;
            let stacked = behind.len() == 1 && room > 0.55 && rng.random_bool(0.5);
            for k in 0..if stacked { 2 } else { 1 } {
                if trays.len() >= budget {
                    break;
                }
                let z = opening.z0 + GAP + room * (height + 0.45 * k as f64);
                let travel = tray_d * rng.random_range(0.5..0.85);
                trays.push((*opening, front + setback, tray_d, z, wall_h, travel));
            }
        }
    }
    let mut o = Object::new(body);
    for &(opening, hinge) in &doors {
        wide_door(&mut o, BODY, opening, front, ft, hinge, upper, grip);
    }
    for (opening, [depth, tray_h, travel]) in drawers {
        drawer(&mut o, "link_0", opening, front, depth, tray_h, travel, grip);
    }
    for (opening, y_front, tray_d, z, wall_h, travel) in trays {
        pull_out_tray(&mut o, opening, y_front, tray_d, z, wall_h, travel);
    }
    o
}

/// A pull-out tray inside the carcass behind a door's `opening`: a bottom board with low walls
/// (`wall_h`), from y = `y_front` back `tray_d`, standing on z = `z`, 3.5 cm in from the
/// opening's sides (the door's own thickness sweeps the first 2 cm at a right angle), sliding
/// out along -y by up to `travel`.
fn pull_out_tray(o: &mut Object, opening: Opening, y_front: f64, tray_d: f64, z: f64, wall_h: f64, travel: f64) {
    let (xa, xb) = (opening.x0 + 0.035, opening.x1 - 0.035);
    let (wall, board) = (0.01, 0.012);
    let y_back = y_front + tray_d;
    let mut m = Mesh::default();
    m.cuboid([xa, y_front, z], [xb, y_back, z + board])
        .cuboid([xa, y_front, z + board], [xb, y_front + wall, z + wall_h])
        .cuboid([xa, y_back - wall, z + board], [xb, y_back, z + wall_h])
        .cuboid([xa, y_front + wall, z + board], [xa + wall, y_back - wall, z + wall_h])
        .cuboid([xb - wall, y_front + wall, z + board], [xb, y_back - wall, z + wall_h]);
    let origin = [(xa + xb) / 2.0, y_front, z];
    o.child(
        "prismatic",
        BODY.0,
        Some(m.relative_to(origin)),
        origin,
        [0.0; 3],
        [0.0, -1.0, 0.0],
        Some((0.0, travel)),
    );
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;

    /// Each moving part of the body's extent on the front plane (body x and z, metres), its
    /// joint kind, and whether it lies wholly behind the carcass's front plane at rest (a
    /// tray inside, not a front).
    fn fronts(o: &Object) -> Vec<(&'static str, [f64; 4], bool)> {
        let body = o.links.iter().find(|l| l.name == BODY.0).unwrap();
        let front = body
            .mesh
            .as_ref()
            .unwrap()
            .vertices
            .iter()
            .map(|v| v[1])
            .fold(f64::INFINITY, f64::min);
        o.joints
            .iter()
            .filter(|j| j.parent == BODY.0 && j.kind != "fixed")
            .map(|j| {
                let link = o.links.iter().find(|l| l.name == j.child).unwrap();
                let mut rect = [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY];
                let mut y_min = f64::INFINITY;
                for v in &link.mesh.as_ref().unwrap().vertices {
                    let (x, z) = (j.xyz[0] + v[0], j.xyz[2] + v[2]);
                    rect = [rect[0].min(x), rect[1].max(x), rect[2].min(z), rect[3].max(z)];
                    y_min = y_min.min(j.xyz[1] + v[1]);
                }
                (j.kind, rect, y_min > front + 0.01)
            })
            .collect()
    }

    // The layouts the corpus's failures call for are built, and no two fronts overlap on the
    // front plane: doors of unequal width side by side, a column of drawers beside a door,
    // doors stacked on one hinge line (46456), and pull-out trays inside behind a door, or
    // side by side behind two (46120), each within its door's opening and clear of the
    // other trays.
    #[test]
    fn kitchen_units_include_the_layouts_the_corpus_fails_on() {
        let (mut unequal, mut beside, mut stacked, mut trays, mut paired) = (0, 0, 0, 0, 0);
        for i in 0..200u64 {
            let o = kitchen_cabinet(&mut ChaCha8Rng::seed_from_u64(i));
            let parts = fronts(&o);
            let fronts: Vec<_> = parts.iter().filter(|p| !p.2).map(|p| (p.0, p.1)).collect();
            let inside: Vec<[f64; 4]> = parts.iter().filter(|p| p.2).map(|p| p.1).collect();
            for (a, (kind_a, ra)) in fronts.iter().enumerate() {
                for (kind_b, rb) in &fronts[a + 1..] {
                    let overlap_x = ra[1].min(rb[1]) - ra[0].max(rb[0]);
                    let overlap_z = ra[3].min(rb[3]) - ra[2].max(rb[2]);
                    assert!(
                        overlap_x <= 1e-9 || overlap_z <= 1e-9,
                        "unit {i}: fronts {ra:?} and {rb:?} overlap"
                    );
                    let side_by_side = overlap_z > 0.1;
                    let (wa, wb) = (ra[1] - ra[0], rb[1] - rb[0]);
                    if side_by_side && *kind_a == "revolute" && *kind_b == "revolute" && wa.max(wb) > 1.3 * wa.min(wb) {
                        unequal += 1;
                    }
                    if side_by_side && kind_a != kind_b {
                        beside += 1;
                    }
                    if overlap_x > 0.1 && *kind_a == "revolute" && *kind_b == "revolute" {
                        stacked += 1;
                    }
                }
            }
            for (k, tray) in inside.iter().enumerate() {
                trays += 1;
                let behind = |r: &[f64; 4]| r[0] < tray[0] && tray[1] < r[1] && r[2] < tray[2] && tray[3] < r[3];
                assert!(
                    fronts.iter().any(|(kind, r)| *kind == "revolute" && behind(r)),
                    "unit {i}: tray {tray:?} is behind no door"
                );
                for other in &inside[k + 1..] {
                    assert!(
                        other[2] > tray[3] || tray[2] > other[3] || other[0] > tray[1] || tray[0] > other[1],
                        "unit {i}: trays {tray:?} and {other:?} meet"
                    );
                    if other[2] < tray[3] && tray[2] < other[3] {
                        paired += 1;
                    }
                }
            }
        }
        assert!(unequal >= 5, "{unequal} unequal door pairs in 200 units");
        assert!(beside >= 5, "{beside} drawers beside a door in 200 units");
        assert!(stacked >= 5, "{stacked} doors stacked on one hinge line in 200 units");
        assert!(trays >= 20, "{trays} pull-out trays in 200 units");
        assert!(paired >= 5, "{paired} pairs of trays side by side in 200 units");
    }
}
