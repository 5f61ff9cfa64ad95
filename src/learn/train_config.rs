//! The whole training configuration, one `[stage.model]` and `[stage.train]` pair per stage:
//! each network's burn `Config` beside its model (`ae::AeConfig`, `gnn::GnnConfig`,
//! `seg::SegConfig`) and each training loop's options beside the loop. A TOML file
//! (`khfarm train --config FILE`) sets any of their fields over the defaults; a key the
//! configuration does not have, or a value of the wrong type, is an error naming the file and
//! the key. The defaults are the best configuration measured (README, "Training and
//! evaluation"); `configs/` holds the files that reproduce the README's other rows.
//!
//! This module reads no command line and no environment: `commands::train` applies the flags
//! a user changes from run to run (epochs, seed) on top.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::ae::{AeConfig, AeTrainOptions};
use super::gnn::GnnConfig;
use super::gnn_train::GnnTrainOptions;
use super::joint_head::{JointHeadConfig, JointTrainOptions};
use super::seg::{SegConfig, SegTrainOptions};

/// One stage's network and training settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageConfig<M, T> {
    pub model: M,
    pub train: T,
}

/// Every stage's settings; `Default` is the measured best.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct TrainConfig {
    pub ae: StageConfig<AeConfig, AeTrainOptions>,
    pub gnn: StageConfig<GnnConfig, GnnTrainOptions>,
    pub seg: StageConfig<SegConfig, SegTrainOptions>,
    pub joint: StageConfig<JointHeadConfig, JointTrainOptions>,
}

impl<M: Default, T: Default> Default for StageConfig<M, T> {
    fn default() -> Self {
        Self {
            model: M::default(),
            train: T::default(),
        }
    }
}

/// Keys a file may not set, with what sets them instead.
const DERIVED_KEYS: &[(&str, &str)] = &[
    ("gnn.model.latent", "the trained autoencoder's ae.model.latent"),
    (
        "joint.model.features",
        "the number of candidate features this khfarm computes",
    ),
];

#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError {
    #[error("cannot read {}: {source}", path.display())]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{}: not valid TOML: {message}", path.display())]
    Syntax { path: PathBuf, message: String },
    #[error("{}: unknown key `{key}` (known here: {known})", path.display())]
    UnknownKey { path: PathBuf, key: String, known: String },
    #[error("{}: `{key}` is not set in a config file: it is {by}", path.display())]
    Derived {
        path: PathBuf,
        key: String,
        by: &'static str,
    },
    #[error("{}: `{key}`: {message}", path.display())]
    Value {
        path: PathBuf,
        key: String,
        message: String,
    },
}

impl TrainConfig {
    /// The defaults with every key of the TOML file at `path` set over them.
    pub fn from_file(path: &Path) -> Result<Self, ConfigFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigFileError::Read {
            path: path.into(),
            source,
        })?;
        Self::from_toml(&text, path)
    }

    /// The defaults with every key of `text` (TOML, read from `path`) set over them.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigFileError> {
        let given: toml::Table = toml::from_str(text).map_err(|e| ConfigFileError::Syntax {
            path: path.into(),
            message: e.to_string(),
        })?;
        let given = serde_json::to_value(given).expect("a TOML table is JSON");
        let defaults = serde_json::to_value(Self::default()).expect("the configuration serialises");
        let mut merged = defaults.clone();
        // Each leaf is set and checked alone first, so that a wrong value names its own key.
        for (key, value) in leaves(&given, "") {
            if let Some((_, by)) = DERIVED_KEYS.iter().find(|(k, _)| *k == key) {
                return Err(ConfigFileError::Derived {
                    path: path.into(),
                    key,
                    by,
                });
            }
            let Some(slot) = slot_mut(&mut merged, &key) else {
                return Err(ConfigFileError::UnknownKey {
                    path: path.into(),
                    known: known_keys(&defaults, &key),
                    key,
                });
            };
            if slot.is_object() {
                return Err(ConfigFileError::Value {
                    path: path.into(),
                    key,
                    message: "is a table, not a value".into(),
                });
            }
            *slot = value.clone();
            let mut alone = defaults.clone();
            *slot_mut(&mut alone, &key).expect("same shape as merged") = value;
            serde_json::from_value::<Self>(alone).map_err(|e| ConfigFileError::Value {
                path: path.into(),
                key,
                message: e.to_string(),
            })?;
        }
        Ok(serde_json::from_value(merged).expect("every leaf was checked alone"))
    }

    /// The configuration as a TOML file that `from_toml` reads back to the same value (derived
    /// keys left out).
    pub fn to_toml(&self) -> String {
        let mut value = serde_json::to_value(self).expect("the configuration serialises");
        for (key, _) in DERIVED_KEYS {
            let (table, leaf) = key.rsplit_once('.').expect("derived keys are dotted");
            slot_mut(&mut value, table)
                .and_then(Value::as_object_mut)
                .map(|t| t.remove(leaf));
        }
        toml::to_string(&value).expect("the configuration serialises as TOML")
    }
}

/// Every non-table value of `value` with its dotted key, in order.
fn leaves(value: &Value, prefix: &str) -> Vec<(String, Value)> {
    match value {
        Value::Object(map) => map
            .iter()
            .flat_map(|(k, v)| {
                leaves(
                    v,
                    &if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    },
                )
            })
            .collect(),
        _ => vec![(prefix.to_string(), value.clone())],
    }
}

/// The value at dotted `key`, if the configuration has that key.
fn slot_mut<'a>(value: &'a mut Value, key: &str) -> Option<&'a mut Value> {
    key.split('.')
        .try_fold(value, |v, part| v.as_object_mut()?.get_mut(part))
}

/// The keys next to the first unknown part of `key`, for the error message.
fn known_keys(defaults: &Value, key: &str) -> String {
    let mut at = defaults;
    let mut prefix = String::new();
    for part in key.split('.') {
        match at.get(part) {
            Some(next) if next.is_object() => {
                prefix.push_str(part);
                prefix.push('.');
                at = next;
            }
            _ => break,
        }
    }
    let keys: Vec<String> = at
        .as_object()
        .map(|m| m.keys().map(|k| format!("{prefix}{k}")).collect())
        .unwrap_or_default();
    keys.join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> Result<TrainConfig, ConfigFileError> {
        TrainConfig::from_toml(text, Path::new("train.toml"))
    }

    #[test]
    fn an_empty_file_is_the_defaults() {
        assert_eq!(read("").unwrap(), TrainConfig::default());
    }

    #[test]
    fn keys_set_over_the_defaults_and_nothing_else() {
        let config = read("[seg.train]\nepochs = 3\nlr = 1\nredraw = false\n[ae.model]\npoints = 64\n").unwrap();
        let mut expected = TrainConfig::default();
        expected.seg.train.epochs = 3;
        expected.seg.train.lr = 1.0;
        expected.seg.train.redraw = false;
        expected.ae.model.points = 64;
        assert_eq!(config, expected);
    }

    #[test]
    fn defaults_are_the_measured_best() {
        // The README's pipeline is the plain commands: these are the values its table measured.
        let c = TrainConfig::default();
        assert_eq!((c.ae.train.epochs, c.gnn.train.epochs, c.seg.train.epochs), (8, 30, 40));
        assert_eq!(c.seg.train.lr, 1e-3);
        assert!(c.seg.train.cosine && c.seg.train.redraw && c.gnn.train.augment && !c.seg.train.augment);
        assert!(c.ae.train.rotate && c.gnn.train.rotations == 8 && c.gnn.train.members == 3);
        assert_eq!(c.joint.train.seg_like, 2);
        assert_eq!(
            (c.seg.model.shape_neighbours, c.seg.model.pooled_confidence),
            (16, true)
        );
    }

    #[test]
    fn to_toml_reads_back() {
        let mut c = TrainConfig::default();
        c.seg.model.radii = [0.3, 0.5];
        c.gnn.train.augment = false;
        assert_eq!(read(&c.to_toml()).unwrap(), c);
    }

    #[test]
    fn an_unknown_key_is_named_with_its_neighbours() {
        let err = read("[seg.train]\nredraws = true\n").unwrap_err().to_string();
        assert!(err.starts_with("train.toml: unknown key `seg.train.redraws`"), "{err}");
        assert!(err.contains("seg.train.redraw,"), "{err}");
        let err = read("[segment]\nepochs = 3\n").unwrap_err().to_string();
        assert!(
            err.contains("unknown key `segment.epochs` (known here: ae, gnn, joint, seg)"),
            "{err}"
        );
    }

    #[test]
    fn a_wrong_value_names_its_key() {
        let err = read("[seg.train]\nepochs = 1.5\n").unwrap_err().to_string();
        assert!(err.starts_with("train.toml: `seg.train.epochs`: invalid type"), "{err}");
        let err = read("[seg.model]\nradii = [0.1]\n").unwrap_err().to_string();
        assert!(err.starts_with("train.toml: `seg.model.radii`"), "{err}");
        let err = read("seg = 3\n").unwrap_err().to_string();
        assert!(err.contains("`seg`: is a table, not a value"), "{err}");
    }

    #[test]
    fn derived_and_malformed() {
        let err = read("[gnn.model]\nlatent = 64\n").unwrap_err().to_string();
        assert!(err.contains("`gnn.model.latent` is not set in a config file"), "{err}");
        let err = read("[seg.train\n").unwrap_err().to_string();
        assert!(err.starts_with("train.toml: not valid TOML"), "{err}");
    }

    #[test]
    fn every_shipped_config_file_reads() {
        // configs/ holds the files the README's rows name: each must stay readable.
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
        let mut files = Vec::new();
        let mut dirs = vec![root];
        while let Some(dir) = dirs.pop() {
            for entry in std::fs::read_dir(&dir).unwrap() {
                let path = entry.unwrap().path();
                if path.is_dir() {
                    dirs.push(path);
                } else if path.extension().is_some_and(|e| e == "toml") {
                    files.push(path);
                }
            }
        }
        assert!(files.len() >= 8, "{files:?}");
        for file in &files {
            let config = TrainConfig::from_file(file).unwrap_or_else(|e| panic!("{e}"));
            assert_ne!(config, TrainConfig::default(), "{} changes nothing", file.display());
        }
    }
}
