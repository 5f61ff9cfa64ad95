//! A submitted job spec (TOML, or JSON with the same keys) checked the way `generate --job`
//! checks it, plus what only the service asks: inputs under `--allow-input`, a bounded size.
//! `out` and `cache` are the service's (the job's folder), as `--out`/`--cache` flags override
//! a job file's keys; neither is recorded in the manifest, so the bytes do not depend on them.

use std::path::{Path, PathBuf};

use clap::Parser;

use crate::job::{GenerateConfig, JobSpec, DEFAULT_CATALOG_OBJECTS};

/// Why a spec was refused, with the HTTP status it maps to.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    /// Not a job spec, or one `generate --job` would refuse: 400.
    #[error("{0}")]
    Invalid(String),
    /// An input outside every `--allow-input` folder: 403.
    #[error("{0}")]
    Forbidden(String),
    /// More samples than the service accepts in one job: 422.
    #[error("{0}")]
    TooLarge(String),
}

/// A spec the service accepted (its TOML is in `spec_path`): what the job will make.
#[derive(Debug)]
pub struct AcceptedSpec {
    pub name: String,
    /// Objects found x poses: the most samples the job can write.
    pub planned_samples: u64,
}

/// Where an accepted job reads and writes.
pub struct SpecLimits<'a> {
    /// Canonical folders inputs must lie under; empty: only the embedded catalog.
    pub allow_input: &'a [PathBuf],
    pub max_job_samples: u64,
}

/// The body as TOML text: TOML as sent, or JSON (an object of the same keys) re-written as TOML.
pub fn body_to_toml(body: &[u8], content_type: Option<&str>) -> Result<String, SpecError> {
    let text = std::str::from_utf8(body).map_err(|_| SpecError::Invalid("job spec: the body is not UTF-8".into()))?;
    let json = content_type.is_some_and(|c| c.contains("json")) || text.trim_start().starts_with('{');
    if !json {
        return Ok(text.to_string());
    }
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| SpecError::Invalid(format!("job spec: invalid JSON: {e}")))?;
    if !value.is_object() {
        return Err(SpecError::Invalid(
            "job spec: the JSON body must be an object of job keys".into(),
        ));
    }
    let table = toml::Value::try_from(&value)
        .map_err(|e| SpecError::Invalid(format!("job spec: not expressible as a job file: {e}")))?;
    toml::to_string(&table).map_err(|e| SpecError::Invalid(format!("job spec: {e}")))
}

/// Checks `toml` (written to `spec_path` first: the resolver reads job files) as
/// `khfarm generate --job spec_path --out out --cache cache` would, then the service's limits.
pub fn accept(
    toml_text: String,
    spec_path: &Path,
    out: &Path,
    cache: &Path,
    limits: &SpecLimits<'_>,
) -> Result<AcceptedSpec, SpecError> {
    // Parse first so that a bad key is named before any path is looked at.
    let spec: JobSpec =
        toml::from_str(&toml_text).map_err(|e| SpecError::Invalid(format!("invalid job spec: {}", one_line(&e))))?;
    for (key, paths) in [("input", &spec.input), ("mesh_root", &spec.mesh_root)] {
        for path in paths.iter().flatten() {
            check_allowed(key, path, limits.allow_input)?;
        }
    }
    crate::shard::write_atomic(spec_path, toml_text.as_bytes())
        .map_err(|e| SpecError::Invalid(format!("cannot store the job spec: {e}")))?;
    let argv: [&std::ffi::OsStr; 8] = [
        "khfarm".as_ref(),
        "generate".as_ref(),
        "--job".as_ref(),
        spec_path.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--cache".as_ref(),
        cache.as_os_str(),
    ];
    let cli = crate::cli::Cli::try_parse_from(argv).map_err(|e| SpecError::Invalid(e.to_string()))?;
    let crate::cli::Command::Generate(args) = cli.command else {
        unreachable!("the argument list names generate")
    };
    let config = GenerateConfig::resolve(&args).map_err(|e| SpecError::Invalid(format!("{e:#}")))?;
    let objects = count_objects(&config)?;
    let planned_samples = objects as u64 * config.poses as u64;
    if planned_samples > limits.max_job_samples {
        return Err(SpecError::TooLarge(format!(
            "job spec: {objects} objects x {} poses = {planned_samples} samples, more than this service's --max-job-samples {}",
            config.poses, limits.max_job_samples
        )));
    }
    Ok(AcceptedSpec {
        name: config.name,
        planned_samples,
    })
}

/// An input path must exist and, resolved (links followed), lie under an allowed folder.
fn check_allowed(key: &str, path: &Path, allow: &[PathBuf]) -> Result<(), SpecError> {
    if allow.is_empty() {
        return Err(SpecError::Forbidden(format!(
            "job spec: {key} {}: this service accepts no inputs (start it with --allow-input DIR); omit {key} for the embedded catalog",
            path.display()
        )));
    }
    let canonical = path
        .canonicalize()
        .map_err(|e| SpecError::Invalid(format!("job spec: {key} {}: {e}", path.display())))?;
    if allow.iter().any(|dir| canonical.starts_with(dir)) {
        Ok(())
    } else {
        Err(SpecError::Forbidden(format!(
            "job spec: {key} {} is not under a folder this service allows (--allow-input)",
            path.display()
        )))
    }
}

/// How many objects the plan will hold at most, without parsing them.
fn count_objects(config: &GenerateConfig) -> Result<usize, SpecError> {
    if config.input.is_empty() {
        return Ok(config.objects.unwrap_or(DEFAULT_CATALOG_OBJECTS));
    }
    let mut found = 0;
    for input in &config.input {
        found += crate::urdf::object::discover(input)
            .map_err(|e| SpecError::Invalid(format!("job spec: cannot read input {}: {e}", input.display())))?
            .len();
    }
    Ok(config.objects.map_or(found, |n| n.min(found)))
}

fn one_line(e: &impl std::fmt::Display) -> String {
    e.to_string().split_whitespace().collect::<Vec<_>>().join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_bodies_become_the_same_toml_keys() {
        let toml = body_to_toml(br#"{"objects": 3, "poses": 2, "categories": ["Lamp"]}"#, None).unwrap();
        let spec: JobSpec = toml::from_str(&toml).unwrap();
        assert_eq!((spec.objects, spec.poses), (Some(3), Some(2)));
        assert_eq!(spec.categories.unwrap(), ["Lamp"]);
        assert!(matches!(
            body_to_toml(b"[1, 2]", Some("application/json")),
            Err(SpecError::Invalid(_))
        ));
        assert!(matches!(
            body_to_toml(b"{\"poses\": null}", None),
            Err(SpecError::Invalid(_))
        ));
        assert!(matches!(body_to_toml(&[0xff, 0xfe], None), Err(SpecError::Invalid(_))));
        assert_eq!(
            body_to_toml(b"poses = 2\n", Some("application/toml")).unwrap(),
            "poses = 2\n"
        );
    }

    #[test]
    fn specs_are_checked_like_job_files_and_bounded() {
        let dir = tempfile::tempdir().unwrap();
        let (spec, out, cache) = (
            dir.path().join("spec.toml"),
            dir.path().join("out"),
            dir.path().join("c"),
        );
        let limits = SpecLimits {
            allow_input: &[],
            max_job_samples: 100,
        };
        let ok = accept("objects = 4\nposes = 3\n".into(), &spec, &out, &cache, &limits).unwrap();
        assert_eq!(ok.planned_samples, 12);
        let typo = accept("posess = 3\n".into(), &spec, &out, &cache, &limits).unwrap_err();
        assert!(
            matches!(typo, SpecError::Invalid(ref m) if m.contains("posess")),
            "{typo}"
        );
        let zero = accept("poses = 0\n".into(), &spec, &out, &cache, &limits).unwrap_err();
        assert!(
            matches!(zero, SpecError::Invalid(ref m) if m.contains("--poses")),
            "{zero}"
        );
        let big = accept("objects = 40\nposes = 18\n".into(), &spec, &out, &cache, &limits).unwrap_err();
        assert!(matches!(big, SpecError::TooLarge(_)), "{big}");
        let input = format!("input = [\"{}\"]\n", dir.path().display());
        assert!(matches!(
            accept(input.clone(), &spec, &out, &cache, &limits),
            Err(SpecError::Forbidden(_))
        ));
        let elsewhere = tempfile::tempdir().unwrap();
        let allow = [elsewhere.path().canonicalize().unwrap()];
        let limits = SpecLimits {
            allow_input: &allow,
            max_job_samples: 100,
        };
        assert!(matches!(
            accept(input, &spec, &out, &cache, &limits),
            Err(SpecError::Forbidden(_))
        ));
        let climb = format!("input = [\"{}/..\"]\n", elsewhere.path().display());
        assert!(matches!(
            accept(climb, &spec, &out, &cache, &limits),
            Err(SpecError::Forbidden(_))
        ));
    }
}
