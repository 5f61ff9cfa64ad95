//! Tables, laptops, boxes, buckets and faucets. Structure follows the PartNet-Mobility
//! corpus's categories (`scripts/structure_table.py`): a table is a top on legs with drawers
//! under it (or a drawer pedestal, caster wheels that swivel and roll, drop leaves); a laptop
//! a base and a lid on a hinge; a box a body with one lid, two half lids or four flaps, a
//! latch on some lids (a second tree level); a bucket a round body and its bail; a faucet a
//! spout (turning on some) and one or two handles.

use rand::Rng;

use super::fronts::{drawer, open_box, Grip, Opening};
use super::{Mesh, Object, GAP};

pub(super) fn table<R: Rng>(rng: &mut R) -> Object {
    let (w, d, h) = (
        rng.random_range(0.8..1.6),
        rng.random_range(0.5..0.85),
        rng.random_range(0.65..0.78),
    );
    let tt = rng.random_range(0.025..0.045);
    let lw = rng.random_range(0.04..0.06);
    let inset = rng.random_range(0.03..0.08);
    let variant = rng.random_range(0..20u8);
    let (aprons, pedestal, casters, leaves) = match variant {
        0..=10 => (true, false, false, false),
        11..=14 => (rng.random_bool(0.5), true, false, false),
        15..=17 => (rng.random_bool(0.5), false, true, false),
        _ => (false, false, false, true),
    };
    // The fixed top (the middle of a drop-leaf table).
    let top_w = if leaves { w * rng.random_range(0.45..0.6) } else { w };
    let caster_h = if casters { rng.random_range(0.07..0.1) } else { 0.0 };
    let (lx, ly) = (top_w / 2.0 - inset - lw / 2.0, d / 2.0 - inset - lw / 2.0);
    let under = h - tt;
    let mut body = Mesh::default();
    body.cuboid([-top_w / 2.0, -d / 2.0, under], [top_w / 2.0, d / 2.0, h]);
    let pedestal_w = rng.random_range(0.35..0.45_f64).min(0.4 * top_w);
    // The legs, or on a desk the two on the left and the pedestal on the right.
    for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        if pedestal && sx > 0.0 {
            continue;
        }
        let (x, y) = (sx * lx, sy * ly);
        body.cuboid(
            [x - lw / 2.0, y - lw / 2.0, caster_h],
            [x + lw / 2.0, y + lw / 2.0, under],
        );
    }
    let t = 0.016;
    let (front, back) = (-(d / 2.0 - inset), d / 2.0 - inset);
    let depth = back - t - front;
    let mut cells: Vec<Opening> = Vec::new();
    let mut right = lx - lw / 2.0;
    if pedestal {
        // A stack of two to four drawers from the floor to the top, on the right.
        let (px0, px1) = (lx + lw / 2.0 - pedestal_w, lx + lw / 2.0);
        let ph = under;
        let mut m = Mesh::default();
        open_box(&mut m, pedestal_w, back - front, ph + t, t, 0.0);
        let centre = (px0 + px1) / 2.0;
        let shift = |v: [f64; 3]| [v[0] + centre, v[1] + (front + back) / 2.0, v[2]];
        for v in &mut m.vertices {
            *v = shift(*v);
        }
        let rows = rng.random_range(2..=4usize);
        let ch = (ph - 2.0 * t - (rows - 1) as f64 * t) / rows as f64;
        for r in 0..rows {
            let z0 = t + r as f64 * (ch + t);
            if r > 0 {
                m.cuboid([px0 + t, front, z0 - t], [px1 - t, back - t, z0]);
            }
            cells.push(Opening {
                x0: px0 + t,
                x1: px1 - t,
                z0,
                z1: z0 + ch,
            });
        }
        append_mesh(&mut body, &m);
        right = px0;
    }
    if aprons {
        // An apron box under the top between the legs, one to three drawers across it.
        let (xa0, xa1) = (-lx + lw / 2.0, right);
        let ah = rng.random_range(0.1..0.16);
        let za = under - ah;
        body.cuboid([xa0, front, za], [xa1, back, za + t])
            .cuboid([xa0, back - t, za + t], [xa1, back, under]);
        let cols = rng.random_range(1..=3usize).min(((xa1 - xa0) / 0.35) as usize).max(1);
        let cw = (xa1 - xa0 - (cols + 1) as f64 * t) / cols as f64;
        for c in 0..=cols {
            let x = xa0 + c as f64 * (cw + t);
            body.cuboid([x, front, za + t], [x + t, back - t, under]);
        }
        for c in 0..cols {
            let x0 = xa0 + t + c as f64 * (cw + t);
            cells.push(Opening {
                x0,
                x1: x0 + cw,
                z0: za + t,
                z1: under,
            });
        }
    }
    let mut o = Object::new(body);
    let grip = Grip::random(rng);
    for cell in cells {
        let travel = depth * rng.random_range(0.55..0.85);
        drawer(
            &mut o,
            "link_0",
            cell,
            front,
            depth,
            0.7 * (cell.z1 - cell.z0),
            travel,
            grip,
        );
    }
    if casters {
        let rw = (caster_h - 2.0 * GAP - 0.006) / 2.0;
        let ww = 0.02;
        let trail = 0.012;
        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
            let mut fork = Mesh::default();
            fork.cuboid([-0.02, -0.02, -0.006], [0.02, 0.02, 0.0]);
            for side in [-1.0, 1.0] {
                let x = side * (ww / 2.0 + GAP);
                let (xa, xb) = if side < 0.0 { (x - 0.003, x) } else { (x, x + 0.003) };
                fork.cuboid(
                    [xa, trail - 0.5 * rw, -0.006 - GAP - rw],
                    [xb, trail + 0.5 * rw, -0.006],
                );
            }
            let swivel = o.child(
                "continuous",
                "link_0",
                Some(fork),
                [sx * lx, sy * ly, caster_h - GAP],
                [0.0; 3],
                [0.0, 0.0, 1.0],
                None,
            );
            let mut wheel = Mesh::default();
            wheel.cylinder_x(0.0, 0.0, rw, -ww / 2.0, ww / 2.0);
            o.child(
                "continuous",
                &swivel,
                Some(wheel),
                [0.0, trail, -0.006 - GAP - rw],
                [0.0; 3],
                [1.0, 0.0, 0.0],
                None,
            );
        }
    }
    if leaves {
        // Leaves hinged under the top's side edges, folding down outside the legs.
        let leaf_w = (w - top_w) / 2.0;
        for side in [-1.0, 1.0] {
            let x_hinge = side * (top_w / 2.0 + GAP);
            let mut m = Mesh::default();
            let (xa, xb) = if side < 0.0 {
                (x_hinge - leaf_w, x_hinge)
            } else {
                (x_hinge, x_hinge + leaf_w)
            };
            m.cuboid([xa, -d / 2.0, under], [xb, d / 2.0, h]);
            let pivot = [x_hinge, 0.0, under];
            o.child(
                "revolute",
                "link_0",
                Some(m.relative_to(pivot)),
                pivot,
                [0.0; 3],
                [0.0, side, 0.0],
                Some((0.0, rng.random_range(1.3..1.55))),
            );
        }
    }
    o
}

fn append_mesh(to: &mut Mesh, from: &Mesh) {
    let base = to.vertices.len() as u32;
    to.vertices.extend_from_slice(&from.vertices);
    to.triangles
        .extend(from.triangles.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
}

pub(super) fn laptop<R: Rng>(rng: &mut R) -> Object {
    let (w, d, bh) = (
        rng.random_range(0.28..0.4),
        rng.random_range(0.19..0.27),
        rng.random_range(0.012..0.022),
    );
    let mut base = Mesh::default();
    base.bevelled_box([-w / 2.0, -d / 2.0, 0.0], [w / 2.0, d / 2.0, bh], 0, 0.004);
    // Key caps over the back two thirds, a touchpad in front of them.
    let (rows, cols) = (5, 13);
    let (kx0, kx1, ky0, ky1) = (-0.45 * w, 0.45 * w, -0.05 * d, 0.42 * d);
    let (px, py) = ((kx1 - kx0) / cols as f64, (ky1 - ky0) / rows as f64);
    for r in 0..rows {
        for c in 0..cols {
            let (x, y) = (kx0 + (c as f64 + 0.5) * px, ky0 + (r as f64 + 0.5) * py);
            base.cuboid(
                [x - 0.4 * px, y - 0.4 * py, bh - 0.0005],
                [x + 0.4 * px, y + 0.4 * py, bh + 0.001],
            );
        }
    }
    base.cuboid([-0.15 * w, -0.45 * d, bh - 0.0005], [0.15 * w, -0.12 * d, bh + 0.0005]);
    let mut o = Object::new(base);
    // The lid rests closed, hinged at the back edge, and opens about -x.
    let lt = rng.random_range(0.005..0.009);
    let z = bh + GAP;
    let mut lid = Mesh::default();
    lid.bevelled_box([-w / 2.0, -d / 2.0, z], [w / 2.0, d / 2.0, z + lt], 0, 0.003)
        .cuboid([-0.45 * w, -d / 2.0 + 0.015, z - 0.0005], [0.45 * w, d / 2.0 - 0.02, z]);
    let pivot = [0.0, d / 2.0, z];
    o.child(
        "revolute",
        "link_0",
        Some(lid.relative_to(pivot)),
        pivot,
        [0.0; 3],
        [-1.0, 0.0, 0.0],
        Some((0.0, rng.random_range(1.9..2.4))),
    );
    o
}

pub(super) fn storage_box<R: Rng>(rng: &mut R) -> Object {
    let round = rng.random_bool(0.15);
    let (w, d, h) = (
        rng.random_range(0.12..0.6_f64),
        rng.random_range(0.1..0.45),
        rng.random_range(0.06..0.4),
    );
    let t = rng.random_range(0.004..0.012);
    let mut body = Mesh::default();
    if round {
        let r = w.min(d) / 2.0;
        body.wall_z(0.0, 0.0, r, r, 0.0, h)
            .wall_z(0.0, 0.0, r - t, r - t, t, h)
            .ring_z(0.0, 0.0, r - t, r, h)
            .ring_z(0.0, 0.0, 0.0, r, 0.0)
            .ring_z(0.0, 0.0, 0.0, r - t, t);
        let mut o = Object::new(body);
        let mut lid = Mesh::default();
        lid.cylinder_z(0.0, 0.0, r, h + GAP, h + GAP + 1.5 * t);
        let pivot = [0.0, r, h + GAP];
        o.child(
            "revolute",
            "link_0",
            Some(lid.relative_to(pivot)),
            pivot,
            [0.0; 3],
            [-1.0, 0.0, 0.0],
            Some((0.0, rng.random_range(1.6..2.5))),
        );
        return o;
    }
    let (x, y) = (w / 2.0, d / 2.0);
    body.cuboid([-x, -y, 0.0], [x, y, t])
        .cuboid([-x, -y, t], [-x + t, y, h])
        .cuboid([x - t, -y, t], [x, y, h])
        .cuboid([-x + t, -y, t], [x - t, -y + t, h])
        .cuboid([-x + t, y - t, t], [x - t, y, h]);
    let mut o = Object::new(body);
    let lt = 1.5 * t;
    match rng.random_range(0..20u8) {
        // One lid hinged at the back, a latch on some.
        0..=9 => {
            let z = h + GAP;
            let mut lid = Mesh::default();
            lid.cuboid([-x, -y, z], [x, y, z + lt]);
            let pivot = [0.0, y, z];
            let link = o.child(
                "revolute",
                "link_0",
                Some(lid.relative_to(pivot)),
                pivot,
                [0.0; 3],
                [-1.0, 0.0, 0.0],
                Some((0.0, rng.random_range(1.6..2.5))),
            );
            if rng.random_bool(0.15) {
                // A clasp hanging from the lid's front edge in front of the wall, swinging out.
                let lw = (0.2 * w).clamp(0.02, 0.05);
                let drop = (0.3 * h).min(0.05);
                let at = [0.0, -y - GAP, z];
                let mut m = Mesh::default();
                m.cuboid([-lw / 2.0, -y - GAP - 0.004, z - drop], [lw / 2.0, -y - GAP, z + 0.001])
                    .rod([-lw / 2.0, -y - GAP - 0.002, z], [lw / 2.0, -y - GAP - 0.002, z], 0.003);
                o.child(
                    "revolute",
                    &link,
                    Some(m.relative_to(at)),
                    super::fronts::sub(at, pivot),
                    [0.0; 3],
                    [-1.0, 0.0, 0.0],
                    Some((0.0, 1.4)),
                );
            }
        }
        // Two half lids hinged at the left and right edges, meeting in the middle.
        10..=14 => {
            let z = h + GAP;
            for side in [-1.0, 1.0] {
                let mut lid = Mesh::default();
                let (xa, xb) = if side < 0.0 { (-x, -GAP) } else { (GAP, x) };
                lid.cuboid([xa, -y, z], [xb, y, z + lt]);
                let pivot = [side * x, 0.0, z];
                o.child(
                    "revolute",
                    "link_0",
                    Some(lid.relative_to(pivot)),
                    pivot,
                    [0.0; 3],
                    [0.0, side, 0.0],
                    Some((0.0, rng.random_range(1.6..2.5))),
                );
            }
        }
        // Four flaps standing up from the walls, folding outward.
        _ => {
            let z = h + GAP;
            let c = t + GAP;
            // (pivot on the wall's outer top edge, flap as a continuation of the wall, axis)
            let flaps = [
                (
                    [0.0, -y, z],
                    [-x + c, -y, z],
                    [x - c, -y + t, z + 0.8 * y],
                    [1.0, 0.0, 0.0],
                ),
                (
                    [0.0, y, z],
                    [-x + c, y - t, z],
                    [x - c, y, z + 0.8 * y],
                    [-1.0, 0.0, 0.0],
                ),
                (
                    [-x, 0.0, z],
                    [-x, -y + c, z],
                    [-x + t, y - c, z + 0.8 * x],
                    [0.0, -1.0, 0.0],
                ),
                (
                    [x, 0.0, z],
                    [x - t, -y + c, z],
                    [x, y - c, z + 0.8 * x],
                    [0.0, 1.0, 0.0],
                ),
            ];
            for (pivot, lo, hi, axis) in flaps {
                let mut m = Mesh::default();
                m.cuboid(lo, hi);
                o.child(
                    "revolute",
                    "link_0",
                    Some(m.relative_to(pivot)),
                    pivot,
                    [0.0; 3],
                    axis,
                    Some((0.0, rng.random_range(1.6..2.6))),
                );
            }
        }
    }
    o
}

pub(super) fn bucket<R: Rng>(rng: &mut R) -> Object {
    let r0 = rng.random_range(0.09..0.15);
    let r1 = r0 * rng.random_range(1.05..1.35);
    let h = rng.random_range(0.15..0.35);
    let t = 0.004;
    let mut body = Mesh::default();
    body.wall_z(0.0, 0.0, r0, r1, 0.0, h)
        .wall_z(0.0, 0.0, r0 - t, r1 - t, t, h)
        .ring_z(0.0, 0.0, r1 - t, r1, h)
        .ring_z(0.0, 0.0, 0.0, r0, 0.0)
        .ring_z(0.0, 0.0, 0.0, r0 - t, t);
    // The bail turns about x through two ears just below the rim.
    let zp = h - rng.random_range(0.015..0.04);
    let rr = 0.004;
    let radius = r1 + 0.02;
    for side in [-1.0, 1.0] {
        let r_at = r0 + (r1 - r0) * zp / h;
        let (xa, xb) = (side * (r_at - 0.002), side * (radius - rr - GAP));
        body.cuboid([xa.min(xb), -0.012, zp - 0.015], [xa.max(xb), 0.012, zp + 0.015]);
    }
    let mut o = Object::new(body);
    let mut bail = Mesh::default();
    let segments = 12;
    let arc = |k: usize| {
        let a = std::f64::consts::PI * k as f64 / segments as f64;
        [radius * a.cos(), 0.0, radius * a.sin()]
    };
    for k in 0..segments {
        bail.rod(arc(k), arc(k + 1), rr);
    }
    // A grip over the top of the arc.
    bail.rod([-0.05, 0.0, radius], [0.05, 0.0, radius], 0.011);
    let limit = rng.random_range(1.2..1.45);
    o.child(
        "revolute",
        "link_0",
        Some(bail),
        [0.0, 0.0, zp],
        [0.0; 3],
        [1.0, 0.0, 0.0],
        Some((-limit, limit)),
    );
    o
}

pub(super) fn faucet<R: Rng>(rng: &mut R) -> Object {
    let rc = rng.random_range(0.015..0.025);
    let hc = rng.random_range(0.12..0.3);
    let two_handles = rng.random_bool(0.4);
    let spread = rng.random_range(0.08..0.11);
    let mut base = Mesh::default();
    if two_handles {
        base.bevelled_box([-spread - 0.03, -0.03, 0.0], [spread + 0.03, 0.03, 0.012], 0, 0.008);
        for side in [-1.0, 1.0] {
            base.cylinder_z(side * spread, 0.0, 0.016, 0.012, 0.05);
        }
    } else {
        base.cylinder_z(0.0, 0.0, rng.random_range(0.03..0.045), 0.0, 0.012);
    }
    base.cylinder_z(0.0, 0.0, rc, 0.012, hc);
    // The spout: a gooseneck rising from the column's top (widespread faucets, whose handles
    // stand apart), or an arm leaving the column `zs` high, forward (-y).
    let gooseneck = two_handles && rng.random_bool(0.6);
    let reach = rng.random_range(0.12..0.22);
    let rs = 0.7 * rc;
    let mut spout = Mesh::default();
    let zs;
    if gooseneck {
        zs = hc;
        let rise = rng.random_range(0.05..0.12);
        let n = 8;
        let point = |k: usize| {
            let a = std::f64::consts::PI * k as f64 / n as f64;
            [0.0, -(reach / 2.0) * (1.0 - a.cos()), hc + rise * a.sin()]
        };
        let mut prev = [0.0, 0.0, hc - 0.01];
        for k in 0..=n {
            spout.rod(prev, point(k), rs);
            prev = point(k);
        }
        spout.rod(prev, [prev[0], prev[1], prev[2] - 0.04], rs);
    } else {
        let low = if two_handles { 0.11 } else { 0.0 };
        zs = (rng.random_range(0.45..0.75) * hc).min(hc - 0.03).max(low);
        spout
            .rod([0.0, 0.0, zs], [0.0, -reach, zs], rs)
            .rod([0.0, -reach, zs], [0.0, -reach, zs - 0.03], rs);
    }
    let swivel = rng.random_bool(0.4) && !gooseneck;
    let mut o;
    if swivel {
        // A sleeve round the column carries the spout, turning about z.
        let (ri, ro) = (rc + GAP, rc + GAP + 0.006);
        spout
            .wall_z(0.0, 0.0, ri, ri, zs - 0.02, zs + 0.02)
            .wall_z(0.0, 0.0, ro, ro, zs - 0.02, zs + 0.02)
            .ring_z(0.0, 0.0, ri, ro, zs - 0.02)
            .ring_z(0.0, 0.0, ri, ro, zs + 0.02);
        o = Object::new(base);
        let at = [0.0, 0.0, zs];
        let limit = rng.random_range(0.8..1.6);
        o.child(
            "revolute",
            "link_0",
            Some(spout.relative_to(at)),
            at,
            [0.0; 3],
            [0.0, 0.0, 1.0],
            Some((-limit, limit)),
        );
    } else {
        let mut body = base;
        append_mesh(&mut body, &spout);
        o = Object::new(body);
    }
    if two_handles {
        // A handle on each riser, a quarter turn (or free) about z.
        let quarter = rng.random_bool(0.6);
        let cross = rng.random_bool(0.5);
        for side in [-1.0, 1.0] {
            let at = [side * spread, 0.0, 0.05];
            let mut m = Mesh::default();
            m.cylinder_z(0.0, 0.0, 0.012, -0.002, 0.03);
            let arm = (spread - rc - 0.02).min(0.04);
            if cross {
                m.rod([-arm, 0.0, 0.024], [arm, 0.0, 0.024], 0.005)
                    .rod([0.0, -arm, 0.024], [0.0, arm, 0.024], 0.005);
            } else {
                m.rod([0.0, 0.0, 0.024], [0.0, arm, 0.024], 0.006);
            }
            let (kind, limits) = if quarter {
                ("revolute", Some((0.0, std::f64::consts::FRAC_PI_2)))
            } else {
                ("continuous", None)
            };
            o.child(kind, "link_0", Some(m), at, [0.0; 3], [0.0, 0.0, 1.0], limits);
        }
    } else {
        // A lever on top of the column, lifting about x (on a barrel turning about its own
        // axis) or swinging about z (on a round cap): either way its hub never sweeps into the
        // column it stands on.
        let len = rng.random_range(0.06..0.11);
        let mut m = Mesh::default();
        let lift = rng.random_bool(0.6);
        let (at, axis, limits) = if lift {
            let r = 0.6 * rc;
            m.cylinder_x(0.0, 0.0, r, -0.8 * rc, 0.8 * rc)
                .rod([0.0, 0.0, 0.0], [0.0, len, 0.3 * len], 0.006);
            (
                [0.0, 0.0, hc + GAP + r],
                [1.0, 0.0, 0.0],
                (0.0, rng.random_range(0.5..0.9)),
            )
        } else {
            m.cylinder_z(0.0, 0.0, 0.9 * rc, 0.0, 0.025)
                .rod([0.0, 0.0, 0.02], [0.0, len, 0.035], 0.006);
            ([0.0, 0.0, hc + GAP], [0.0, 0.0, 1.0], (-1.2, 1.2))
        };
        o.child("revolute", "link_0", Some(m), at, [0.0; 3], axis, Some(limits));
    }
    o
}
