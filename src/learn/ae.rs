//! The part autoencoder: a PointNet encoder over a part's normalised points (shared per-point
//! MLP 3-64-128-256, max-pool, linear to the latent) and an MLP decoder back to a fixed number
//! of points, trained with the symmetric Chamfer distance and Nesterov SGD (lr 1e-3). Its
//! encoder is the graph network's node encoder (the method's pre-training stage).

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig, Relu};
use burn::tensor::{Device, Tensor};

use burn::data::dataset::Dataset;

use super::checkpoint::{append_line, seeded, Checkpoint};
use super::graph_data::rotated_about_z;

/// Sizes of the autoencoder (`[ae.model]` of a train config file). Every field documents its
/// default.
#[derive(Config, Debug, PartialEq)]
pub struct AeConfig {
    /// Points per part, in and out. Default: 256.
    #[config(default = 256)]
    pub points: usize,
    /// Latent size (the node feature). Default: 128.
    #[config(default = 128)]
    pub latent: usize,
}

impl Default for AeConfig {
    fn default() -> Self {
        Self::new()
    }
}

#[derive(Module, Debug)]
pub struct PointNetEncoder {
    mlp1: Linear,
    mlp2: Linear,
    mlp3: Linear,
    head: Linear,
    relu: Relu,
}

impl PointNetEncoder {
    pub fn new(latent: usize, device: &Device) -> Self {
        Self {
            mlp1: LinearConfig::new(3, 64).init(device),
            mlp2: LinearConfig::new(64, 128).init(device),
            mlp3: LinearConfig::new(128, 256).init(device),
            head: LinearConfig::new(256, latent).init(device),
            relu: Relu::new(),
        }
    }

    /// [batch, points, 3] -> [batch, latent]
    pub fn forward(&self, points: Tensor<3>) -> Tensor<2> {
        // The shared per-point MLP as plain matrix products over all b x n points (one GEMM
        // per layer instead of a batched one per cloud).
        let [b, n, _] = points.dims();
        let x = self.relu.forward(self.mlp1.forward(points.reshape([b * n, 3]))); // [b n, 64]
        let x = self.relu.forward(self.mlp2.forward(x)); // [b n, 128]
        let x = self.relu.forward(self.mlp3.forward(x)).reshape([b, n, 256]);
        let pooled: Tensor<2> = x.max_dim(1).squeeze_dim(1); // [b, 256]
        self.head.forward(pooled) // [b, latent]
    }
}

#[derive(Module, Debug)]
pub struct PartAutoencoder {
    pub encoder: PointNetEncoder,
    dec1: Linear,
    dec2: Linear,
    dec3: Linear,
    relu: Relu,
    points: usize,
}

impl PartAutoencoder {
    pub fn new(config: &AeConfig, device: &Device) -> Self {
        Self {
            encoder: PointNetEncoder::new(config.latent, device),
            dec1: LinearConfig::new(config.latent, 256).init(device),
            dec2: LinearConfig::new(256, 512).init(device),
            dec3: LinearConfig::new(512, config.points * 3).init(device),
            relu: Relu::new(),
            points: config.points,
        }
    }

    /// [batch, points, 3] -> [batch, points, 3]
    pub fn forward(&self, points: Tensor<3>) -> Tensor<3> {
        let [b, _, _] = points.dims();
        let z = self.encoder.forward(points); // [b, latent]
        let y = self.relu.forward(self.dec1.forward(z));
        let y = self.relu.forward(self.dec2.forward(y));
        self.dec3.forward(y).reshape([b, self.points, 3])
    }
}

/// Symmetric Chamfer distance (mean squared nearest-neighbour distance both ways), averaged
/// over the batch. x: [b, n, 3], y: [b, m, 3] -> scalar.
///
/// The nearest neighbours are found on the values alone (the [b, n, m] distance matrix is
/// built outside the autodiff graph); the loss is then the squared distances to the gathered
/// neighbours, whose gradient is the one through `min` (the selected pair's) without the
/// backward pass over the whole matrix.
pub fn chamfer(x: Tensor<3>, y: Tensor<3>) -> Tensor<1> {
    let ([b, n, _], [_, m, _]) = (x.dims(), y.dims());
    let (xd, yd) = (x.clone().detach(), y.clone().detach());
    let xx = xd.clone().powi_scalar(2).sum_dim(2); // [b, n, 1]
    let yy = yd.clone().powi_scalar(2).sum_dim(2).swap_dims(1, 2); // [b, 1, m]
    let d = xd.matmul(yd.swap_dims(1, 2).mul_scalar(-2.0)) + xx + yy; // squared distances
    let nearest_in_y = d.clone().argmin(2).expand([b, n, 3]); // [b, n, 3]
    let nearest_in_x = d.argmin(1).swap_dims(1, 2).expand([b, m, 3]); // [b, m, 3]
    let y_near = y.clone().gather(1, nearest_in_y);
    let x_near = x.clone().gather(1, nearest_in_x);
    let x_to_y = (x - y_near).powi_scalar(2).sum_dim(2).mean();
    let y_to_x = (y - x_near).powi_scalar(2).sum_dim(2).mean();
    x_to_y + y_to_x
}

/// How the autoencoder is trained (`[ae.train]` of a train config file). Every field documents
/// its default.
#[derive(Config, Debug, PartialEq)]
pub struct AeTrainOptions {
    /// Passes over the training parts. Default: 8 (the README's measured runs: the Chamfer loss
    /// has flattened by then, 1.4 min on the catalog).
    #[config(default = 8)]
    pub epochs: usize,
    /// Parts per step. Default: 32.
    #[config(default = 32)]
    pub batch: usize,
    /// Learning rate of Nesterov SGD (momentum 0.9). Default: 1e-3.
    #[config(default = 1e-3)]
    pub lr: f64,
    /// Seed of part sampling and shuffling. Default: 0.
    #[config(default = 0)]
    pub seed: u64,
    /// Poses per object whose parts are used (a part's shape repeats across poses; only its
    /// orientation changes). Default: 3.
    #[config(default = 3)]
    pub poses_per_object: u32,
    /// Rotate every training part about the z (up) axis by a random angle, seeded per part
    /// and epoch, so that the encoder knows a part's shape whichever way it faces (real
    /// objects face another way than the catalog's: README, "Why real objects fail").
    /// Default: true.
    #[config(default = true)]
    pub rotate: bool,
}

impl Default for AeTrainOptions {
    fn default() -> Self {
        Self::new()
    }
}

/// One line of `metrics.jsonl`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct EpochLog {
    pub stage: String,
    pub epoch: usize,
    pub loss: f64,
    pub steps: usize,
    pub parts_per_s: f64,
}

/// burn `Batcher`: parts (each `points` normalised points) to a [parts, points, 3] tensor.
#[derive(Debug, Clone)]
pub struct PartBatcher;

impl burn::data::dataloader::batcher::Batcher<Vec<[f32; 3]>, Tensor<3>> for PartBatcher {
    fn batch(&self, items: Vec<Vec<[f32; 3]>>, device: &Device) -> Tensor<3> {
        let n = items.first().map_or(0, Vec::len);
        assert!(
            items.iter().all(|p| p.len() == n),
            "parts of a batch have {n} points each"
        );
        let flat: Vec<f32> = items.iter().flat_map(|p| p.iter().flatten().copied()).collect();
        Tensor::<3>::from_data(burn::tensor::TensorData::new(flat, [items.len(), n, 3]), device)
    }
}

/// Trains (or resumes training of) the autoencoder on `parts` (any burn `Dataset` of parts,
/// each `config.points` normalised points) in `run_dir/ae/`, appending one `EpochLog` per
/// epoch to `run_dir/metrics.jsonl`. Returns the logs of the epochs run now. `on_step` sees
/// every optimiser step (epoch, step, loss); `on_epoch` each epoch's log once it is written.
pub fn train_ae<E: std::error::Error + Send + Sync + 'static>(
    parts: &impl Dataset<Vec<[f32; 3]>, E>,
    config: &AeConfig,
    opts: &AeTrainOptions,
    run_dir: &std::path::Path,
    device: &Device,
    mut on_step: impl FnMut(usize, usize, f64),
    mut on_epoch: impl FnMut(&EpochLog),
) -> anyhow::Result<Vec<EpochLog>> {
    use burn::data::dataloader::batcher::Batcher;
    use burn::optim::{momentum::MomentumConfig, GradientsParams, SgdConfig};

    anyhow::ensure!(
        !parts.is_empty(),
        "no training parts: the dataset's train split has no part with points"
    );
    let checkpoint = Checkpoint::create(run_dir, "ae")?;
    let device = device.clone().autodiff();
    let model = seeded(
        &device,
        crate::kinematics::pose::derive_seed(opts.seed, &[0x6165]),
        || PartAutoencoder::new(config, &device),
    );
    let optim = SgdConfig::new()
        .with_momentum(Some(MomentumConfig {
            momentum: 0.9,
            dampening: 0.0,
            nesterov: true,
        }))
        .init();
    let (mut model, mut optim, start) = checkpoint.resume(model, optim, config)?;
    let mut logs = Vec::new();
    for epoch in start..opts.epochs {
        let clock = std::time::Instant::now();
        let (mut sum, mut steps) = (0.0, 0);
        for chunk in super::data::epoch_order(parts.len(), opts.seed, &[], epoch).chunks(opts.batch.max(1)) {
            let mut items = chunk.iter().map(|&i| parts.get(i)).collect::<Result<Vec<_>, E>>()?;
            if opts.rotate {
                for (item, &i) in items.iter_mut().zip(chunk) {
                    *item = rotated_about_z(item, part_angle(opts.seed, epoch, i));
                }
            }
            anyhow::ensure!(
                items.iter().all(|p| p.len() == config.points),
                "a training part does not have {} points",
                config.points
            );
            let x = PartBatcher.batch(items, &device);
            let loss = chamfer(x.clone(), model.forward(x));
            let value: f64 = loss.clone().into_scalar::<f32>() as f64;
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(opts.lr, model, grads);
            sum += value;
            steps += 1;
            on_step(epoch, steps, value);
        }
        let secs = clock.elapsed().as_secs_f64();
        let log = EpochLog {
            stage: "ae".into(),
            epoch,
            loss: sum / steps.max(1) as f64,
            steps,
            parts_per_s: parts.len() as f64 / secs.max(1e-9),
        };
        checkpoint.save(&model, &optim, config, epoch + 1)?;
        append_line(&run_dir.join("metrics.jsonl"), &serde_json::to_string(&log)?)?;
        on_epoch(&log);
        logs.push(log);
    }
    Ok(logs)
}

/// The seeded rotation of training part `i` in `epoch` (radians, uniform in [0, 2 pi)).
fn part_angle(seed: u64, epoch: usize, i: usize) -> f32 {
    use rand::{Rng, SeedableRng};
    let seed = crate::kinematics::pose::derive_seed(seed, &[0x6165, 0x726f74, epoch as u64, i as u64]);
    rand_chacha::ChaCha8Rng::seed_from_u64(seed).random_range(0.0..std::f32::consts::TAU)
}

/// The trained autoencoder's encoder and configuration, on `device`.
pub fn load_encoder(run_dir: &std::path::Path, device: &Device) -> anyhow::Result<(PointNetEncoder, AeConfig)> {
    let (model, config, _) = Checkpoint::load_trained(run_dir, "ae", |c: &AeConfig| PartAutoencoder::new(c, device))?;
    Ok((model.encoder, config))
}

#[cfg(test)]
mod tests {
    use super::*;

    // Chamfer distance by hand: x = {(0,0,0), (1,0,0)}, y = {(0,0,0)}: x->y mean (0 + 1) / 2,
    // y->x 0: 0.5. Identical sets: 0.
    #[test]
    fn chamfer_by_hand() {
        let device = Device::flex();
        let x = Tensor::<3>::from_data(
            burn::tensor::TensorData::new(vec![0f32, 0., 0., 1., 0., 0.], [1, 2, 3]),
            &device,
        );
        let y = Tensor::<3>::from_data(burn::tensor::TensorData::new(vec![0f32, 0., 0.], [1, 1, 3]), &device);
        let v: f32 = chamfer(x.clone(), y).into_scalar();
        assert!((v - 0.5).abs() < 1e-6, "{v}");
        let v: f32 = chamfer(x.clone(), x).into_scalar();
        assert!(v.abs() < 1e-6, "{v}");
    }

    // Against the textbook form (min over the full distance matrix, differentiated through
    // `min`): same value, same gradients on random clouds (no ties).
    #[test]
    fn chamfer_matches_the_full_matrix_form_and_its_gradients() {
        use rand::{Rng, SeedableRng};
        let device = Device::flex().autodiff();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let mut cloud = |n: usize| {
            Tensor::<3>::from_data(
                burn::tensor::TensorData::new(
                    (0..2 * n * 3)
                        .map(|_| rng.random_range(-1.0f32..1.0))
                        .collect::<Vec<_>>(),
                    [2, n, 3],
                ),
                &device,
            )
            .require_grad()
        };
        let (x, y) = (cloud(7), cloud(5));
        let full = {
            let d = (x.clone().reshape([2, 7, 1, 3]) - y.clone().reshape([2, 1, 5, 3]))
                .powi_scalar(2)
                .sum_dim(3)
                .reshape([2, 7, 5]);
            d.clone().min_dim(2).mean() + d.min_dim(1).mean()
        };
        let fast = chamfer(x.clone(), y.clone());
        let (a, b): (f32, f32) = (full.clone().into_scalar(), fast.clone().into_scalar());
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        let (gf, gc) = (full.backward(), fast.backward());
        for t in [&x, &y] {
            let (u, v): (Vec<f32>, Vec<f32>) = (
                t.grad(&gf).unwrap().into_data().try_to_vec().unwrap(),
                t.grad(&gc).unwrap().into_data().try_to_vec().unwrap(),
            );
            assert!(u.iter().zip(&v).all(|(p, q)| (p - q).abs() < 1e-5), "{u:?} vs {v:?}");
        }
    }

    // Overfitting a handful of parts: the loss falls by more than half, and a resumed run
    // continues from the saved epoch instead of starting over.
    #[test]
    fn training_lowers_the_loss_and_resumes() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let config = AeConfig { points: 64, latent: 32 };
        // Four parts: points on segments along x, y, z and a diagonal, in the unit ball.
        let parts: Vec<Vec<[f32; 3]>> = (0..4)
            .map(|k| {
                (0..64)
                    .map(|_| {
                        let t: f32 = rng.random_range(-1.0..1.0);
                        match k {
                            0 => [t, 0.0, 0.0],
                            1 => [0.0, t, 0.0],
                            2 => [0.0, 0.0, t],
                            _ => [t * 0.57, t * 0.57, t * 0.57],
                        }
                    })
                    .collect()
            })
            .collect();
        let tmp = tempfile::tempdir().unwrap();
        let opts = AeTrainOptions {
            epochs: 60,
            batch: 4,
            lr: 0.05,
            seed: 0,
            poses_per_object: 1,
            rotate: false,
        };
        let parts = burn::data::dataset::InMemDataset::new(parts);
        let logs = train_ae(
            &parts,
            &config,
            &AeTrainOptions {
                epochs: 30,
                ..opts.clone()
            },
            tmp.path(),
            &Device::flex(),
            |_, _, _| {},
            |_| {},
        )
        .unwrap();
        assert_eq!(logs.len(), 30);
        let resumed = train_ae(
            &parts,
            &config,
            &opts,
            tmp.path(),
            &Device::flex(),
            |_, _, _| {},
            |_| {},
        )
        .unwrap();
        assert_eq!(resumed.first().unwrap().epoch, 30, "resumes after the saved epoch");
        let (first, last) = (logs[0].loss, resumed.last().unwrap().loss);
        assert!(last < 0.5 * first, "loss {first} -> {last}");
        let lines = std::fs::read_to_string(tmp.path().join("metrics.jsonl")).unwrap();
        assert_eq!(lines.lines().count(), 60);
    }
}
