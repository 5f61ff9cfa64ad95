//! Articulated pose sampling: every free joint uniform within its limits (continuous joints over
//! the full turn), mimic joints following their master. The caller supplies the random source,
//! seeded per (job seed, object, pose, draw), so a pose never depends on thread order.

use rand::Rng;

use super::{JointValues, KinematicModel};

pub fn sample_joint_values<R: Rng>(model: &KinematicModel, rng: &mut R) -> JointValues {
    let mut q = model.rest_values();
    for j in model.free_joints() {
        let joint = &model.joints[j.0];
        q.0[j.0] = if joint.upper > joint.lower {
            rng.random_range(joint.lower..joint.upper)
        } else {
            joint.lower
        };
    }
    model.apply_mimic(&mut q);
    q
}

/// A stable 64-bit seed from a job seed and a path of indices (object, pose, draw...):
/// SplitMix64 over the sequence, so neighbouring inputs give unrelated streams.
pub fn derive_seed(seed: u64, path: &[u64]) -> u64 {
    let mut x = splitmix(seed ^ 0x6b68_6661_726d_0001);
    for &p in path {
        x = splitmix(x ^ splitmix(p.wrapping_add(0x9e37_79b9_7f4a_7c15)));
    }
    x
}

/// 64-bit FNV-1a of a string, for seeding by object id.
pub fn hash_str(s: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn samples_stay_within_limits_and_cover_them() {
        let urdf = crate::urdf::read_str(
            r#"<robot name="r"><link name="a"/><link name="b"/><link name="c"/>
            <joint name="p" type="prismatic"><parent link="a"/><child link="b"/><limit lower="0.1" upper="0.3"/></joint>
            <joint name="m" type="prismatic"><parent link="b"/><child link="c"/><limit lower="-1" upper="1"/><mimic joint="p" multiplier="2" offset="0.5"/></joint></robot>"#,
            std::path::Path::new("t.urdf"),
        )
        .unwrap();
        let model = KinematicModel::from_urdf(&urdf).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        for _ in 0..2000 {
            let q = sample_joint_values(&model, &mut rng);
            assert!((0.1..0.3).contains(&q.0[0]));
            assert!((q.0[1] - (2.0 * q.0[0] + 0.5)).abs() < 1e-12);
            lo = lo.min(q.0[0]);
            hi = hi.max(q.0[0]);
        }
        assert!(lo < 0.101 && hi > 0.299, "{lo} {hi}");
    }

    #[test]
    fn derived_seeds_differ_by_path() {
        assert_ne!(derive_seed(1, &[0, 1]), derive_seed(1, &[1, 0]));
        assert_ne!(derive_seed(1, &[0]), derive_seed(2, &[0]));
        assert_eq!(derive_seed(5, &[3, 4]), derive_seed(5, &[3, 4]));
    }
}
