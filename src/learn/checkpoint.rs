//! One training stage's checkpoint folder, `RUN_DIR/<stage>/`: the model (`model.bpk`, burn's
//! burnpack), the optimizer state (`optim.bin`) and `state.json` (epochs done and the stage's
//! configuration). Files are written to a temporary name and renamed, so a run killed mid-save
//! keeps its previous checkpoint; resuming with another configuration is refused. A stage may
//! start from another run's trained model (`start_from`, fine-tuning): its weights are copied to
//! `init.bpk`, which a fresh stage loads instead of a random initialisation.

use std::path::{Path, PathBuf};

use anyhow::Context;
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use serde::de::DeserializeOwned;
use serde::Serialize;

#[derive(Serialize, serde::Deserialize)]
struct State<C> {
    epochs_done: usize,
    config: C,
}

/// Epochs done in the stage folder `dir` (`None` when it has no `state.json`); an error when
/// they were trained with another configuration than `config`.
fn matching_state<C: DeserializeOwned + PartialEq + std::fmt::Debug>(
    dir: &Path,
    config: &C,
) -> anyhow::Result<Option<usize>> {
    let state_path = dir.join("state.json");
    let Ok(text) = std::fs::read_to_string(&state_path) else {
        return Ok(None);
    };
    let state: State<C> = serde_json::from_str(&text).with_context(|| format!("corrupt {}", state_path.display()))?;
    anyhow::ensure!(
        state.config == *config,
        "{} was trained with {:?}; this run asks for {:?} (use another --out)",
        dir.display(),
        state.config,
        config
    );
    Ok(Some(state.epochs_done))
}

pub struct Checkpoint {
    dir: PathBuf,
}

impl Checkpoint {
    /// Creates `run_dir/stage/` if needed.
    pub fn create(run_dir: &Path, stage: &str) -> anyhow::Result<Self> {
        let dir = run_dir.join(stage);
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        Ok(Self { dir })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Whether `run_dir/stage/` already holds `epochs` epochs trained with `config` (so that a
    /// finished stage skips preparing its data); an error if it was trained with another one.
    pub fn completed<C: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug>(
        run_dir: &Path,
        stage: &str,
        config: &C,
        epochs: usize,
    ) -> anyhow::Result<bool> {
        Ok(matching_state(&run_dir.join(stage), config)?.is_some_and(|done| done >= epochs))
    }

    /// Makes the fresh stage `run_dir/stage/` start from the trained model of
    /// `from_run/stage/` (its weights: not its optimizer state, epochs or schedule), copied to
    /// `run_dir/stage/init.bpk`. A stage that already has a checkpoint of its own resumes from
    /// it instead (returns false). Refused when `from_run` has no such stage, or trained it
    /// with another model configuration than `config`.
    pub fn start_from<C: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug>(
        run_dir: &Path,
        stage: &str,
        from_run: &Path,
        config: &C,
    ) -> Result<bool, StartFromError> {
        Self::start_from_stage(run_dir, stage, from_run, stage, config)
    }

    /// `start_from` with the weights of another stage folder of `from_run` (`from_stage`):
    /// a graph-network ensemble member that the other run does not have starts from its
    /// first network.
    pub fn start_from_stage<C: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug>(
        run_dir: &Path,
        stage: &str,
        from_run: &Path,
        from_stage: &str,
        config: &C,
    ) -> Result<bool, StartFromError> {
        let dir = run_dir.join(stage);
        if dir.join("state.json").exists() {
            return Ok(false);
        }
        let from = from_run.join(from_stage);
        let mismatch = |reason: String| StartFromError {
            from: from.display().to_string(),
            reason,
        };
        let text = std::fs::read_to_string(from.join("state.json"))
            .map_err(|_| mismatch(format!("no trained `{from_stage}` stage there (no state.json)")))?;
        let state: State<C> = serde_json::from_str(&text)
            .map_err(|e| mismatch(one_line(&format!("its state.json does not parse: {e}"))))?;
        if state.config != *config {
            return Err(mismatch(one_line(&format!(
                "trained with {:?}; this run asks for {:?}",
                state.config, config
            ))));
        }
        let copy = || -> std::io::Result<()> {
            std::fs::create_dir_all(&dir)?;
            crate::shard::write_atomic(&dir.join(INIT_FILE), &std::fs::read(from.join("model.bpk"))?)
        };
        copy().map_err(|e| mismatch(format!("cannot copy its model.bpk: {e}")))?;
        Ok(true)
    }

    /// Loads model and optimizer state if this stage was trained before (with the same
    /// configuration); returns the number of epochs already done (0 for a fresh stage). A
    /// fresh stage with an `init.bpk` (`start_from`) starts from its weights.
    pub fn resume<M: Module, C: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug>(
        &self,
        model: M,
        optim: ModuleOptimizer,
        config: &C,
    ) -> anyhow::Result<(M, ModuleOptimizer, usize)> {
        let Some(epochs_done) = matching_state(&self.dir, config)? else {
            let init = self.dir.join(INIT_FILE);
            if !init.exists() {
                return Ok((model, optim, 0));
            }
            let model = model
                .try_load_file(&init)
                .with_context(|| format!("cannot load {} (the model to start from)", init.display()))?;
            return Ok((model, optim, 0));
        };
        let model = model
            .try_load_file(self.dir.join("model.bpk"))
            .with_context(|| format!("cannot load {}", self.dir.join("model.bpk").display()))?;
        let optim = optim
            .load(self.dir.join("optim.bin"))
            .with_context(|| format!("cannot load {}", self.dir.join("optim.bin").display()))?;
        Ok((model, optim, epochs_done))
    }

    pub fn save<M: Module, C: Serialize>(
        &self,
        model: &M,
        optim: &ModuleOptimizer,
        config: &C,
        epochs_done: usize,
    ) -> anyhow::Result<()> {
        let renamed = |name: &str, write: &dyn Fn(&Path) -> anyhow::Result<()>| -> anyhow::Result<()> {
            let tmp = self.dir.join(format!("{name}.tmp"));
            write(&tmp).with_context(|| format!("cannot save {}", tmp.display()))?;
            std::fs::rename(&tmp, self.dir.join(name)).with_context(|| format!("cannot rename {}", tmp.display()))
        };
        renamed("model.bpk", &|p| Ok(model.clone().save_file(p)?))?;
        renamed("optim.bin", &|p| write_optimizer(optim, p))?;
        crate::shard::write_atomic(
            &self.dir.join("state.json"),
            serde_json::to_string(&State { epochs_done, config })?.as_bytes(),
        )?;
        // The stage now resumes from its own checkpoint; the copied start is not needed.
        let _ = std::fs::remove_file(self.dir.join(INIT_FILE));
        Ok(())
    }

    /// For inference: the trained model of `run_dir/stage/` and its configuration.
    pub fn load_trained<M: Module, C: DeserializeOwned>(
        run_dir: &Path,
        stage: &str,
        build: impl FnOnce(&C) -> M,
    ) -> anyhow::Result<(M, C, usize)> {
        let dir = run_dir.join(stage);
        let state_path = dir.join("state.json");
        let text = std::fs::read_to_string(&state_path).with_context(|| {
            format!(
                "{} has no trained `{stage}` stage (missing {}); run `khfarm train --stage {stage}` first",
                run_dir.display(),
                state_path.display()
            )
        })?;
        let foreign = |file: &Path, reason: &dyn std::fmt::Display| ForeignStage {
            run: run_dir.display().to_string(),
            stage: stage.to_string(),
            reason: one_line(&format!("{}: {reason}", file.display())),
        };
        let state: State<C> = serde_json::from_str(&text).map_err(|e| foreign(&state_path, &e))?;
        let model_path = dir.join("model.bpk");
        let model = unseeded(|| build(&state.config))
            .try_load_file(&model_path)
            .map_err(|e| foreign(&model_path, &e))?;
        Ok((model, state.config, state.epochs_done))
    }
}

/// The weights `Checkpoint::start_from` copies into a fresh stage folder.
const INIT_FILE: &str = "init.bpk";

/// Another run's stage that this run cannot start from (`train --init-from`): it is missing,
/// damaged, or trained with another model configuration. The user named it, so commands exit
/// 2 for it (`commands::is_usage`).
#[derive(Debug, thiserror::Error)]
#[error("--init-from {from}: {reason}")]
pub struct StartFromError {
    pub from: String,
    pub reason: String,
}

/// A trained stage this khfarm cannot read: its `state.json` does not parse into this build's
/// configuration, or its `model.bpk` does not fit this build's layers (a run trained by
/// another version), or the files are damaged. The run folder the user named is at fault, so
/// commands exit 2 for it, as for a bad flag (`commands::is_usage`).
#[derive(Debug, thiserror::Error)]
#[error("{run}: its `{stage}` stage does not load in this khfarm (trained by another version?): retrain it with `khfarm train --stage {stage}` ({reason})")]
pub struct ForeignStage {
    pub run: String,
    pub stage: String,
    pub reason: String,
}

/// The first line of `text`, at most 160 characters: reasons from serde and burn can run long.
fn one_line(text: &str) -> String {
    let line = text.lines().next().unwrap_or_default();
    match line.char_indices().nth(160) {
        Some((end, _)) => format!("{}...", &line[..end]),
        None => line.to_string(),
    }
}

/// Appends one line to `path` (the run's `metrics.jsonl`) and syncs it.
pub fn append_line(path: &Path, line: &str) -> anyhow::Result<()> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    writeln!(f, "{line}")?;
    f.sync_all()?;
    Ok(())
}

/// burn's CPU backend keeps one process-wide generator, which every parameter initialisation
/// draws from, and burn initialises a parameter lazily, on its first use. So every model this
/// crate builds is built and initialised (every parameter touched) under one lock: no build on
/// another thread (tests run side by side) can draw between a seed and the draws it seeds, and
/// no draw is left for later, when another thread may have seeded the generator again.
/// (`training_on_two_threads_matches_one_thread` failed in about one run in ten of the whole
/// suite while parameters were first drawn at the first forward pass, outside any lock.)
static BUILD: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn build_lock() -> std::sync::MutexGuard<'static, ()> {
    BUILD.lock().unwrap_or_else(|e| e.into_inner())
}

/// Writes the optimizer's state as `ModuleOptimizer::save` does, with the state tensors in name
/// order: burn lists them in the order of a hash map whose seed changes from process to process,
/// so the same state was written in another layout every run. `ModuleOptimizer::load` reads
/// either.
fn write_optimizer(optim: &ModuleOptimizer, path: &Path) -> anyhow::Result<()> {
    let reader = burn_pack::Reader::from_bytes(optim.to_record().into_bytes()?)?;
    let scalars = reader.scalars().clone();
    let metadata = reader.metadata().clone();
    let mut tensors = reader.into_tensors()?;
    tensors.sort_by(|a, b| a.name.cmp(&b.name));
    let mut writer = burn_pack::Writer::new(tensors);
    for (key, value) in &scalars {
        writer = writer.with_scalar(key, *value);
    }
    for (key, value) in &metadata {
        writer = writer.with_metadata(key, value);
    }
    std::fs::write(path, &*writer.into_bytes()?)?;
    Ok(())
}

/// Touches every parameter of a module, which initialises the lazy ones.
struct Initialise;

impl burn::module::ModuleVisitor for Initialise {
    fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<burn::tensor::Tensor<D>>) {
        let _ = param.base();
    }

    fn visit_int<const D: usize>(&mut self, param: &burn::module::Param<burn::tensor::Tensor<D, burn::tensor::Int>>) {
        let _ = param.base();
    }

    fn visit_bool<const D: usize>(&mut self, param: &burn::module::Param<burn::tensor::Tensor<D, burn::tensor::Bool>>) {
        let _ = param.base();
    }
}

/// Gives every parameter of a module, in visiting order, an id drawn from the build's seed.
/// burn draws a parameter's id (`ParamId::new`) from a generator no seed reaches, and the id is
/// written into `model.bpk` and keys the optimizer's state in `optim.bin`: without this, two
/// runs of the same stage with the same seed wrote the same weights under other ids.
struct NumberParams {
    seed: u64,
    next: u64,
}

impl NumberParams {
    fn id(&mut self) -> burn::module::ParamId {
        self.next += 1;
        burn::module::ParamId::from(crate::kinematics::pose::derive_seed(
            self.seed,
            &[PARAM_ID_KEY, self.next],
        ))
    }
}

/// "paramid": keeps the ids' draws apart from the weights' and the data's.
const PARAM_ID_KEY: u64 = 0x0070_6172_616d_6964;

impl burn::module::ModuleMapper for NumberParams {
    fn map_float<const D: usize>(
        &mut self,
        mut param: burn::module::Param<burn::tensor::Tensor<D>>,
    ) -> burn::module::Param<burn::tensor::Tensor<D>> {
        param.id = self.id();
        param
    }

    fn map_int<const D: usize>(
        &mut self,
        mut param: burn::module::Param<burn::tensor::Tensor<D, burn::tensor::Int>>,
    ) -> burn::module::Param<burn::tensor::Tensor<D, burn::tensor::Int>> {
        param.id = self.id();
        param
    }

    fn map_bool<const D: usize>(
        &mut self,
        mut param: burn::module::Param<burn::tensor::Tensor<D, burn::tensor::Bool>>,
    ) -> burn::module::Param<burn::tensor::Tensor<D, burn::tensor::Bool>> {
        param.id = self.id();
        param
    }
}

/// Builds a model with burn's parameter initialisation seeded by `seed`, and its parameters'
/// ids drawn from it too, so that the saved model and optimizer state repeat byte for byte.
pub fn seeded<M: Module>(device: &burn::tensor::Device, seed: u64, build: impl FnOnce() -> M) -> M {
    let _guard = build_lock();
    device.seed(seed);
    let model = build();
    model.visit(&mut Initialise);
    model.map(&mut NumberParams { seed, next: 0 })
}

/// Builds a model whose initial weights do not matter (loaded over, or any will do): it still
/// draws from the generator, so it is built and initialised under the same lock as [`seeded`].
pub fn unseeded<M: Module>(build: impl FnOnce() -> M) -> M {
    let _guard = build_lock();
    let model = build();
    model.visit(&mut Initialise);
    model
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::backend::Device;
    use burn::nn::{Linear, LinearConfig};

    fn weights(layer: &Linear) -> Vec<f32> {
        layer.weight.val().into_data().try_to_vec().unwrap()
    }

    // A seeded build gives the same weights while another thread builds and uses models
    // without a seed (as a loaded stage or a test's model does): both builds draw every
    // parameter under the same lock, so no draw falls between a seed and the draws it seeds.
    #[test]
    fn seeded_builds_repeat_while_other_threads_build_models() {
        let device = Device::flex();
        let build = || weights(&seeded(&device, 7, || LinearConfig::new(64, 64).init(&device)));
        let expected = build();
        use std::sync::atomic::{AtomicUsize, Ordering};
        let (other_builds, stop) = (AtomicUsize::new(0), std::sync::atomic::AtomicBool::new(false));
        std::thread::scope(|scope| {
            scope.spawn(|| {
                while !stop.load(Ordering::Relaxed) {
                    // Used after the build, as a test's model is.
                    let _ = weights(&unseeded(|| LinearConfig::new(16, 16).init(&device)));
                    other_builds.fetch_add(1, Ordering::Relaxed);
                }
            });
            let started = std::time::Instant::now();
            while other_builds.load(Ordering::Relaxed) == 0 && started.elapsed().as_secs() < 10 {
                std::thread::yield_now();
            }
            // Counted, not asserted, inside the scope: a panic there would leave the other
            // thread building forever.
            let repeats = (0..500).filter(|_| build() == expected).count();
            stop.store(true, Ordering::Relaxed);
            assert_eq!(repeats, 500, "seeded builds that gave the first build's weights");
        });
        assert!(
            other_builds.load(Ordering::Relaxed) > 0,
            "the other thread built models"
        );
    }

    // A fresh stage started from another run's stage loads that run's weights (not its own
    // seeded initialisation) at epoch 0 with a fresh optimizer; once it saves a checkpoint of its
    // own the copied start goes, and starting again resumes instead. Another configuration
    // or a missing stage is refused.
    #[test]
    fn a_stage_starts_from_another_runs_weights_then_resumes_its_own() {
        let tmp = tempfile::tempdir().unwrap();
        let (from_run, run) = (tmp.path().join("from"), tmp.path().join("run"));
        let device = Device::flex();
        let build = |seed| seeded(&device, seed, || LinearConfig::new(3, 4).init(&device));
        let config = (3usize, 4usize);
        let trained = build(1);
        let from = Checkpoint::create(&from_run, "ae").unwrap();
        from.save(&trained, &burn::optim::AdamConfig::new().init(), &config, 5)
            .unwrap();

        assert!(Checkpoint::start_from(&run, "ae", &from_run, &config).unwrap());
        let stage = Checkpoint::create(&run, "ae").unwrap();
        let fresh = build(2);
        assert_ne!(weights(&fresh), weights(&trained));
        let (loaded, optim, start) = stage
            .resume(fresh, burn::optim::AdamConfig::new().init(), &config)
            .unwrap();
        assert_eq!((weights(&loaded), start), (weights(&trained), 0));
        stage.save(&loaded, &optim, &config, 1).unwrap();
        assert!(!run.join("ae").join(INIT_FILE).exists());
        assert!(!Checkpoint::start_from(&run, "ae", &from_run, &config).unwrap());

        let other = tmp.path().join("other");
        let err = Checkpoint::start_from(&other, "ae", &from_run, &(3usize, 5usize)).unwrap_err();
        assert!(
            err.to_string()
                .contains("trained with (3, 4); this run asks for (3, 5)"),
            "{err}"
        );
        let err = Checkpoint::start_from(&other, "gnn", &from_run, &config).unwrap_err();
        assert!(err.to_string().contains("no trained `gnn` stage there"), "{err}");
        assert!(!other.join("ae").join(INIT_FILE).exists());
    }
}
