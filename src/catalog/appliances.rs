//! Appliances and safes: box bodies whose fronts open (doors hinged on any edge, drawers,
//! racks) with knobs and buttons on a control panel or on the door. Structure follows the
//! PartNet-Mobility corpus's categories (`scripts/structure_table.py`): a refrigerator is a
//! body with one to three doors; an oven a bottom-hinged door (two in a double oven) under a
//! panel of knobs; a microwave a side door, a panel of buttons and knobs and often a turntable;
//! a dishwasher a bottom-hinged door over sliding racks; a safe a thick door carrying a dial
//! and a lever (a second tree level).

use rand::Rng;

use super::fronts::{button, door, drawer, grip_mesh, knob, open_box, Grip, Hinge, Opening};
use super::{Mesh, Object, GAP};

const BODY: (&str, [f64; 3]) = ("link_0", [0.0; 3]);

pub(super) fn refrigerator<R: Rng>(rng: &mut R) -> Object {
    let (w, d, h) = (
        rng.random_range(0.5..0.95),
        rng.random_range(0.55..0.75),
        rng.random_range(0.8..1.85),
    );
    let t = 0.035;
    let front = -d / 2.0;
    let mut body = Mesh::default();
    open_box(&mut body, w, d, h, t, 0.0);
    let (x0, x1, z0, z1) = (-w / 2.0 + t, w / 2.0 - t, t, h - t);
    // Shelves inside (part of the body).
    for k in 1..=rng.random_range(1..4u32) {
        let z = z0 + (z1 - z0) * k as f64 / 4.0;
        body.cuboid([x0, front + 0.06, z], [x1, d / 2.0 - t, z + 0.008]);
    }
    let layout = rng.random_range(0..20u8);
    let side = if rng.random_bool(0.5) {
        Hinge::Left
    } else {
        Hinge::Right
    };
    let ft = rng.random_range(0.04..0.065);
    let upper = |rng: &mut R| rng.random_range(1.3..1.6);
    let cut = |body: &mut Mesh, z: f64| {
        body.cuboid([x0, front, z - t / 2.0], [x1, d / 2.0 - t, z + t / 2.0]);
    };
    let mut doors: Vec<(Opening, Hinge)> = Vec::new();
    let mut drawers: Vec<Opening> = Vec::new();
    match layout {
        // One door.
        0..=9 => doors.push((Opening { x0, x1, z0, z1 }, side)),
        // A freezer door above the main door.
        10..=14 => {
            let zs = z1 - (z1 - z0) * rng.random_range(0.28..0.4);
            cut(&mut body, zs);
            doors.push((
                Opening {
                    x0,
                    x1,
                    z0,
                    z1: zs - t / 2.0,
                },
                side,
            ));
            doors.push((
                Opening {
                    x0,
                    x1,
                    z0: zs + t / 2.0,
                    z1,
                },
                side,
            ));
        }
        // Side by side, hinged at the outer edges.
        15..=17 => {
            let xs = rng.random_range(-0.1..0.1) * w;
            body.cuboid([xs - t / 2.0, front, z0], [xs + t / 2.0, d / 2.0 - t, z1]);
            doors.push((
                Opening {
                    x0,
                    x1: xs - t / 2.0,
                    z0,
                    z1,
                },
                Hinge::Left,
            ));
            doors.push((
                Opening {
                    x0: xs + t / 2.0,
                    x1,
                    z0,
                    z1,
                },
                Hinge::Right,
            ));
        }
        // A door above a freezer drawer.
        _ => {
            let zs = z0 + (z1 - z0) * rng.random_range(0.25..0.35);
            cut(&mut body, zs);
            doors.push((
                Opening {
                    x0,
                    x1,
                    z0: zs + t / 2.0,
                    z1,
                },
                side,
            ));
            drawers.push(Opening {
                x0,
                x1,
                z0,
                z1: zs - t / 2.0,
            });
        }
    }
    let mut o = Object::new(body);
    let grip = Grip::random(rng);
    for (opening, hinge) in doors {
        let u = upper(rng);
        door(&mut o, BODY, opening, front, ft, hinge, u, grip);
    }
    for opening in drawers {
        let depth = d - 2.0 * t - 0.02;
        let travel = depth * rng.random_range(0.5..0.8);
        drawer(
            &mut o,
            "link_0",
            opening,
            front,
            depth,
            (opening.z1 - opening.z0) * 0.7,
            travel,
            grip,
        );
    }
    o
}

pub(super) fn oven<R: Rng>(rng: &mut R) -> Object {
    let (w, d, h) = (
        rng.random_range(0.5..0.85),
        rng.random_range(0.5..0.65),
        rng.random_range(0.55..0.95),
    );
    let t = 0.025;
    let front = -d / 2.0;
    let panel_h = rng.random_range(0.08..0.14);
    let mut body = Mesh::default();
    open_box(&mut body, w, d, h, t, 0.0);
    // The control panel closes the top of the front.
    let panel_z = h - t - panel_h;
    body.cuboid([-w / 2.0 + t, front, panel_z], [w / 2.0 - t, front + t, h - t]);
    let (x0, x1, z0) = (-w / 2.0 + t, w / 2.0 - t, t);
    // A rack inside the cavity, part of the body.
    body.cuboid(
        [x0, front + 0.05, z0 + 0.3 * (panel_z - z0)],
        [x1, d / 2.0 - t, z0 + 0.3 * (panel_z - z0) + 0.006],
    );
    let layout = rng.random_range(0..10u8);
    let mut doors = Vec::new();
    let mut drawers = Vec::new();
    match layout {
        0..=5 => doors.push(Opening {
            x0,
            x1,
            z0,
            z1: panel_z,
        }),
        // A double oven: two doors, one above the other.
        6..=7 => {
            let zs = (z0 + panel_z) / 2.0;
            body.cuboid([x0, front, zs - t / 2.0], [x1, d / 2.0 - t, zs + t / 2.0]);
            doors.push(Opening {
                x0,
                x1,
                z0,
                z1: zs - t / 2.0,
            });
            doors.push(Opening {
                x0,
                x1,
                z0: zs + t / 2.0,
                z1: panel_z,
            });
        }
        // A storage drawer under the oven.
        _ => {
            let zs = z0 + rng.random_range(0.14..0.2);
            body.cuboid([x0, front, zs - t / 2.0], [x1, d / 2.0 - t, zs + t / 2.0]);
            doors.push(Opening {
                x0,
                x1,
                z0: zs + t / 2.0,
                z1: panel_z,
            });
            drawers.push(Opening {
                x0,
                x1,
                z0,
                z1: zs - t / 2.0,
            });
        }
    }
    let mut o = Object::new(body);
    let grip = if rng.random_bool(0.8) {
        Grip::Bar
    } else {
        Grip::Bevelled
    };
    let ft = rng.random_range(0.03..0.05);
    for opening in doors {
        let u = rng.random_range(1.3..1.55);
        door(&mut o, BODY, opening, front, ft, Hinge::Bottom, u, grip);
    }
    for opening in drawers {
        let depth = d - 2.0 * t - 0.02;
        drawer(&mut o, "link_0", opening, front, depth, 0.08, depth * 0.6, grip);
    }
    // Knobs across the panel; sometimes one push button among them.
    let knobs = if rng.random_bool(0.1) {
        0
    } else {
        rng.random_range(2..=7usize)
    };
    let with_button = rng.random_bool(0.2);
    let slots = knobs + with_button as usize;
    let radius = rng.random_range(0.016..0.026_f64).min(0.35 * panel_h);
    let depth = rng.random_range(0.018..0.032);
    let continuous = rng.random_bool(0.4);
    let turn = rng.random_range(4.5..5.8);
    let zk = panel_z + panel_h / 2.0;
    let span = (x1 - x0) * 0.8;
    for k in 0..slots {
        let x = x0 + (x1 - x0) * 0.1 + span * (k as f64 + 0.5) / slots as f64;
        if with_button && k == slots - 1 {
            button(&mut o, BODY, x, zk, front, 0.022, 0.005);
        } else {
            knob(&mut o, BODY, x, zk, front, radius, depth, (!continuous).then_some(turn));
        }
    }
    o
}

pub(super) fn microwave<R: Rng>(rng: &mut R) -> Object {
    let (w, d, h) = (
        rng.random_range(0.45..0.65),
        rng.random_range(0.32..0.45),
        rng.random_range(0.26..0.38),
    );
    let t = 0.015;
    let front = -d / 2.0;
    let panel_w = rng.random_range(0.1..0.15);
    let mut body = Mesh::default();
    open_box(&mut body, w, d, h, t, 0.0);
    // The control panel closes the right of the front.
    let panel_x = w / 2.0 - t - panel_w;
    body.cuboid([panel_x, front, t], [w / 2.0 - t, front + t, h - t])
        .cuboid([panel_x - t, front, t], [panel_x, d / 2.0 - t, h - t]);
    let (x0, z0, z1) = (-w / 2.0 + t, t, h - t);
    let mut o = Object::new(body);
    let grip = if rng.random_bool(0.5) { Grip::Bar } else { Grip::None };
    let ft = rng.random_range(0.025..0.04);
    door(
        &mut o,
        BODY,
        Opening {
            x0,
            x1: panel_x - t,
            z0,
            z1,
        },
        front,
        ft,
        Hinge::Left,
        rng.random_range(1.3..1.65),
        grip,
    );
    if rng.random_bool(0.45) {
        // A turntable on the cavity floor, spinning about z.
        let r = 0.4 * (panel_x - t - x0).min(d - 2.0 * t);
        let (cx, cy) = ((x0 + panel_x - t) / 2.0, t / 2.0);
        let mut m = Mesh::default();
        m.cylinder_z(0.0, 0.0, r, 0.0, 0.006)
            .cylinder_z(0.0, 0.0, 0.02, -GAP + 0.001, 0.0);
        o.child(
            "continuous",
            "link_0",
            Some(m),
            [cx, cy, z0 + GAP],
            [0.0; 3],
            [0.0, 0.0, 1.0],
            None,
        );
    }
    // The panel: knobs above, buttons below (a keypad on some).
    let xc = panel_x + panel_w / 2.0;
    let knobs = match rng.random_range(0..10u8) {
        0..=4 => 0,
        5..=8 => 1,
        _ => 2,
    };
    let buttons = match rng.random_range(0..20u8) {
        0..=8 => usize::from(grip_is_none(grip)),
        9..=16 => rng.random_range(1..=3),
        _ => rng.random_range(6..=9),
    };
    let mut z = z1 - 0.03;
    let radius = (0.3 * panel_w).min(0.025);
    for _ in 0..knobs {
        z -= radius + 0.01;
        knob(&mut o, BODY, xc, z, front, radius, 0.02, None);
        z -= radius + 0.01;
    }
    let size = 0.018;
    let per_row = if buttons > 3 { 3 } else { 1 };
    for b in 0..buttons {
        let (row, col) = (b / per_row, b % per_row);
        let x = if per_row == 1 {
            xc
        } else {
            xc + (col as f64 - 1.0) * (size + 0.008)
        };
        let zb = z - 0.02 - row as f64 * (size + 0.008);
        if zb - size / 2.0 < z0 + 0.01 {
            break;
        }
        button(&mut o, BODY, x, zb, front, size, 0.004);
    }
    o
}

fn grip_is_none(grip: Grip) -> bool {
    matches!(grip, Grip::None)
}

pub(super) fn dishwasher<R: Rng>(rng: &mut R) -> Object {
    let (w, d, h) = (
        rng.random_range(0.45..0.6),
        rng.random_range(0.55..0.65),
        rng.random_range(0.78..0.88),
    );
    let t = 0.02;
    let front = -d / 2.0;
    let mut body = Mesh::default();
    open_box(&mut body, w, d, h, t, 0.0);
    let (x0, x1, z0, z1) = (-w / 2.0 + t, w / 2.0 - t, t, h - t);
    let with_panel = rng.random_bool(0.3);
    let panel_z = if with_panel { z1 - 0.07 } else { z1 };
    if with_panel {
        body.cuboid([x0, front, panel_z], [x1, front + t, z1]);
    }
    let mut o = Object::new(body);
    let grip = Grip::random(rng);
    let ft = rng.random_range(0.03..0.05);
    door(
        &mut o,
        BODY,
        Opening {
            x0,
            x1,
            z0,
            z1: panel_z,
        },
        front,
        ft,
        Hinge::Bottom,
        rng.random_range(1.45..1.57),
        grip,
    );
    // Wire racks sliding out over the open door.
    let racks = match rng.random_range(0..10u8) {
        0..=3 => 0,
        4..=6 => 1,
        _ => 2,
    };
    let depth = d - 2.0 * t - 0.03;
    for r in 0..racks {
        let zr = z0 + 0.06 + r as f64 * 0.38 * (panel_z - z0);
        let (rx0, rx1) = (x0 + 0.02, x1 - 0.02);
        let mut m = Mesh::default();
        let (ya, yb) = (front + 0.02, front + 0.02 + depth);
        m.cuboid([rx0, ya, zr], [rx1, yb, zr + 0.006]);
        for x in [rx0, rx1 - 0.006] {
            m.cuboid([x, ya, zr], [x + 0.006, yb, zr + 0.1]);
        }
        for y in [ya, yb - 0.006] {
            m.cuboid([rx0, y, zr], [rx1, y + 0.006, zr + 0.1]);
        }
        // Tines across the basket.
        for k in 1..6 {
            let y = ya + (yb - ya) * k as f64 / 6.0;
            m.rod([rx0, y, zr + 0.006], [rx1, y, zr + 0.006], 0.003);
        }
        let origin = [0.0, ya, zr];
        o.child(
            "prismatic",
            "link_0",
            Some(m.relative_to(origin)),
            origin,
            [0.0; 3],
            [0.0, -1.0, 0.0],
            Some((0.0, depth * rng.random_range(0.5..0.8))),
        );
    }
    if with_panel {
        for k in 0..rng.random_range(1..=3) {
            button(
                &mut o,
                BODY,
                x1 - 0.05 - k as f64 * 0.035,
                panel_z + 0.035,
                front,
                0.02,
                0.004,
            );
        }
    }
    o
}

pub(super) fn safe<R: Rng>(rng: &mut R) -> Object {
    let (w, d, h) = (
        rng.random_range(0.3..0.55),
        rng.random_range(0.3..0.5),
        rng.random_range(0.25..0.7),
    );
    let t = rng.random_range(0.025..0.04);
    let front = -d / 2.0;
    let mut body = Mesh::default();
    open_box(&mut body, w, d, h, t, 0.0);
    let (x0, x1, z0, z1) = (-w / 2.0 + t, w / 2.0 - t, t, h - t);
    let shelf = rng.random_bool(0.3) && h > 0.4;
    let zs = z0 + 0.45 * (z1 - z0);
    if shelf {
        body.cuboid([x0, front + 0.02, zs], [x1, d / 2.0 - t, zs + 0.01]);
    }
    let mut o = Object::new(body);
    let hinge = if rng.random_bool(0.5) {
        Hinge::Left
    } else {
        Hinge::Right
    };
    let ft = rng.random_range(0.04..0.06);
    let dial = rng.random_bool(0.7);
    let lever = !dial || rng.random_bool(0.6);
    let keypad = rng.random_bool(0.15);
    let (link, pivot) = door(
        &mut o,
        BODY,
        Opening { x0, x1, z0, z1 },
        front,
        ft,
        hinge,
        rng.random_range(1.3..1.6),
        Grip::None,
    );
    // Dial, lever and keypad sit on the door, away from the hinge: a second tree level.
    let y_face = front - GAP - ft;
    let away = if hinge == Hinge::Left { 1.0 } else { -1.0 };
    let (xd, zd) = ((x0 + x1) / 2.0 + away * 0.12 * (x1 - x0), z0 + 0.6 * (z1 - z0));
    let rd = (0.08 * (x1 - x0).min(z1 - z0)).clamp(0.02, 0.04);
    let on_door = (link.as_str(), pivot);
    if dial {
        knob(&mut o, on_door, xd, zd, y_face, rd, 0.02, None);
    }
    if lever {
        // A lever turning in the door's plane about -y: its arm (`arm` long, pointing down)
        // sweeps a circle that stays clear of the dial above it.
        let arm = rng.random_range(0.05..0.09_f64).min(0.3 * (z1 - z0));
        let (xl, zl) = (xd, if dial { zd - rd - arm - 0.02 } else { zd });
        let at = [xl, y_face, zl];
        let mut m = Mesh::default();
        m.cylinder_y(xl, zl, 0.014, y_face - 0.03, y_face + 0.002).rod(
            [xl, y_face - 0.03, zl],
            [xl, y_face - 0.03, zl - arm],
            0.008,
        );
        o.child(
            "revolute",
            &link,
            Some(m.relative_to(at)),
            super::fronts::sub(at, pivot),
            [0.0; 3],
            [0.0, -1.0, 0.0],
            Some((-0.9, 0.9)),
        );
    } else {
        let mut m = Mesh::default();
        grip_mesh(&mut m, Grip::Bar, xd, zd - rd - 0.08, y_face, 0.1, false);
        o.attach(&link, m.relative_to(pivot));
    }
    if keypad {
        let xk = (x0 + x1) / 2.0 - away * 0.15 * (x1 - x0);
        for k in 0..3 {
            button(&mut o, on_door, xk, zd + 0.03 - k as f64 * 0.026, y_face, 0.018, 0.004);
        }
    }
    if shelf {
        let depth = d - 2.0 * t - 0.04;
        let opening = Opening {
            x0,
            x1,
            z0: zs + 0.01,
            z1: zs + 0.01 + 0.12_f64.min(z1 - zs - 0.02),
        };
        // A cash drawer behind the door, under its own front panel.
        drawer(
            &mut o,
            "link_0",
            opening,
            front + 0.02,
            depth - 0.02,
            0.06,
            depth * 0.5,
            Grip::None,
        );
    }
    o
}
