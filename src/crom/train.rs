//! `romflex train CONFIG.toml` with `[network] kind = "crom"`: the same snapshot data as
//! LiCROM (full-space runs of training scenes, or a dataset), CROM's autoencoder trained in
//! burn, then the model file, a loss-curve PNG and a report.

use super::frame;
use crate::error::{Error, Result};
use crate::neural::train::{DataSpec, TrainOutput, config_table, snapshots, training_set};
use romflex_training::crom::{self, CromCheckpoints, CromConfig, CromEpoch, CromSchedule};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CromTrainConfig {
    pub data: DataSpec,
    pub network: CromConfig,
    pub schedule: CromSchedule,
    pub output: TrainOutput,
}

pub struct CromTrainJob {
    pub config: CromTrainConfig,
    pub file: PathBuf,
}

#[derive(Debug, Clone, Serialize)]
pub struct CromTrainReport {
    pub model: PathBuf,
    pub latent: usize,
    pub sequences: usize,
    pub frames: usize,
    pub points: usize,
    pub epochs_run: usize,
    pub first_loss: f64,
    pub final_loss: f64,
    pub snapshot_s: f64,
    pub training_s: f64,
    /// Decoder point evaluations per second of training.
    pub samples_per_second: f64,
    pub loss_plot: Option<PathBuf>,
    pub history: Vec<CromEpoch>,
}

impl CromTrainJob {
    pub fn load(path: &Path) -> Result<Self> {
        let mut table = config_table(path)?;
        if let Some(toml::Value::Table(network)) = table.get_mut("network") {
            network.remove("kind");
        }
        let config =
            CromTrainConfig::deserialize(toml::Value::Table(table)).map_err(|e| Error::Scene {
                file: path.to_path_buf(),
                msg: e.to_string(),
            })?;
        config.data.validate(path)?;
        config.network.validate()?;
        config.schedule.validate()?;
        Ok(CromTrainJob {
            config,
            file: path.to_path_buf(),
        })
    }

    fn resolve(&self, p: &Path) -> PathBuf {
        crate::scene::resolve_against(self.file.parent().unwrap_or(Path::new("")), p)
    }

    pub fn run(
        &self,
        resume: bool,
        mut progress: impl FnMut(&str),
        on_epoch: impl FnMut(&CromEpoch),
    ) -> Result<CromTrainReport> {
        let network = &self.config.network;
        // The first training scene's body: its pins place a rotation's pivot and its mesh
        // gives ∂u/∂X for the gradient loss.
        let needs_body = self.config.schedule.gradient_weight > 0.0
            || network.frame == romflex_training::FrameKind::Rotation;
        let body = match (needs_body, self.config.data.scenes.first()) {
            (false, _) => None,
            (true, Some(first)) => Some(crate::scene::prepare(&crate::scene::Scene::load(
                &self.resolve(first),
            )?)?),
            (true, None) => {
                return Err(Error::Scene {
                    file: self.file.clone(),
                    msg: "schedule.gradient_weight > 0 and network.frame = \"rotation\" need \
                          data.scenes (their mesh gives ∂u/∂X, their pins the pivot)"
                        .into(),
                });
            }
        };
        if network.frame == romflex_training::FrameKind::Rotation {
            frame::rotation_pins(body.as_ref().map(|b| b.pinned.as_slice()))?;
        }
        let t = Instant::now();
        let (set, weights) = snapshots(&self.config.data, &self.file, &mut progress)?;
        let snapshot_s = t.elapsed().as_secs_f64();
        let mut training = training_set(&set, weights)?;
        let frame = frame::training_frame(
            network.frame,
            &training.points,
            &training.weights,
            body.as_ref().map(|b| b.pinned.as_slice()),
        )?;
        if let Some(frame) = &frame {
            progress("removing each frame's rigid motion");
            for u in training.frames.iter_mut() {
                *u = frame::remove_rigid_motion(frame, &training.points, &training.weights, u)?.0;
            }
        }
        let gradients = match &body {
            Some(body) if self.config.schedule.gradient_weight > 0.0 => {
                let geom = crate::fem::ElementGeometry::new(&body.mesh)?;
                Some(
                    training
                        .frames
                        .iter()
                        .map(|u| geom.vertex_gradients(&body.mesh, u))
                        .collect::<Vec<_>>(),
                )
            }
            _ => None,
        };
        let out = &self.config.output;
        let checkpoints = CromCheckpoints {
            dir: out.checkpoints.as_ref().map(|c| self.resolve(c)),
            every: out.checkpoint_every,
            resume,
        };
        progress("training");
        let mut trained = crom::train(
            &training,
            gradients.as_deref(),
            &self.config.network,
            &self.config.schedule,
            &checkpoints,
            on_epoch,
        )?;
        trained.weights.frame = frame;
        let losses: Vec<(usize, f64)> = trained.history.iter().map(|h| (h.epoch, h.loss)).collect();
        let (model, loss_plot) = out.write(
            &self.file,
            |p| Ok(trained.weights.save(p)?),
            "CROM training: relative reconstruction loss",
            &losses,
        )?;
        Ok(CromTrainReport {
            model,
            latent: trained.weights.latent_size(),
            sequences: set.sequences.len(),
            frames: training.frames.len(),
            points: training.points.len(),
            epochs_run: trained.epochs_run,
            first_loss: trained.history.first().map_or(f64::NAN, |h| h.loss),
            final_loss: trained.history.last().map_or(f64::NAN, |h| h.loss),
            snapshot_s,
            training_s: trained.seconds,
            samples_per_second: trained.samples_per_second,
            loss_plot,
            history: trained.history,
        })
    }
}
