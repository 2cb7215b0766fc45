//! `romflex train CONFIG.toml` with `[network] kind = "shape_space"`: a shape family, the
//! network and schedule, then training in burn with fresh Monte-Carlo points per batch, the
//! model file, a loss-curve PNG and a report.

use super::LoadedFamily;
use super::family::ShapeFamily;
use crate::error::{Error, Result};
use crate::fem::Material;
use crate::neural::train::{TrainOutput, config_table};
use crate::rng::SplitMix64;
use romflex_training::Objective;
use romflex_training::shape_space::{
    self, ShapeCheckpoints, ShapeDomain, ShapeNetConfig, ShapeRecord, ShapeSample, ShapeSampler,
    ShapeSchedule,
};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeTrainConfig {
    pub family: ShapeFamily,
    pub network: ShapeNetConfig,
    pub schedule: ShapeSchedule,
    /// The elastic objective's homogeneous material (E, ν, ρ); the Laplace objective reads
    /// none.
    pub material: Option<Material>,
    pub output: TrainOutput,
}

pub struct ShapeTrainJob {
    pub config: ShapeTrainConfig,
    pub family: LoadedFamily,
    pub file: PathBuf,
}

#[derive(Debug, Clone, Serialize)]
pub struct ShapeTrainReport {
    pub model: PathBuf,
    pub parameters: Vec<String>,
    pub steps_run: usize,
    pub first_loss: f64,
    pub final_loss: f64,
    pub training_s: f64,
    /// Point evaluations (value and gradient) per second.
    pub samples_per_second: f64,
    /// The last record's Rayleigh quotients (batch mean, by orthogonalization position).
    pub final_rayleigh: Vec<f64>,
    pub loss_plot: Option<PathBuf>,
    pub history: Vec<ShapeRecord>,
}

/// Draws β uniformly in the family's ranges and points by [`LoadedFamily::sample`], from a
/// generator seeded by (seed, step, shape), so that every step is reproducible on its own.
struct FamilySampler<'a> {
    family: &'a LoadedFamily,
    seed: u64,
    density: f64,
    stiffness: f64,
}

impl ShapeSampler for FamilySampler<'_> {
    fn sample(
        &self,
        step: usize,
        shapes: usize,
        points: usize,
    ) -> romflex_training::Result<Vec<ShapeSample>> {
        let params = self.family.family.parameters();
        (0..shapes)
            .map(|s| {
                let mut rng = SplitMix64(
                    self.seed
                        ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
                        ^ (s as u64).wrapping_mul(0xD1B5_4A32_D192_ED03),
                );
                let beta: Vec<f64> = params
                    .iter()
                    .map(|(_, lo, hi)| lo + rng.next_f64() * (hi - lo))
                    .collect();
                let c = self
                    .family
                    .sample(&beta, points, &mut rng)
                    .map_err(|e| romflex_training::Error::Data(e.to_string()))?;
                Ok(ShapeSample {
                    mass: c.weights.iter().map(|w| w * self.density).collect(),
                    stiffness: c.weights.iter().map(|w| w * self.stiffness).collect(),
                    beta,
                    points: c.points,
                })
            })
            .collect()
    }
}

impl ShapeTrainJob {
    pub fn load(path: &Path) -> Result<Self> {
        let mut table = config_table(path)?;
        // `kind` chose this trainer; the network's own settings follow it.
        if let Some(toml::Value::Table(network)) = table.get_mut("network") {
            network.remove("kind");
        }
        let config: ShapeTrainConfig = ShapeTrainConfig::deserialize(toml::Value::Table(table))
            .map_err(|e| Error::Scene {
                file: path.to_path_buf(),
                msg: e.to_string(),
            })?;
        config.network.validate()?;
        config.schedule.validate()?;
        match (config.network.objective, &config.material) {
            (Objective::Elastic, None) => {
                return Err(Error::param(
                    "material",
                    "the elastic objective needs a [material] (youngs, poisson, density)",
                ));
            }
            (Objective::Laplace, Some(_)) => {
                return Err(Error::param(
                    "material",
                    "is read by objective = \"elastic\" only",
                ));
            }
            (_, Some(m)) => {
                m.validated("material")?;
            }
            _ => {}
        }
        let base = path.parent().unwrap_or(Path::new(""));
        let family = LoadedFamily::load(config.family.clone(), base)?;
        if family.family.parameters().is_empty() {
            return Err(Error::param(
                "family",
                "no parameter varies: give at least one range [lo, hi]",
            ));
        }
        Ok(ShapeTrainJob {
            config,
            family,
            file: path.to_path_buf(),
        })
    }

    fn resolve(&self, p: &Path) -> PathBuf {
        crate::scene::resolve_against(self.file.parent().unwrap_or(Path::new("")), p)
    }

    /// Trains and writes the model (and the loss plot when asked).
    pub fn run(
        &self,
        resume: bool,
        on_record: impl FnMut(&ShapeRecord, usize),
    ) -> Result<ShapeTrainReport> {
        let out = &self.config.output;
        let model = self.resolve(&out.model);
        let model_dir = model
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        std::fs::create_dir_all(model_dir).map_err(|e| Error::io(model_dir, e))?;
        // The stored family names its mesh relative to the model file.
        let mut stored = self.config.family.clone();
        if let ShapeFamily::Deformed { mesh, .. } = &mut stored {
            *mesh = super::relative_to(&self.resolve(mesh), model_dir)?;
        }
        let (lo, hi) = self.family.family.family_bounds(self.family.rest.as_ref());
        let extent = (0..3).map(|d| hi[d] - lo[d]).fold(0.0, f64::max);
        let params = self.family.family.parameters();
        let domain = ShapeDomain {
            center: [0, 1, 2].map(|d| 0.5 * (lo[d] + hi[d])),
            scale: 2.0 / extent,
            beta_lo: params.iter().map(|p| p.1).collect(),
            beta_hi: params.iter().map(|p| p.2).collect(),
            family: serde_json::to_value(&stored).map_err(|e| Error::Unsupported(e.to_string()))?,
        };
        let (density, stiffness) = match &self.config.material {
            Some(m) => {
                let l = m.lame();
                (m.density, 4.0 * l.mu + l.lambda)
            }
            None => (1.0, 1.0),
        };
        let sampler = FamilySampler {
            family: &self.family,
            seed: self.config.schedule.seed,
            density,
            stiffness,
        };
        let checkpoints = ShapeCheckpoints {
            dir: out.checkpoints.as_ref().map(|c| self.resolve(c)),
            every: out.checkpoint_every,
            resume,
        };
        let trained = shape_space::train(
            &domain,
            &sampler,
            &self.config.network,
            &self.config.schedule,
            &checkpoints,
            on_record,
        )?;
        trained.weights.save(&model)?;
        let loss_plot = out.loss_plot.as_ref().map(|p| self.resolve(p));
        if let Some(p) = &loss_plot {
            loss_curve(&trained.history, p)?;
        }
        Ok(ShapeTrainReport {
            model,
            parameters: params.iter().map(|p| p.0.to_string()).collect(),
            steps_run: trained.steps_run,
            first_loss: trained.history.first().map_or(f64::NAN, |h| h.loss),
            final_loss: trained.history.last().map_or(f64::NAN, |h| h.loss),
            training_s: trained.seconds,
            samples_per_second: trained.samples_per_second,
            final_rayleigh: trained
                .history
                .last()
                .map(|h| h.rayleigh.clone())
                .unwrap_or_default(),
            loss_plot,
            history: trained.history,
        })
    }
}

/// The loss Σ_t log ρ_t (batch mean over each record) against the step.
pub fn loss_curve(history: &[ShapeRecord], path: &Path) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let points: Vec<(f64, f64)> = history
        .iter()
        .filter(|h| h.loss.is_finite())
        .map(|h| (h.step as f64, h.loss))
        .collect();
    crate::plot::line_plot(
        path,
        "Shape-space training: Σ log Rayleigh quotient",
        "step",
        "loss",
        &[crate::plot::Series {
            name: "record mean",
            points: &points,
        }],
    )
}

/// Which trainer a config asks for: `[network] kind` ("licrom", the default, or
/// "shape_space").
pub fn network_kind(path: &Path) -> Result<String> {
    Ok(config_table(path)?
        .get("network")
        .and_then(|n| n.get("kind"))
        .and_then(|k| k.as_str())
        .unwrap_or("licrom")
        .to_string())
}
