//! The numbers the method's paper reports (Abdul-Rashid et al., "Learning to infer kinematic
//! hierarchies for novel object instances"), printed beside khfarm's for reference.

/// Table I: segmentation mAP at IoU 0.5, (category, clean, noisy).
pub const SEGMENTATION_MAP: [(&str, f64, f64); 3] = [
    ("StorageFurniture", 0.922, 0.907),
    ("Lamp", 0.695, 0.593),
    ("Chair", 0.824, 0.811),
];

/// Table II: graph network with ground-truth segmentation, (category, data, [E_type, E_exist,
/// E_dir, E_root, Tree F1]) in percent.
pub const STRUCTURE: [(&str, &str, [f64; 5]); 6] = [
    ("StorageFurniture", "clean", [1.16, 1.2, 2.22, 0.0, 99.73]),
    ("StorageFurniture", "noisy", [0.39, 2.03, 29.04, 0.0, 99.02]),
    ("Lamp", "clean", [0.47, 4.63, 31.11, 0.23, 98.24]),
    ("Lamp", "noisy", [0.0, 0.98, 17.24, 0.92, 97.82]),
    ("Chair", "clean", [0.08, 0.1, 39.64, 0.0, 99.77]),
    ("Chair", "noisy", [0.24, 0.99, 41.73, 0.0, 98.67]),
];

pub fn structure(category: &str, data_type: &str) -> Option<[f64; 5]> {
    STRUCTURE
        .iter()
        .find(|(c, d, _)| *c == category && *d == data_type)
        .map(|r| r.2)
}

pub fn segmentation_map(category: &str, data_type: &str) -> Option<f64> {
    SEGMENTATION_MAP
        .iter()
        .find(|(c, _, _)| *c == category)
        .map(|r| if data_type == "noisy" { r.2 } else { r.1 })
}
