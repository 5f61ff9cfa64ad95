//! Depth-sensor models (pure CPU): clean frames in, simulated sensor frames out; and the fusion
//! of several views into one labelled cloud in the object frame.
//!
//! The Kinect v1 model follows the published simulators (Bohg's render_kinect, Handa's
//! simkinect, Landau's KinectSimulator): projector shadow, grazing-angle dropout, sub-pixel
//! image-plane shift noise with bilinear resampling, disparity d = f b / z with Gaussian
//! disparity noise, quantisation to 1/8 px, the 9x9 window filter over the dot pattern, and
//! depth = f b / d. The disparity noise is sized so that, with the quantisation, the axial
//! depth noise follows Nguyen, Izadi and Lovell (2012): sigma_z = 0.0012 + 0.0019 (z - 0.4)^2 m.
//! `SensorModel` is the seam for other sensors: a new model is a new `SensorKind` and its
//! parameters, not a fork of the pipeline.

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;

use crate::render::{Camera, Frame, Intrinsics, FLOOR, NO_PART};
use crate::scene::LabelledCloud;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum SensorKind {
    /// Microsoft Kinect v1 (structured light), the default.
    Kinect,
    /// Exact depth, for debugging.
    None,
}

/// Every parameter of the sensor, with its default and unit.
#[derive(Debug, Clone, Serialize)]
pub struct SensorModel {
    pub kind: SensorKind,
    /// Default: 640 x 480, fx = fy = 580 px, principal point at the centre.
    pub intrinsics: Intrinsics,
    /// Projector-camera baseline along the camera's +x axis, m. Default: 0.075.
    pub baseline_m: f64,
    /// Valid depth range, m. Default: 0.5 to 4.0.
    pub min_depth_m: f64,
    pub max_depth_m: f64,
    /// Surfaces seen at a larger angle of incidence drop out, degrees. Default: 75.
    pub max_incidence_deg: f64,
    /// Standard deviation of the image-plane shift noise, px. Default: 0.5 (simkinect).
    pub shift_sigma_px: f64,
    /// Disparity quantisation steps per pixel. Default: 8.
    pub subpixel_steps: f64,
    /// Nguyen et al. (2012) axial noise sigma_z = a + b (z - z0)^2: a, b, z0 in m.
    /// Default: 0.0012, 0.0019, 0.4.
    pub nguyen_a_m: f64,
    pub nguyen_b_per_m: f64,
    pub nguyen_z0_m: f64,
    /// Disparity noise is drawn on a grid this many pixels wide (render_kinect). Default: 1.5.
    pub noise_cell_px: f64,
    /// Side of the window filter, px. Default: 9.
    pub window_px: usize,
    /// Fraction of pixels lit by a projector dot (a fixed pseudo-random pattern). Default: 0.35.
    pub dot_density: f64,
    /// A pixel is in the projector's shadow when the projector sees a surface this much nearer
    /// than the pixel's point (m, plus 1% of the depth). Default: 0.004.
    pub shadow_tolerance_m: f64,
}

impl SensorModel {
    pub fn kinect_v1() -> Self {
        Self {
            kind: SensorKind::Kinect,
            intrinsics: Intrinsics::kinect_v1(),
            baseline_m: 0.075,
            min_depth_m: 0.5,
            max_depth_m: 4.0,
            max_incidence_deg: 75.0,
            shift_sigma_px: 0.5,
            subpixel_steps: 8.0,
            nguyen_a_m: 0.0012,
            nguyen_b_per_m: 0.0019,
            nguyen_z0_m: 0.4,
            noise_cell_px: 1.5,
            window_px: 9,
            dot_density: 0.35,
            shadow_tolerance_m: 0.004,
        }
    }

    pub fn of_kind(kind: SensorKind) -> Self {
        Self {
            kind,
            ..Self::kinect_v1()
        }
    }

    /// Nguyen's published axial standard deviation at depth z, m.
    pub fn nguyen_sigma_m(&self, z: f64) -> f64 {
        self.nguyen_a_m + self.nguyen_b_per_m * (z - self.nguyen_z0_m).powi(2)
    }

    fn fb(&self) -> f64 {
        self.intrinsics.fx * self.baseline_m
    }

    /// Whether `simulate` reads the projector's frame (the Kinect's shadows); a sensor that does
    /// not needs no projector views rendered.
    pub fn uses_projector(&self) -> bool {
        match self.kind {
            SensorKind::Kinect => true,
            SensorKind::None => false,
        }
    }

    /// The projector as a camera: the sensor camera moved by the baseline along its x axis.
    pub fn projector(&self, camera: &Camera) -> Camera {
        camera.shifted_x(self.baseline_m)
    }

    /// Turns a clean frame (and the projector's clean frame, for shadows) into a sensor frame.
    pub fn simulate<R: Rng>(&self, clean: &Frame, projector: &Frame, rng: &mut R) -> Frame {
        match self.kind {
            SensorKind::None => clean.clone(),
            SensorKind::Kinect => self.kinect(clean, projector, rng, Region::Frame),
        }
    }

    /// [`simulate`](Self::simulate) for the part of the frame its reader needs: with
    /// [`Region::Object`], every pixel that shows the object, or could in `simulate`'s frame, is
    /// bit for bit what `simulate` gives with the same generator, and the rest of the frame
    /// (floor far from the object) may be left empty, unsimulated.
    pub fn simulate_region<R: Rng>(&self, clean: &Frame, projector: &Frame, rng: &mut R, region: Region) -> Frame {
        match self.kind {
            SensorKind::None => clean.clone(),
            SensorKind::Kinect => self.kinect(clean, projector, rng, region),
        }
    }

    fn kinect<R: Rng>(&self, clean: &Frame, projector: &Frame, rng: &mut R, region: Region) -> Frame {
        let k = self.intrinsics;
        let (w, h) = (clean.width as usize, clean.height as usize);
        let at = |i: usize, j: usize| j * w + i;
        // The rays' x and y per column and row (`Intrinsics::ray`'s own arithmetic, so the
        // points are bit for bit what it gives).
        let ray_x: Vec<f64> = (0..w).map(|i| k.ray(i as u32, 0).x).collect();
        let ray_y: Vec<f64> = (0..h).map(|j| k.ray(0, j as u32).y).collect();
        let point = |i: usize, j: usize| -> [f64; 3] {
            let z = clean.depth_m[at(i, j)] as f64;
            [ray_x[i] * z, ray_y[j] * z, z]
        };
        // The generator's draws, in the order they have always been made: the disparity noise
        // on its coarse grid, then each pixel's image-plane shift, row by row.
        let (gw, gh) = (
            (w as f64 / self.noise_cell_px).ceil() as usize + 1,
            (h as f64 / self.noise_cell_px).ceil() as usize + 1,
        );
        let field: Vec<f64> = (0..gw * gh).map(|_| StandardNormal.sample(rng)).collect();
        let mut largest_shift_px = 0.0f64;
        let shifts: Vec<[f64; 2]> = (0..w * h)
            .map(|_| {
                let (sx, sy): (f64, f64) = (StandardNormal.sample(rng), StandardNormal.sample(rng));
                let shift = [self.shift_sigma_px * sx, self.shift_sigma_px * sy];
                largest_shift_px = largest_shift_px.max(shift[0].abs().max(shift[1].abs()));
                shift
            })
            .collect();
        let r = self.window_px / 2;
        // Which pixels each step must compute (see `Region`).
        let boxes = match region {
            // The window sums below are exact only on a power-of-two disparity lattice; on
            // another the whole frame is simulated, so that no pixel can differ.
            Region::Object if self.subpixel_steps.log2().fract() == 0.0 => {
                let reach = largest_shift_px.ceil() as usize + 1;
                StepBoxes::around_object(clean, reach, r, w, h)
            }
            _ => StepBoxes::whole(w, h),
        };
        // 1. Lit and not grazing: the pixels the sensor can measure at all, each with its clean
        //    disparity (computed once a pixel, not once per resampling corner); NaN elsewhere.
        let fb = self.fb();
        let cos_limit = self.max_incidence_deg.to_radians().cos();
        let mut valid_d = vec![f64::NAN; w * h];
        for j in boxes.valid.y0..boxes.valid.y1 {
            for i in boxes.valid.x0..boxes.valid.x1 {
                let z = clean.depth_m[at(i, j)] as f64;
                if z <= 0.0 {
                    continue;
                }
                let p = point(i, j);
                // Projector shadow: the projector, at +baseline, must see this point first.
                let q = [p[0] - self.baseline_m, p[1], p[2]];
                let (u, v) = (k.fx * q[0] / q[2] + k.cx - 0.5, k.fy * q[1] / q[2] + k.cy - 0.5);
                if u < 0.0 || v < 0.0 || u >= (w - 1) as f64 || v >= (h - 1) as f64 {
                    continue;
                }
                // u, v >= 0 here, so truncation is the floor (without a libm call a pixel).
                let (u0, v0) = (u as usize, v as usize);
                let mut farthest = 0.0f64;
                for (du, dv) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let zp = projector.depth_m[at(u0 + du, v0 + dv)] as f64;
                    farthest = farthest.max(if zp > 0.0 { zp } else { f64::MAX });
                }
                if farthest < q[2] - self.shadow_tolerance_m - 0.01 * q[2] {
                    continue;
                }
                // Grazing: normal from neighbouring points on the same surface.
                let (ia, ib) = if i + 1 < w { (i, i + 1) } else { (i - 1, i) };
                let (ja, jb) = if j + 1 < h { (j, j + 1) } else { (j - 1, j) };
                if clean.depth_m[at(ib, j)] <= 0.0
                    || clean.depth_m[at(ia, j)] <= 0.0
                    || clean.depth_m[at(i, jb)] <= 0.0
                    || clean.depth_m[at(i, ja)] <= 0.0
                {
                    continue;
                }
                let (px0, px1, py0, py1) = (point(ia, j), point(ib, j), point(i, ja), point(i, jb));
                let dx = [px1[0] - px0[0], px1[1] - px0[1], px1[2] - px0[2]];
                let dy = [py1[0] - py0[0], py1[1] - py0[1], py1[2] - py0[2]];
                let n = [
                    dx[1] * dy[2] - dx[2] * dy[1],
                    dx[2] * dy[0] - dx[0] * dy[2],
                    dx[0] * dy[1] - dx[1] * dy[0],
                ];
                let (nn2, pn2) = (
                    n[0] * n[0] + n[1] * n[1] + n[2] * n[2],
                    p[0] * p[0] + p[1] * p[1] + p[2] * p[2],
                );
                let np = n[0] * p[0] + n[1] * p[1] + n[2] * p[2];
                if nn2 <= 0.0 || grazing(np, nn2, pn2, cos_limit) {
                    continue;
                }
                valid_d[at(i, j)] = fb / z;
            }
        }
        // 2. Disparity with image-plane shift noise (bilinear where all four samples are valid,
        //    else the nearest), Nguyen-sized disparity noise on a coarse grid, 1/8-px lattice.
        let step = 1.0 / self.subpixel_steps;
        let mut disparity = vec![0.0f64; w * h];
        let mut label = vec![NO_PART; w * h];
        for j in boxes.disparity.y0..boxes.disparity.y1 {
            for i in boxes.disparity.x0..boxes.disparity.x1 {
                let [shift_x, shift_y] = shifts[at(i, j)];
                let (x, y) = (i as f64 + shift_x, j as f64 + shift_y);
                if x < 0.0 || y < 0.0 || x > (w - 1) as f64 || y > (h - 1) as f64 {
                    continue;
                }
                let (x0, y0) = (x as usize, y as usize);
                let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
                let (fx, fy) = (x - x0 as f64, y - y0 as f64);
                // The nearest sample without a branch: `fx < 0.5` is a coin toss a pixel.
                let nearest = at(
                    x0 + (fx >= 0.5) as usize * (x1 - x0),
                    y0 + (fy >= 0.5) as usize * (y1 - y0),
                );
                let corners = [at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1)];
                let dv = corners.map(|c| valid_d[c]);
                let d = if dv.iter().all(|d| !d.is_nan()) {
                    (dv[0] * (1.0 - fx) + dv[1] * fx) * (1.0 - fy) + (dv[2] * (1.0 - fx) + dv[3] * fx) * fy
                } else if !valid_d[nearest].is_nan() {
                    valid_d[nearest]
                } else {
                    continue;
                };
                let z = fb / d;
                let sigma_d = fb * self.nguyen_sigma_m(z) / (z * z);
                // The 1/8-px rounding adds step^2/12 of variance; the Gaussian supplies the rest.
                let sigma_noise = (sigma_d * sigma_d - step * step / 12.0).max(0.0).sqrt();
                let g = field[(y / self.noise_cell_px) as usize * gw + (x / self.noise_cell_px) as usize];
                disparity[at(i, j)] = round_half_away((d + sigma_noise * g) / step) * step;
                label[at(i, j)] = clean.part[nearest];
            }
        }
        // 3. The 9x9 window filter over the dot pattern (simkinect's filterDisp): a dot pixel
        //    keeps its disparity when enough of the window's dots are valid and agree with the
        //    window mean, and fills its neighbours within 3 px.
        let mut out = Frame::empty(clean.width, clean.height);
        // Each pixel's nearest filling dot so far, as its squared distance (255: none). The
        // fill's weight 1 / (1 + r^2) falls with r^2, so a nearer dot is a heavier one.
        let mut fill_r2 = vec![u8::MAX; w * h];
        let pattern = DotPattern::of(w, h, self.dot_density);
        // Summed-area tables of the valid (lit) dots and their disparities over the disparity
        // box, which holds every window the filter reads, with the box's corner as origin; the
        // dots' own table is the pattern's. Counts are integers and disparities multiples of a
        // power-of-two step (or the box is the whole frame), so every window sum is exact and
        // the same from either origin. Beside them, each box pixel's disparity where it is a lit
        // dot, else infinity: the window's inlier test then needs no branch (infinity is never
        // within the tolerance).
        let b = boxes.disparity;
        let (bw, bh) = (b.x1.saturating_sub(b.x0), b.y1.saturating_sub(b.y0));
        let iw = bw + 1;
        let (mut n_valid, mut d_sum) = (vec![0u32; iw * (bh + 1)], vec![0f64; iw * (bh + 1)]);
        let mut lit_d = vec![f64::INFINITY; bw * bh];
        for j in 0..bh {
            for i in 0..bw {
                let c = at(b.x0 + i, b.y0 + j);
                let d = disparity[c];
                let lit = pattern.dots[c] && d > 0.0;
                let k = (j + 1) * iw + i + 1;
                n_valid[k] = n_valid[k - 1] + n_valid[k - iw] - n_valid[k - iw - 1] + lit as u32;
                d_sum[k] = d_sum[k - 1] + d_sum[k - iw] - d_sum[k - iw - 1] + if lit { d } else { 0.0 };
                if lit {
                    lit_d[j * bw + i] = d;
                }
            }
        }
        // A window's dots, lit dots and their disparities' sum, and its first pixel in `lit_d`.
        let window = |i: usize, j: usize| {
            let (x0, y0) = (i - r - b.x0, j - r - b.y0);
            let valid = window_sum(&n_valid, iw, x0, y0, 2 * r + 1);
            let sum = window_sum(&d_sum, iw, x0, y0, 2 * r + 1);
            (pattern.dots_in(i, j, r), valid as usize, sum, y0 * bw + x0)
        };
        // The fill's offsets within 3 px and their squared distances.
        let fill: Vec<(isize, u8)> = (-3isize..=3)
            .flat_map(|dy| (-3isize..=3).map(move |dx| (dx, dy)))
            .filter(|&(dx, dy)| dx * dx + dy * dy <= 9)
            .map(|(dx, dy)| (dy * w as isize + dx, (dx * dx + dy * dy) as u8))
            .collect();
        let ri = r as isize;
        let weights: Vec<f64> = (-ri..=ri)
            .flat_map(|dy| (-ri..=ri).map(move |dx| (dx, dy)))
            .map(|(dx, dy)| {
                let r2 = (dx * dx + dy * dy) as f64 * 1.44;
                if r2 == 0.0 {
                    1.0
                } else {
                    1.0 / r2
                }
            })
            .collect();
        let (x0, x1) = (boxes.filter.x0.max(r), boxes.filter.x1.min(w - r));
        for j in boxes.filter.y0.max(r)..boxes.filter.y1.min(h - r) {
            // The row's dot pixels only: the pattern is a coin toss a pixel, so a test of it in
            // the loop would mispredict a third of the time.
            for &i in pattern.row_in(j, x0, x1) {
                let i = i as usize;
                let c = at(i, j);
                if disparity[c] <= 0.0 {
                    continue;
                }
                let (dots_in, valid_dots, sum, corner) = window(i, j);
                if (valid_dots as f64) <= dots_in as f64 / 1.2 {
                    continue;
                }
                let mean = sum / valid_dots as f64;
                let side = self.window_px;
                let inliers = if side == 9 {
                    window_inliers::<9>(&lit_d, bw, corner, &weights, mean)
                } else {
                    window_inliers_any(&lit_d, bw, corner, side, &weights, mean)
                };
                if (inliers as f64) <= dots_in as f64 / 1.2 {
                    continue;
                }
                let z = fb / disparity[c];
                if z < self.min_depth_m || z > self.max_depth_m {
                    continue;
                }
                for &(offset, r2) in &fill {
                    let n = (c as isize + offset) as usize;
                    if r2 < fill_r2[n] {
                        fill_r2[n] = r2;
                        out.depth_m[n] = z as f32;
                        out.part[n] = label[c];
                    }
                }
            }
        }
        out
    }
}

/// Which part of a sensor frame the caller reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Region {
    /// Every pixel (what `scan` writes).
    Frame,
    /// The pixels that show the object, or could once noise moves them (what the fusion reads).
    Object,
}

/// A half-open rectangle of pixels, `x0..x1` by `y0..y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct PixelBox {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
}

impl PixelBox {
    /// Grown by `by` pixels on every side, within a `w` x `h` frame.
    fn grown(self, by: usize, w: usize, h: usize) -> Self {
        Self {
            x0: self.x0.saturating_sub(by),
            y0: self.y0.saturating_sub(by),
            x1: (self.x1 + by).min(w),
            y1: (self.y1 + by).min(h),
        }
    }
}

/// The pixels each step of the Kinect model computes: the window filter's dot pixels
/// (`filter`), the disparities their windows read (`disparity`), and the validity the
/// disparities' resampling reads (`valid`).
struct StepBoxes {
    valid: PixelBox,
    disparity: PixelBox,
    filter: PixelBox,
}

impl StepBoxes {
    fn whole(w: usize, h: usize) -> Self {
        let all = PixelBox {
            x0: 0,
            y0: 0,
            x1: w,
            y1: h,
        };
        Self {
            valid: all,
            disparity: all,
            filter: all,
        }
    }

    /// The boxes whose pixels decide every pixel the object can reach. An output pixel takes
    /// its label from a dot pixel within 3 px, whose label is the clean pixel it is shifted to
    /// (within `reach` px); a pixel's winner competes with every dot pixel within 3 px of it;
    /// a dot pixel's fate reads disparities within the window's half side `r`; a disparity
    /// reads validity within `reach`. An empty object gives empty boxes.
    fn around_object(clean: &Frame, reach: usize, r: usize, w: usize, h: usize) -> Self {
        let mut object = PixelBox {
            x0: w,
            y0: h,
            x1: 0,
            y1: 0,
        };
        let rows = clean.depth_m.chunks(w).zip(clean.part.chunks(w));
        for (j, (depth_m, part)) in rows.enumerate() {
            let seen = |i: &usize| depth_m[*i] > 0.0 && part[*i] != FLOOR && part[*i] != NO_PART;
            let Some(first) = (0..w).find(seen) else {
                continue;
            };
            let last = (0..w).rev().find(seen).unwrap_or(first);
            object = PixelBox {
                x0: object.x0.min(first),
                y0: object.y0.min(j),
                x1: object.x1.max(last + 1),
                y1: object.y1.max(j + 1),
            };
        }
        if object.x0 >= object.x1 {
            let none = PixelBox {
                x0: 0,
                y0: 0,
                x1: 0,
                y1: 0,
            };
            return Self {
                valid: none,
                disparity: none,
                filter: none,
            };
        }
        let output = object.grown(3 + reach, w, h);
        let filter = output.grown(3, w, h);
        let disparity = filter.grown(r, w, h);
        let valid = disparity.grown(reach, w, h);
        Self {
            valid,
            disparity,
            filter,
        }
    }
}

/// How many of the side x side window's lit dots (`lit_d`, infinity where none, row-major with
/// `w` columns, the window's first pixel at `corner`) lie within 0.1 px of `mean` when weighted.
fn window_inliers_any(lit_d: &[f64], w: usize, corner: usize, side: usize, weights: &[f64], mean: f64) -> usize {
    weights
        .chunks(side)
        .enumerate()
        .map(|(row, wrow)| {
            let start = corner + row * w;
            lit_d[start..start + side]
                .iter()
                .zip(wrow)
                .map(|(&d, &weight)| ((d - mean).abs() * weight < 0.1) as usize)
                .sum::<usize>()
        })
        .sum()
}

/// `window_inliers_any` for a side known when compiling (the default 9), which unrolls.
fn window_inliers<const N: usize>(lit_d: &[f64], w: usize, corner: usize, weights: &[f64], mean: f64) -> usize {
    let mut inliers = 0;
    for row in 0..N {
        let d: &[f64; N] = lit_d[corner + row * w..][..N].try_into().expect("N values");
        let wrow: &[f64; N] = weights[row * N..][..N].try_into().expect("N weights");
        for k in 0..N {
            inliers += ((d[k] - mean).abs() * wrow[k] < 0.1) as usize;
        }
    }
    inliers
}

/// Whether a surface of normal n seen along p is past the incidence limit:
/// `|n.p| / (|n| |p|) < cos_limit`, given n.p and the squared norms (|n| > 0), bit for bit that
/// expression. Squared, the test needs no square root or division; only where the squares are
/// within a relative 1e-9 of the limit (the expression's rounding is a few 1e-16) is it
/// decided by the expression itself.
fn grazing(np: f64, nn2: f64, pn2: f64, cos_limit: f64) -> bool {
    let (lhs, rhs) = (np * np, cos_limit * cos_limit * nn2 * pn2);
    if lhs < rhs * (1.0 - 1e-9) {
        true
    } else if lhs > rhs * (1.0 + 1e-9) {
        false
    } else {
        np.abs() / (nn2.sqrt() * pn2.sqrt()) < cos_limit
    }
}

/// `x.floor() as i64` (saturating, NaN to 0) without the libm call it is on a baseline x86-64
/// target: truncation, one lower for a negative non-integer.
fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// `f64::round` (half away from zero) bit for bit, without the libm call it is on a baseline
/// x86-64 target: `x - trunc(x)` is exact below 2^52, where the rounding is decided.
fn round_half_away(x: f64) -> f64 {
    // Past 2^52 every float is an integer already (and NaN stays NaN).
    if x.is_nan() || x.abs() >= 4_503_599_627_370_496.0 {
        return x.round();
    }
    let t = x as i64 as f64;
    let f = x - t;
    // Branch-free (the fraction is uniform, so a branch on it mispredicts half the time):
    // adding or subtracting 0 or 1 to an integer below 2^52 is exact, and the sign is restored.
    let r = t + (f >= 0.5) as u8 as f64 - (f <= -0.5) as u8 as f64;
    r.copysign(x)
}

/// The fixed dot pattern: a pseudo-random value in [0, 1) per pixel, the same for every frame
/// (the projector's pattern does not change).
fn dot_pattern(i: usize, j: usize) -> f64 {
    let mut x = (i as u64) << 32 | j as u64;
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^= x >> 31;
    (x >> 11) as f64 / (1u64 << 53) as f64
}

/// The sum over the `side` x `side` window whose first pixel is (`x0`, `y0`), from a
/// summed-area table `t` of `iw` columns (one more than the pixels'): its four corners.
fn window_sum<T: Copy + std::ops::Add<Output = T> + std::ops::Sub<Output = T>>(
    t: &[T],
    iw: usize,
    x0: usize,
    y0: usize,
    side: usize,
) -> T {
    let (x1, y1) = (x0 + side, y0 + side);
    t[y1 * iw + x1] + t[y0 * iw + x0] - t[y0 * iw + x1] - t[y1 * iw + x0]
}

/// The dot pattern over a frame of one size: which pixels are dots, a summed-area table of
/// them, and each row's dot columns. It is the same for every frame, so it is made once per
/// frame size and density (a process holds a handful at most).
struct DotPattern {
    w: usize,
    dots: Vec<bool>,
    /// `(w + 1) x (h + 1)`: dots above and left of each corner.
    n_dots: Vec<u32>,
    /// Row `j`'s dot columns, ascending, are `columns[row_start[j]..row_start[j + 1]]`.
    row_start: Vec<usize>,
    columns: Vec<u32>,
}

impl DotPattern {
    fn new(w: usize, h: usize, density: f64) -> Self {
        let dots: Vec<bool> = (0..w * h).map(|n| dot_pattern(n % w, n / w) < density).collect();
        let iw = w + 1;
        let mut n_dots = vec![0u32; iw * (h + 1)];
        let (mut row_start, mut columns) = (Vec::with_capacity(h + 1), Vec::new());
        for j in 0..h {
            row_start.push(columns.len());
            for i in 0..w {
                let dot = dots[j * w + i];
                let k = (j + 1) * iw + i + 1;
                n_dots[k] = n_dots[k - 1] + n_dots[k - iw] - n_dots[k - iw - 1] + dot as u32;
                if dot {
                    columns.push(i as u32);
                }
            }
        }
        row_start.push(columns.len());
        Self {
            w,
            dots,
            n_dots,
            row_start,
            columns,
        }
    }

    /// The pattern of a `w` x `h` frame at `density`, made on first use.
    fn of(w: usize, h: usize, density: f64) -> std::sync::Arc<Self> {
        type Cache = Vec<((usize, usize, u64), std::sync::Arc<DotPattern>)>;
        static CACHE: std::sync::Mutex<Cache> = std::sync::Mutex::new(Vec::new());
        let key = (w, h, density.to_bits());
        let mut cache = CACHE.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if let Some((_, pattern)) = cache.iter().find(|(k, _)| *k == key) {
            return pattern.clone();
        }
        let pattern = std::sync::Arc::new(Self::new(w, h, density));
        if cache.len() >= 8 {
            cache.remove(0);
        }
        cache.push((key, pattern.clone()));
        pattern
    }

    /// Dots in the window of half side `r` centred on pixel (`i`, `j`).
    fn dots_in(&self, i: usize, j: usize, r: usize) -> usize {
        window_sum(&self.n_dots, self.w + 1, i - r, j - r, 2 * r + 1) as usize
    }

    /// Row `j`'s dot columns in `x0..x1`.
    fn row_in(&self, j: usize, x0: usize, x1: usize) -> &[u32] {
        let row = &self.columns[self.row_start[j]..self.row_start[j + 1]];
        let (a, b) = (
            row.partition_point(|&i| (i as usize) < x0),
            row.partition_point(|&i| (i as usize) < x1),
        );
        &row[a..b]
    }
}

/// Back-projects every pixel that sees a part (not the floor) into the object frame, fuses the
/// views, thins them on a voxel grid and draws exactly `n` points (without replacement when
/// enough were seen, each seen part first getting up to `min_per_part`; else all of them plus
/// repeats). Returns the cloud, how many distinct voxels were observed, and the floor used.
pub fn fuse<R: Rng>(
    views: &[(Frame, Camera)],
    motions: &[u8],
    voxel_m: f64,
    n: usize,
    min_per_part: usize,
    rng: &mut R,
) -> (LabelledCloud, usize, usize) {
    let mut fusion = Fusion::new(voxel_m);
    for (frame, camera) in views {
        fusion.add_view(frame, camera);
    }
    fusion.finish(motions, n, min_per_part, rng)
}

/// [`fuse`] a view at a time, so that a view's frame can be dropped once added: the first
/// point seen in each voxel, in view and pixel order, then the same draw.
pub struct Fusion {
    voxel_m: f64,
    points: Vec<([f32; 3], u16)>,
    // Membership only (points keep pixel order), so the hasher does not change the output.
    // Cells within +-2^20 of the origin on every axis (+-2 km at 2 mm) are kept as bits of
    // 4 x 4 x 4-cell bricks, keyed by the brick's packed coordinates: neighbouring pixels fall
    // in the same brick, so the table is a few dozen times smaller than a set of cells and its
    // lookups mostly hit the cache (the set is the fusion's cost). Any other cell as itself.
    seen_bricks: rustc_hash::FxHashMap<u64, u64>,
    // The brick the last packed cell fell in and its bits, ahead of the table (written back
    // when another brick comes): consecutive pixels mostly stay in one brick, and then touch
    // no table at all.
    current_brick: Option<(u64, u64)>,
    far_voxels: rustc_hash::FxHashSet<(i64, i64, i64)>,
}

/// A cell as 21 bits a coordinate (offset binary), when every coordinate fits.
fn packed_cell(x: i64, y: i64, z: i64) -> Option<u64> {
    const HALF: i64 = 1 << 20;
    let bits = |v: i64| (-HALF..HALF).contains(&v).then_some((v + HALF) as u64);
    Some(bits(x)? | (bits(y)? << 21) | (bits(z)? << 42))
}

/// A packed cell's brick (its coordinates divided by 4, packed the same way) and its bit in
/// the brick (the coordinates' last two bits).
fn brick_of(packed: u64) -> (u64, u32) {
    const MASK: u64 = (1 << 21) - 1;
    let (x, y, z) = (packed & MASK, packed >> 21 & MASK, packed >> 42 & MASK);
    let brick = (x >> 2) | (y >> 2) << 21 | (z >> 2) << 42;
    (brick, ((x & 3) | (y & 3) << 2 | (z & 3) << 4) as u32)
}

impl Fusion {
    pub fn new(voxel_m: f64) -> Self {
        Self {
            voxel_m,
            points: Vec::new(),
            seen_bricks: Default::default(),
            current_brick: None,
            far_voxels: Default::default(),
        }
    }

    /// True the first time `cell` is seen.
    fn first_sight(&mut self, cell: (i64, i64, i64)) -> bool {
        match packed_cell(cell.0, cell.1, cell.2) {
            Some(key) => {
                let (brick, bit) = brick_of(key);
                let cells = match &mut self.current_brick {
                    Some((b, cells)) if *b == brick => cells,
                    current => {
                        if let Some((b, cells)) = *current {
                            self.seen_bricks.insert(b, cells);
                        }
                        let cells = self.seen_bricks.get(&brick).copied().unwrap_or(0);
                        &mut current.insert((brick, cells)).1
                    }
                };
                let first = *cells & 1 << bit == 0;
                *cells |= 1 << bit;
                first
            }
            None => self.far_voxels.insert(cell),
        }
    }

    pub fn add_view(&mut self, frame: &Frame, camera: &Camera) {
        let (k, voxel_m) = (camera.intrinsics, self.voxel_m);
        // `Intrinsics::ray`'s x and y per column and row (its z is 1): the same bits.
        let ray_x: Vec<f64> = (0..frame.width).map(|i| k.ray(i, 0).x).collect();
        let ray_y: Vec<f64> = (0..frame.height).map(|j| k.ray(0, j).y).collect();
        for j in 0..frame.height {
            for i in 0..frame.width {
                let idx = (j * frame.width + i) as usize;
                let (z, part) = (frame.depth_m[idx] as f64, frame.part[idx]);
                if z <= 0.0 || part == NO_PART || part == FLOOR {
                    continue;
                }
                let ray = parry3d::na::Vector3::new(ray_x[i as usize], ray_y[j as usize], 1.0);
                let p = camera.world_from_camera * parry3d::na::Point3::from(ray * z);
                let key = (
                    floor_i64(p.x / voxel_m),
                    floor_i64(p.y / voxel_m),
                    floor_i64(p.z / voxel_m),
                );
                if self.first_sight(key) {
                    self.points.push(([p.x as f32, p.y as f32, p.z as f32], part));
                }
            }
        }
    }

    /// The cloud of exactly `n` points, the observed voxels and the per-part floor used.
    pub fn finish<R: Rng>(
        self,
        motions: &[u8],
        n: usize,
        min_per_part: usize,
        rng: &mut R,
    ) -> (LabelledCloud, usize, usize) {
        draw(self.points, motions, n, min_per_part, rng)
    }
}

fn draw<R: Rng>(
    points: Vec<([f32; 3], u16)>,
    motions: &[u8],
    n: usize,
    min_per_part: usize,
    rng: &mut R,
) -> (LabelledCloud, usize, usize) {
    let observed = points.len();
    let mut cloud = LabelledCloud::default();
    if observed == 0 || n == 0 {
        return (cloud, observed, 0);
    }
    let mut floor = 0;
    let chosen: Vec<usize> = if observed >= n {
        // Every seen part first gets up to `min_per_part` of its voxels (capped so that floors
        // take at most half the cloud), so small parts survive the draw; the rest are drawn
        // uniformly from the remaining voxels; then the cloud is shuffled.
        let mut by_part: std::collections::BTreeMap<u16, Vec<usize>> = std::collections::BTreeMap::new();
        for (i, (_, part)) in points.iter().enumerate() {
            by_part.entry(*part).or_default().push(i);
        }
        floor = min_per_part.min(n / (2 * by_part.len().max(1)));
        let mut taken = vec![false; observed];
        let mut chosen = Vec::with_capacity(n);
        for members in by_part.values_mut() {
            let k = floor.min(members.len());
            for j in 0..k {
                let m = rng.random_range(j..members.len());
                members.swap(j, m);
                taken[members[j]] = true;
                chosen.push(members[j]);
            }
        }
        let mut rest: Vec<usize> = (0..observed).filter(|&i| !taken[i]).collect();
        let need = n - chosen.len();
        for j in 0..need {
            let m = rng.random_range(j..rest.len());
            rest.swap(j, m);
            chosen.push(rest[j]);
        }
        for i in (1..chosen.len()).rev() {
            let j = rng.random_range(0..=i);
            chosen.swap(i, j);
        }
        chosen
    } else {
        let mut chosen: Vec<usize> = (0..observed).collect();
        while chosen.len() < n {
            chosen.push(rng.random_range(0..observed));
        }
        chosen
    };
    for c in chosen {
        let (p, part) = points[c];
        cloud.points.push(p);
        cloud.part.push(part);
        cloud.motion.push(motions[part as usize]);
    }
    (cloud, observed, floor)
}

#[cfg(test)]
mod fusion_tests {
    use super::*;
    use rand::SeedableRng;

    // The packed cells are distinct exactly when the cells are (so the set's answers are the
    // tuple set's), at the range's edges too; cells outside it are kept as tuples.
    #[test]
    fn packed_cells_are_injective_and_far_cells_are_kept() {
        let edge = [-(1 << 20), -(1 << 20) + 1, -1, 0, 1, (1 << 20) - 2, (1 << 20) - 1];
        let mut seen = std::collections::HashSet::new();
        for &x in &edge {
            for &y in &edge {
                for &z in &edge {
                    assert!(seen.insert(packed_cell(x, y, z).unwrap()), "{x} {y} {z}");
                }
            }
        }
        assert_eq!(packed_cell(1 << 20, 0, 0), None);
        assert_eq!(packed_cell(0, 0, -(1 << 20) - 1), None);
        // The bricks and bits tell every cell apart, at the range's edges and next door.
        let mut bricks = std::collections::HashSet::new();
        let near = [
            -(1 << 20),
            -(1 << 20) + 1,
            -5,
            -4,
            -3,
            -1,
            0,
            1,
            3,
            4,
            7,
            (1 << 20) - 2,
            (1 << 20) - 1,
        ];
        for &x in &near {
            for &y in &near {
                for &z in &near {
                    let (brick, bit) = brick_of(packed_cell(x, y, z).unwrap());
                    assert!(bit < 64 && bricks.insert((brick, bit)), "{x} {y} {z}");
                }
            }
        }
        // first_sight is a set's insert over random cells, packed and far alike.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let (mut fusion, mut set) = (Fusion::new(0.002), std::collections::HashSet::new());
        for _ in 0..50_000 {
            let scale = if rng.random_bool(0.02) { 1 << 22 } else { 12 };
            let cell: (i64, i64, i64) = (
                rng.random_range(-scale..scale),
                rng.random_range(-scale..scale),
                rng.random_range(-scale..scale),
            );
            assert_eq!(fusion.first_sight(cell), set.insert(cell), "{cell:?}");
        }
        // And over raster walks, as pixels come (runs of cells in one brick, rows that come
        // back to bricks seen a row before, a far cell between them), twice over.
        for pass in 0..2 {
            for z in [-3i64, 5] {
                for y in -9..9 {
                    for x in -17..17 {
                        let cell = (x / 2, y, z + (x + pass) % 3);
                        assert_eq!(fusion.first_sight(cell), set.insert(cell), "{cell:?}");
                    }
                    let far = (1 << 22, y, z);
                    assert_eq!(fusion.first_sight(far), set.insert(far), "{far:?}");
                }
            }
        }
        let mut fusion = Fusion::new(0.002);
        assert!(fusion.first_sight((0, 0, 0)));
        assert!(!fusion.first_sight((0, 0, 0)));
        assert!(fusion.first_sight((1 << 21, 0, 0)));
        assert!(!fusion.first_sight((1 << 21, 0, 0)));
        assert!(fusion.first_sight((0, 1, 0)));
    }
}

#[cfg(test)]
mod tests_support {
    use super::*;
    use crate::render::{raycast::RaycastRenderer, PosedScene};
    use parry3d::na::{Point3, Vector3};
    use rand::SeedableRng;

    fn plane_at(z: f64) -> (PosedScene, Camera) {
        let mut scene = PosedScene::default();
        // A wall facing the camera: the floor primitive tilted up by moving the camera.
        scene.add_floor(0.0, 20.0);
        let cam = Camera::look_at(
            Intrinsics::kinect_v1(),
            Point3::new(0.0, 0.0, z),
            Point3::new(0.0, 0.0, 0.0),
            Vector3::y(),
        );
        (scene, cam)
    }

    /// Standard deviation of valid depths in the central third of a frame of a facing plane.
    pub fn plane_sigma(model: &SensorModel, z: f64, seed: u64) -> (f64, Vec<f32>) {
        let (scene, cam) = plane_at(z);
        let frames = RaycastRenderer.render(&scene, &[cam, model.projector(&cam)]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let noisy = model.simulate(&frames[0], &frames[1], &mut rng);
        let (w, h) = (noisy.width as usize, noisy.height as usize);
        let mut values = Vec::new();
        for j in h / 3..2 * h / 3 {
            for i in w / 3..2 * w / 3 {
                let d = noisy.depth_m[j * w + i];
                if d > 0.0 {
                    values.push(d);
                }
            }
        }
        let mean = values.iter().map(|&v| v as f64).sum::<f64>() / values.len() as f64;
        let var = values.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / values.len() as f64;
        (var.sqrt(), values)
    }
}

#[cfg(test)]
mod tests {
    use super::tests_support::plane_sigma;
    use super::*;
    use crate::render::{raycast::RaycastRenderer, PosedScene};
    use parry3d::na::{Point3, Vector3};
    use rand::SeedableRng;

    #[test]
    fn round_half_away_is_f64_round_bit_for_bit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut values = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            -1.5,
            2.5,
            0.49999999999999994,
            -0.49999999999999994,
        ];
        values.extend([
            4_503_599_627_370_495.5,
            4_503_599_627_370_497.0,
            1e300,
            -1e300,
            f64::INFINITY,
        ]);
        values.extend((0..100_000).map(|_| rng.random_range(-2000.0..2000.0)));
        values.extend((0..10_000).map(|n| n as f64 / 8.0 - 600.0));
        for x in values {
            assert_eq!(round_half_away(x).to_bits(), x.round().to_bits(), "{x}");
        }
        assert!(round_half_away(f64::NAN).is_nan());
    }

    #[test]
    fn floor_i64_is_floor_as_i64() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut values = vec![0.0, -0.0, -0.5, 0.5, -1.0, 1.0, -1e-300, 1e300, -1e300, f64::NAN];
        values.extend([
            f64::INFINITY,
            f64::NEG_INFINITY,
            -9.3e18,
            9.3e18,
            -4_503_599_627_370_495.5,
        ]);
        values.extend((0..100_000).map(|_| rng.random_range(-5000.0..5000.0)));
        values.extend((0..4000).map(|n| n as f64 / 4.0 - 500.0));
        for x in values {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
        }
    }

    #[test]
    fn the_unrolled_window_count_is_the_general_one() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let w = 20;
        let lit_d: Vec<f64> = (0..w * 12)
            .map(|_| {
                if rng.random_bool(0.6) {
                    rng.random_range(10.0..10.5)
                } else {
                    f64::INFINITY
                }
            })
            .collect();
        let weights: Vec<f64> = (0..81).map(|_| rng.random_range(0.05..1.0)).collect();
        for corner in [0, 5, w + 3, 2 * w + 11] {
            for mean in [10.0, 10.2, 10.4] {
                let general = window_inliers_any(&lit_d, w, corner, 9, &weights, mean);
                assert_eq!(window_inliers::<9>(&lit_d, w, corner, &weights, mean), general);
            }
        }
    }

    // The pattern's window counts and row lists are the dots counted one pixel at a time.
    #[test]
    fn the_dot_pattern_tables_count_the_dots() {
        let (w, h, r) = (37, 23, 4);
        let pattern = DotPattern::new(w, h, 0.35);
        let dot = |i: usize, j: usize| dot_pattern(i, j) < 0.35;
        for j in r..h - r {
            for i in r..w - r {
                let counted = (j - r..=j + r)
                    .flat_map(|y| (i - r..=i + r).map(move |x| (x, y)))
                    .filter(|&(x, y)| dot(x, y))
                    .count();
                assert_eq!(pattern.dots_in(i, j, r), counted, "window at ({i}, {j})");
            }
        }
        for j in 0..h {
            for (x0, x1) in [(0, w), (3, 30), (10, 11), (20, 20)] {
                let listed: Vec<usize> = pattern.row_in(j, x0, x1).iter().map(|&i| i as usize).collect();
                let counted: Vec<usize> = (x0..x1).filter(|&i| dot(i, j)).collect();
                assert_eq!(listed, counted, "row {j}, columns {x0}..{x1}");
            }
        }
        // The cache hands out the same pattern for the same frame size and density.
        assert!(std::sync::Arc::ptr_eq(
            &DotPattern::of(w, h, 0.35),
            &DotPattern::of(w, h, 0.35)
        ));
        assert!(!std::sync::Arc::ptr_eq(
            &DotPattern::of(w, h, 0.35),
            &DotPattern::of(w, h, 0.3)
        ));
    }

    // The squared incidence test is the expression with its square roots and division, also at
    // the limit itself, where only the expression decides.
    #[test]
    fn the_squared_incidence_test_is_the_expression() {
        let cos_limit = 75f64.to_radians().cos();
        let expression = |np: f64, nn2: f64, pn2: f64| np.abs() / (nn2.sqrt() * pn2.sqrt()) < cos_limit;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut near_limit = 0;
        for _ in 0..200_000 {
            let n: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1e-6..1e-6));
            let p: [f64; 3] = std::array::from_fn(|_| rng.random_range(-2.0..2.0));
            let (nn2, pn2) = (
                n.iter().map(|v| v * v).sum::<f64>(),
                p.iter().map(|v| v * v).sum::<f64>(),
            );
            let np = n.iter().zip(&p).map(|(a, b)| a * b).sum::<f64>();
            assert_eq!(grazing(np, nn2, pn2, cos_limit), expression(np, nn2, pn2));
            // The same directions moved onto the limit, to the last bits.
            let on_limit = cos_limit * nn2.sqrt() * pn2.sqrt();
            for np in [on_limit, on_limit.next_up(), on_limit.next_down(), -on_limit] {
                near_limit += 1;
                assert_eq!(grazing(np, nn2, pn2, cos_limit), expression(np, nn2, pn2));
            }
        }
        assert_eq!(near_limit, 800_000);
    }

    // The published statistics: on a facing plane, sigma_z follows Nguyen et al. (2012) within
    // 25% from 0.8 to 3.5 m, and every depth lies on the 1/8-px disparity lattice.
    #[test]
    fn kinect_noise_follows_nguyen_and_the_disparity_lattice() {
        let model = SensorModel::kinect_v1();
        let fb = model.intrinsics.fx * model.baseline_m;
        for (n, z) in [0.8, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5].into_iter().enumerate() {
            let (sigma, values) = plane_sigma(&model, z, n as u64);
            let published = model.nguyen_sigma_m(z);
            assert!(values.len() > 5000, "{z}: {} valid pixels", values.len());
            assert!(
                (sigma / published - 1.0).abs() < 0.25,
                "z = {z}: measured {sigma}, published {published}"
            );
            for &d in &values {
                let steps = fb / d as f64 * 8.0;
                assert!((steps - steps.round()).abs() < 2e-3, "{d} is off the lattice ({steps})");
            }
        }
    }

    // Projector shadow: a board 1 m in front of a wall 2 m away, covering the right half of the
    // view; the projector, 7.5 cm to the camera's right, leaves the wall just left of the
    // board's edge unlit. The band is f b (1/z_board - 1/z_wall) px wide (render_kinect's
    // geometry): 21.75 px here.
    // The object region: a 30 cm board 1.5 m away before a wall. Every pixel that shows the
    // board in either frame is bit for bit the whole frame's; wall far from the board is not
    // simulated (so the region is smaller than the frame); off a power-of-two lattice the
    // whole frame is simulated.
    #[test]
    fn the_object_region_is_the_whole_frame_where_the_object_is() {
        let mut scene = PosedScene::default();
        scene.add_floor(0.0, 20.0);
        let (a, b, z) = (-0.15, 0.15, 0.5);
        scene.triangles.push([[a, a, z], [b, a, z], [b, b, z]]);
        scene.triangles.push([[a, a, z], [b, b, z], [a, b, z]]);
        scene.part.extend([0, 0]);
        let cam = Camera::look_at(
            Intrinsics::kinect_v1(),
            Point3::new(0.1, 0.0, 2.0),
            Point3::new(0.0, 0.0, 0.0),
            Vector3::y(),
        );
        let is_object = |d: f32, p: u16| d > 0.0 && p != FLOOR && p != NO_PART;
        for (steps, whole_expected) in [(8.0, false), (6.0, true)] {
            let model = SensorModel {
                subpixel_steps: steps,
                ..SensorModel::kinect_v1()
            };
            let frames = RaycastRenderer.render(&scene, &[cam, model.projector(&cam)]);
            let run = |region| {
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
                model.simulate_region(&frames[0], &frames[1], &mut rng, region)
            };
            let (whole, object) = (run(Region::Frame), run(Region::Object));
            let mut board = 0;
            for n in 0..whole.depth_m.len() {
                if is_object(whole.depth_m[n], whole.part[n]) || is_object(object.depth_m[n], object.part[n]) {
                    board += 1;
                    assert_eq!(whole.depth_m[n].to_bits(), object.depth_m[n].to_bits(), "pixel {n}");
                    assert_eq!(whole.part[n], object.part[n], "pixel {n}");
                }
            }
            assert!(board > 10_000, "{board} board pixels");
            let measured = |f: &Frame| f.depth_m.iter().filter(|&&d| d > 0.0).count();
            if whole_expected {
                assert_eq!(whole.depth_m, object.depth_m, "steps {steps}: the whole frame");
            } else {
                assert!(
                    measured(&object) + 50_000 < measured(&whole),
                    "the region is the frame: {} of {}",
                    measured(&object),
                    measured(&whole)
                );
            }
        }
    }

    #[test]
    fn projector_shadow_has_the_predicted_width() {
        let mut scene = PosedScene::default();
        scene.add_floor(0.0, 20.0); // the wall, at z = 0 in the world, normal +z
        scene
            .triangles
            .push([[0.0, -0.5, 1.0], [2.0, -0.5, 1.0], [2.0, 0.5, 1.0]]);
        scene
            .triangles
            .push([[0.0, -0.5, 1.0], [2.0, 0.5, 1.0], [0.0, 0.5, 1.0]]);
        scene.part.extend([0, 0]);
        let k = Intrinsics::kinect_v1();
        let cam = Camera::look_at(k, Point3::new(0.0, 0.0, 2.0), Point3::new(0.0, 0.0, 0.0), Vector3::y());
        let right = cam.world_from_camera.rotation * Vector3::x();
        assert!(
            (right - Vector3::x()).norm() < 1e-9,
            "camera x must be world x: {right}"
        );
        let model = SensorModel {
            shift_sigma_px: 0.0,
            ..SensorModel::kinect_v1()
        };
        let frames = RaycastRenderer.render(&scene, &[cam, model.projector(&cam)]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let noisy = model.simulate(&frames[0], &frames[1], &mut rng);
        let w = k.width as usize;
        let predicted = model.intrinsics.fx * model.baseline_m * (1.0 / 1.0 - 1.0 / 2.0);
        let edge = k.cx as usize; // the board starts at pixel column 320
        let mut widths = Vec::new();
        for row in (100..380).step_by(20) {
            let lit_wall = (0..edge).rev().find(|&i| noisy.depth_m[row * w + i] > 1.9).unwrap();
            widths.push((edge - lit_wall - 1) as f64);
        }
        let mean = widths.iter().sum::<f64>() / widths.len() as f64;
        // The window filter drops up to 4 px more at the band's edges or fills up to 3 px in.
        assert!(
            (mean - predicted).abs() <= 4.5,
            "shadow {widths:?} px, predicted {predicted:.2} px"
        );
        // The exact model has no band: the wall is seen right up to the board.
        let exact = SensorModel::of_kind(SensorKind::None).simulate(&frames[0], &frames[1], &mut rng);
        assert!(exact.depth_m[240 * w + edge - 2] > 1.9);
    }

    // Grazing dropout: a wall seen at 60 degrees of incidence keeps its pixels, at 80 degrees
    // (past the 75-degree limit) it loses them; the exact model keeps both.
    #[test]
    fn grazing_surfaces_drop_out_past_the_incidence_limit() {
        let model = SensorModel::kinect_v1();
        let kept = |incidence_deg: f64, m: &SensorModel| -> f64 {
            let mut scene = PosedScene::default();
            scene.add_floor(0.0, 50.0);
            // The camera looks at the origin from 2 m at `incidence_deg` from the floor's normal.
            let a = incidence_deg.to_radians();
            let eye = Point3::new(0.0, -2.0 * a.sin(), 2.0 * a.cos());
            let cam = Camera::look_at(Intrinsics::kinect_v1(), eye, Point3::origin(), Vector3::z());
            let frames = RaycastRenderer.render(&scene, &[cam, m.projector(&cam)]);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let out = m.simulate(&frames[0], &frames[1], &mut rng);
            // The central 40x40 pixels, where the incidence angle is close to the nominal one.
            let w = out.width as usize;
            let (mut valid, mut total) = (0, 0);
            for j in 220..260 {
                for i in 300..340 {
                    total += 1;
                    valid += (out.depth_m[j * w + i] > 0.0) as usize;
                }
            }
            valid as f64 / total as f64
        };
        assert!(kept(60.0, &model) > 0.95, "{}", kept(60.0, &model));
        assert!(kept(80.0, &model) < 0.05, "{}", kept(80.0, &model));
        assert_eq!(kept(80.0, &SensorModel::of_kind(SensorKind::None)), 1.0);
    }

    // Fusion keeps labels: points from two views of a labelled scene land on their part's
    // surface and carry that part's motion; the floor is never in the cloud.
    #[test]
    fn fusion_keeps_labels_and_drops_the_floor() {
        let scene = crate::render::tests::boxes_scene();
        let k = Intrinsics::kinect_v1();
        let cams = [
            Camera::look_at(k, Point3::new(1.5, 0.2, 1.0), Point3::new(0.0, 0.0, 0.3), Vector3::z()),
            Camera::look_at(
                k,
                Point3::new(-1.2, -1.0, 1.2),
                Point3::new(0.0, 0.0, 0.3),
                Vector3::z(),
            ),
        ];
        let frames = RaycastRenderer.render(&scene, &cams);
        let views: Vec<(Frame, Camera)> = frames.into_iter().zip(cams).collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let (cloud, observed, floor) = fuse(&views, &[0, 1, 2], 0.004, 5000, 400, &mut rng);
        assert_eq!(floor, 400);
        for part in 0..3u16 {
            assert!(
                cloud.part.iter().filter(|&&p| p == part).count() >= 400,
                "part {part} under its floor"
            );
        }
        assert!(observed > 5000);
        assert_eq!(cloud.points.len(), 5000);
        let boxes = [
            ([0.0, 0.0, 0.25], [0.5, 0.4, 0.5]),
            ([0.35, 0.3, 0.15], [0.2, 0.2, 0.3]),
            ([-0.3, -0.35, 0.4], [0.15, 0.15, 0.8]),
        ];
        for ((p, &part), &motion) in cloud.points.iter().zip(&cloud.part).zip(&cloud.motion) {
            assert!(part < 3, "floor or background in the cloud");
            assert_eq!(motion as u16, part);
            let (c, s) = boxes[part as usize];
            // On the box's surface: inside the box grown by 1 mm, and on one of its faces.
            let d: Vec<f64> = (0..3).map(|a| (p[a] as f64 - c[a]).abs() - s[a] / 2.0).collect();
            assert!(
                d.iter().all(|&x| x < 1e-3) && d.iter().any(|&x| x.abs() < 1e-3),
                "{p:?} is not on box {part}"
            );
        }
    }
}

#[cfg(test)]
mod report {
    use super::tests_support::*;

    // The benchmark-style report: `cargo test --release --lib kinect_noise_table -- --ignored
    // --nocapture` (bench/kinect_noise.sh) prints measured against published sigma_z.
    #[test]
    #[ignore]
    fn kinect_noise_table() {
        let model = super::SensorModel::kinect_v1();
        println!("| z (m) | measured sigma_z (mm) | Nguyen 2012 (mm) | ratio |");
        println!("|---|---|---|---|");
        for z in [0.6, 0.8, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 3.9] {
            let (sigma, _) = plane_sigma(&model, z, 7);
            let published = model.nguyen_sigma_m(z);
            println!(
                "| {z:.1} | {:.2} | {:.2} | {:.2} |",
                sigma * 1e3,
                published * 1e3,
                sigma / published
            );
        }
    }
}
