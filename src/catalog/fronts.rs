//! What opens the front of a box-shaped body (the front faces -y): the hollow body, doors
//! hinged on any edge with bar or bevelled grips, drawers, knobs and push buttons. The
//! appliances, safes and tables are built from them, in body coordinates (metres, z up).

use rand::Rng;

use super::{Mesh, Object, GAP};

/// A rectangle of the front plane (x from `x0` to `x1`, z from `z0` to `z1`) that a door or a
/// drawer closes.
#[derive(Clone, Copy)]
pub(super) struct Opening {
    pub x0: f64,
    pub x1: f64,
    pub z0: f64,
    pub z1: f64,
}

impl Opening {
    fn xc(&self) -> f64 {
        (self.x0 + self.x1) / 2.0
    }
    fn zc(&self) -> f64 {
        (self.z0 + self.z1) / 2.0
    }
}

#[derive(Clone, Copy, PartialEq)]
pub(super) enum Hinge {
    Left,
    Right,
    Bottom,
}

#[derive(Clone, Copy)]
pub(super) enum Grip {
    /// A round bar on two standoffs.
    Bar,
    /// A bevelled bar flat on the face.
    Bevelled,
    /// Nothing to hold (a push-to-open door, or a grip recessed into the panel).
    None,
}

impl Grip {
    pub fn random<R: Rng>(rng: &mut R) -> Self {
        match rng.random_range(0..10u8) {
            0..=4 => Grip::Bar,
            5..=8 => Grip::Bevelled,
            _ => Grip::None,
        }
    }
}

/// A hollow box `w` x `d` x `h` from z = `z0`, open at the front: sides, bottom, top and back
/// panels of thickness `t`, centred on x = 0 and y = 0.
pub(super) fn open_box(m: &mut Mesh, w: f64, d: f64, h: f64, t: f64, z0: f64) {
    let (x, y) = (w / 2.0, d / 2.0);
    m.cuboid([-x, -y, z0], [-x + t, y, z0 + h])
        .cuboid([x - t, -y, z0], [x, y, z0 + h])
        .cuboid([-x + t, -y, z0], [x - t, y, z0 + t])
        .cuboid([-x + t, -y, z0 + h - t], [x - t, y, z0 + h])
        .cuboid([-x + t, y - t, z0 + t], [x - t, y, z0 + h - t]);
}

/// A grip of `length` along x (`vertical` false) or z, centred at (`x`, `z`) on a face at
/// y = `y_face` whose outside is -y.
pub(super) fn grip_mesh(m: &mut Mesh, grip: Grip, x: f64, z: f64, y_face: f64, length: f64, vertical: bool) {
    let half = length / 2.0;
    let along = |s: f64, y: f64| if vertical { [x, y, z + s] } else { [x + s, y, z] };
    match grip {
        Grip::Bar => {
            let standoff = 0.035;
            let y_bar = y_face - standoff;
            for s in [-half + 0.012, half - 0.012] {
                m.rod(along(s, y_face + 0.002), along(s, y_bar), 0.006);
            }
            m.rod(along(-half, y_bar), along(half, y_bar), 0.011);
        }
        Grip::Bevelled => {
            let (lo, hi) = if vertical {
                (
                    [x - 0.012, y_face - 0.024, z - half],
                    [x + 0.012, y_face + 0.002, z + half],
                )
            } else {
                (
                    [x - half, y_face - 0.024, z - 0.012],
                    [x + half, y_face + 0.002, z + 0.012],
                )
            };
            m.bevelled_box(lo, hi, if vertical { 2 } else { 0 }, 0.007);
        }
        Grip::None => {}
    }
}

/// A door `ft` thick closing `opening` just in front of the plane y = `front`, hinged on
/// `hinge` and opening up to `upper` rad, with its grip on the edge away from the hinge.
/// Returns the door's link and its pivot (the link's origin, body coordinates). The hinge
/// line is on the door's back face: past about 100 degrees the door's edge would meet the
/// body's side, so a door opening wider is hinged on its front face (`wide_door`).
#[allow(clippy::too_many_arguments)]
pub(super) fn door(
    o: &mut Object,
    parent: (&str, [f64; 3]),
    opening: Opening,
    front: f64,
    ft: f64,
    hinge: Hinge,
    upper: f64,
    grip: Grip,
) -> (String, [f64; 3]) {
    door_hinged_at(o, parent, opening, front, ft, hinge, upper, grip, front - GAP)
}

/// A door as `door`, hinged on the line of its front face so that it swings clear of the
/// body up to a half turn (kitchen units' doors open to 180 degrees).
#[allow(clippy::too_many_arguments)]
pub(super) fn wide_door(
    o: &mut Object,
    parent: (&str, [f64; 3]),
    opening: Opening,
    front: f64,
    ft: f64,
    hinge: Hinge,
    upper: f64,
    grip: Grip,
) -> (String, [f64; 3]) {
    door_hinged_at(o, parent, opening, front, ft, hinge, upper, grip, front - GAP - ft)
}

#[allow(clippy::too_many_arguments)]
fn door_hinged_at(
    o: &mut Object,
    parent: (&str, [f64; 3]),
    opening: Opening,
    front: f64,
    ft: f64,
    hinge: Hinge,
    upper: f64,
    grip: Grip,
    pivot_y: f64,
) -> (String, [f64; 3]) {
    let Opening { x0, x1, z0, z1 } = opening;
    let (xc, zc) = (opening.xc(), opening.zc());
    let (pivot, axis) = match hinge {
        Hinge::Left => ([x0 + GAP, pivot_y, zc], [0.0, 0.0, -1.0]),
        Hinge::Right => ([x1 - GAP, pivot_y, zc], [0.0, 0.0, 1.0]),
        Hinge::Bottom => ([xc, pivot_y, z0 + GAP], [1.0, 0.0, 0.0]),
    };
    let mut m = Mesh::default();
    m.cuboid(
        [x0 + GAP, front - GAP - ft, z0 + GAP],
        [x1 - GAP, front - GAP, z1 - GAP],
    );
    let y_face = front - GAP - ft;
    let (w, h) = (x1 - x0, z1 - z0);
    let inset = 0.05_f64.min(0.15 * w.min(h));
    let (gx, gz, vertical, length) = match hinge {
        Hinge::Left => (x1 - inset, zc, true, (0.4 * h).min(0.5)),
        Hinge::Right => (x0 + inset, zc, true, (0.4 * h).min(0.5)),
        Hinge::Bottom => (xc, z1 - inset, false, (0.6 * w).min(0.6)),
    };
    grip_mesh(&mut m, grip, gx, gz, y_face, length, vertical);
    let rel = sub(pivot, parent.1);
    let link = o.child(
        "revolute",
        parent.0,
        Some(m.relative_to(pivot)),
        rel,
        [0.0; 3],
        axis,
        Some((0.0, upper)),
    );
    (link, pivot)
}

/// A drawer closing `opening` of a cell `depth` deep behind y = `front`: a front panel with its
/// grip and a tray of height `tray_h` inside the cell, sliding out along -y by up to `travel`.
#[allow(clippy::too_many_arguments)]
pub(super) fn drawer(
    o: &mut Object,
    parent: &str,
    opening: Opening,
    front: f64,
    depth: f64,
    tray_h: f64,
    travel: f64,
    grip: Grip,
) -> String {
    let Opening { x0, x1, z0, z1 } = opening;
    let (xc, zc) = (opening.xc(), opening.zc());
    let ft = 0.016;
    let tray_d = depth - GAP;
    let tray_h = tray_h.min(z1 - z0 - 2.0 * GAP);
    let mut m = Mesh::default();
    drawer_mesh(&mut m, opening, front, ft, tray_d, tray_h, 0.008);
    let length = (0.5 * (x1 - x0)).min(0.3);
    grip_mesh(&mut m, grip, xc, zc, front - GAP - ft, length, false);
    let origin = [xc, front, zc];
    o.child(
        "prismatic",
        parent,
        Some(m.relative_to(origin)),
        origin,
        [0.0; 3],
        [0.0, -1.0, 0.0],
        Some((0.0, travel)),
    )
}

/// A drawer's front panel (`ft` thick, just in front of y = `front`, closing `opening`) and
/// its tray behind it (`tray_d` deep, `tray_h` high, walls `wall` thick), body coordinates.
#[allow(clippy::too_many_arguments)]
pub(super) fn drawer_mesh(m: &mut Mesh, opening: Opening, front: f64, ft: f64, tray_d: f64, tray_h: f64, wall: f64) {
    let Opening { x0, x1, z0, z1 } = opening;
    m.cuboid(
        [x0 + GAP, front - GAP - ft, z0 + GAP],
        [x1 - GAP, front - GAP, z1 - GAP],
    )
    .cuboid(
        [x0 + GAP, front - GAP, z0 + GAP],
        [x1 - GAP, front + tray_d, z0 + GAP + wall],
    )
    .cuboid(
        [x0 + GAP, front - GAP, z0 + GAP],
        [x0 + GAP + wall, front + tray_d, z0 + GAP + tray_h],
    )
    .cuboid(
        [x1 - GAP - wall, front - GAP, z0 + GAP],
        [x1 - GAP, front + tray_d, z0 + GAP + tray_h],
    )
    .cuboid(
        [x0 + GAP, front + tray_d - wall, z0 + GAP],
        [x1 - GAP, front + tray_d, z0 + GAP + tray_h],
    );
}

/// A round knob of `radius` standing `depth` out of the face y = `y_face` at (x, z), turning
/// about -y (continuous, or revolute up to `turn` rad), with a pointer ridge on its face.
#[allow(clippy::too_many_arguments)]
pub(super) fn knob(
    o: &mut Object,
    parent: (&str, [f64; 3]),
    x: f64,
    z: f64,
    y_face: f64,
    radius: f64,
    depth: f64,
    turn: Option<f64>,
) -> String {
    let at = [x, y_face, z];
    let mut m = Mesh::default();
    // The stem sinks 2 mm into the face: in contact by design.
    m.cylinder_y(x, z, radius, y_face - depth, y_face + 0.002).cuboid(
        [x - 0.003, y_face - depth - 0.004, z - 0.2 * radius],
        [x + 0.003, y_face - depth + 0.001, z + 0.9 * radius],
    );
    let (kind, limits) = match turn {
        Some(t) => ("revolute", Some((0.0, t))),
        None => ("continuous", None),
    };
    o.child(
        kind,
        parent.0,
        Some(m.relative_to(at)),
        sub(at, parent.1),
        [0.0; 3],
        [0.0, -1.0, 0.0],
        limits,
    )
}

/// A push button `size` square standing 6 mm out of the face y = `y_face` at (x, z), pressed
/// in along +y by up to `travel`.
#[allow(clippy::too_many_arguments)]
pub(super) fn button(
    o: &mut Object,
    parent: (&str, [f64; 3]),
    x: f64,
    z: f64,
    y_face: f64,
    size: f64,
    travel: f64,
) -> String {
    let at = [x, y_face, z];
    let mut m = Mesh::default();
    m.bevelled_box(
        [x - size / 2.0, y_face - 0.006, z - size / 2.0],
        [x + size / 2.0, y_face + 0.002, z + size / 2.0],
        1,
        0.2 * size,
    );
    o.child(
        "prismatic",
        parent.0,
        Some(m.relative_to(at)),
        sub(at, parent.1),
        [0.0; 3],
        [0.0, 1.0, 0.0],
        Some((0.0, travel)),
    )
}

pub(super) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
