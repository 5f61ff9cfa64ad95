//! Storage furniture with the PartNet-Mobility corpus's proportions (`--storage-style kitchen`):
//! the corpus's cabinets are kitchen units (sink bases, upper and tall cabinets, mini-fridge
//! bases) with one or two large doors covering the front, sometimes a row of shallow, wide
//! drawers above them or drawers alone: 2.9 parts an object, 81 % of moving parts rotating, a
//! door about an eighth of the cloud and a drawer a fifth (README, "Real objects"), against the
//! method's generator (`storage`): a grid of up to 12 small cells, deep drawers, 5.1 parts.
//! Grips are part of their door or drawer, as in the corpus. Front faces -y, z up, metres.

use rand::Rng;

use super::fronts::{drawer, open_box, wide_door, Grip, Hinge, Opening};
use super::{Mesh, Object};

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
    // Doors across the front between za and zb: one (or a bottom-hinged flap on a wall unit)
    // when narrow, a pair hinged at the outer edges when wide.
    let door_row = |rng: &mut R, body: &mut Mesh, doors: &mut Vec<(Opening, Hinge)>, za: f64, zb: f64| {
        if x1 - x0 > 0.55 && rng.random_bool(0.8) {
            let xs = (x0 + x1) / 2.0;
            if rng.random_bool(0.5) {
                stile(body, xs, za, zb);
            }
            let (l, r) = (xs - t / 2.0, xs + t / 2.0);
            doors.push((
                Opening {
                    x0,
                    x1: l,
                    z0: za,
                    z1: zb,
                },
                Hinge::Left,
            ));
            doors.push((
                Opening {
                    x0: r,
                    x1,
                    z0: za,
                    z1: zb,
                },
                Hinge::Right,
            ));
        } else if !plinth && h < 0.6 && rng.random_bool(0.3) {
            doors.push((Opening { x0, x1, z0: za, z1: zb }, Hinge::Bottom));
        } else {
            doors.push((Opening { x0, x1, z0: za, z1: zb }, side(rng)));
        }
    };
    match rng.random_range(0..20u8) {
        // Doors alone.
        0..=14 => door_row(rng, &mut body, &mut doors, z0, z1),
        // One or two drawers above doors.
        15..=17 => {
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
            door_row(rng, &mut body, &mut doors, z0, zs - t / 2.0);
        }
        // Drawers alone, stacked.
        _ => {
            let n = rng.random_range(2..=3usize).min(((z1 - z0) / 0.15) as usize).max(1);
            let ch = (z1 - z0 - (n - 1) as f64 * t) / n as f64;
            for k in 0..n {
                let za = z0 + k as f64 * (ch + t);
                if k > 0 {
                    rail(&mut body, za - t / 2.0);
                }
                drawers.push(Opening {
                    x0,
                    x1,
                    z0: za,
                    z1: za + ch,
                });
            }
        }
    }
    // A shelf or two behind the doors (part of the body), never through a drawer's tray.
    if let Some(top) = doors.iter().map(|(opening, _)| opening.z1).reduce(f64::max) {
        let shelves = rng.random_range(0..3u32);
        for k in 1..=shelves {
            let z = z0 + (top - z0) * k as f64 / (shelves + 1) as f64;
            body.cuboid([x0, front + 0.03, z - t / 2.0], [x1, d / 2.0 - t, z + t / 2.0]);
        }
    }
    let mut o = Object::new(body);
    let grip = Grip::random(rng);
    let ft = rng.random_range(0.016..0.022);
    let upper = if rng.random_bool(0.25) {
        rng.random_range(2.2..3.1)
    } else {
        rng.random_range(1.55..1.75)
    };
    for (opening, hinge) in doors {
        wide_door(&mut o, BODY, opening, front, ft, hinge, upper, grip);
    }
    for opening in drawers {
        // Shallow, wide drawers (thinness about 0.3 in the corpus).
        let depth = (d - 2.0 * t) * rng.random_range(0.6..0.9);
        let tray_h = (opening.z1 - opening.z0) * rng.random_range(0.4..0.7);
        let travel = depth * rng.random_range(0.5..0.85);
        drawer(&mut o, "link_0", opening, front, depth, tray_h, travel, grip);
    }
    o
}
