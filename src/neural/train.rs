//! `romflex train CONFIG.toml`: snapshots (simulated from training scenes with the full-space
//! integrator, or read from a dataset), then LiCROM training in burn, then the model file, a
//! loss-curve PNG and a report.

use super::snapshots::SnapshotSet;
use crate::error::{Error, Result};
use crate::fem::{ElementGeometry, mass};
use crate::scene::reduced::full_space_run;
use crate::scene::{Scene, prepare};
use romflex_training::field::FieldConfig;
use romflex_training::licrom::{self, Checkpoints, EpochLoss, Progress, Schedule, TrainingSet};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub data: DataSpec,
    pub network: FieldConfig,
    pub schedule: Schedule,
    pub output: TrainOutput,
}

/// Where the snapshots come from: `scenes` (simulated now, all on one mesh) or `dataset`
/// (native file, or a CROM-layout directory with the `hdf5` feature).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataSpec {
    #[serde(default)]
    pub scenes: Vec<PathBuf>,
    pub dataset: Option<PathBuf>,
    /// Keep every n-th frame.
    #[serde(default = "one")]
    pub every: usize,
    /// Write the simulated snapshots here (native format; a directory name writes CROM's
    /// HDF5 layout with the `hdf5` feature).
    pub save_dataset: Option<PathBuf>,
}

fn one() -> usize {
    1
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainOutput {
    /// The trained field (JSON), for `[subspace] kind = "neural", model = "…"`.
    pub model: PathBuf,
    pub checkpoints: Option<PathBuf>,
    #[serde(default)]
    pub checkpoint_every: usize,
    pub loss_plot: Option<PathBuf>,
}

impl DataSpec {
    /// Exactly one source, and a positive stride; errors name the config `file`.
    pub fn validate(&self, file: &Path) -> Result<()> {
        let bad = |msg: &str| Error::Scene {
            file: file.to_path_buf(),
            msg: msg.into(),
        };
        if self.scenes.is_empty() == self.dataset.is_none() {
            return Err(bad("give exactly one of data.scenes and data.dataset"));
        }
        if self.every == 0 {
            return Err(bad("data.every must be ≥ 1"));
        }
        Ok(())
    }
}

impl TrainOutput {
    /// Writes the model through `save` and the loss curve of (epoch, loss) pairs, each at its
    /// path relative to the config `file` (directories created); returns both paths.
    pub fn write(
        &self,
        file: &Path,
        save: impl FnOnce(&Path) -> Result<()>,
        title: &str,
        losses: &[(usize, f64)],
    ) -> Result<(PathBuf, Option<PathBuf>)> {
        let resolve =
            |p: &Path| crate::scene::resolve_against(file.parent().unwrap_or(Path::new("")), p);
        let create_parent = |p: &Path| -> Result<()> {
            if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
            }
            Ok(())
        };
        let model = resolve(&self.model);
        create_parent(&model)?;
        save(&model)?;
        let loss_plot = self.loss_plot.as_ref().map(|p| resolve(p));
        if let Some(p) = &loss_plot {
            create_parent(p)?;
            epoch_loss_plot(p, title, losses)?;
        }
        Ok((model, loss_plot))
    }
}

/// A parsed config and the directory its paths are relative to.
pub struct TrainJob {
    pub config: TrainConfig,
    pub file: PathBuf,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrainReport {
    pub model: PathBuf,
    pub sequences: usize,
    pub frames: usize,
    pub points: usize,
    pub epochs_run: usize,
    pub first_loss: f64,
    pub final_loss: f64,
    pub snapshot_s: f64,
    pub training_s: f64,
    /// Point-frame pairs per second of training.
    pub samples_per_second: f64,
    pub loss_plot: Option<PathBuf>,
    pub history: Vec<EpochLoss>,
}

/// A training config's TOML table, parse errors naming the file and line (every trainer's
/// config starts here; `[network] kind` then picks the trainer).
pub fn config_table(path: &Path) -> Result<toml::Table> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    toml::from_str(&text).map_err(|e| Error::Parse {
        file: path.to_path_buf(),
        at: e
            .span()
            .map(|s| crate::error::Location::Line(text[..s.start].lines().count().max(1)))
            .unwrap_or(crate::error::Location::File),
        msg: e.message().to_string(),
    })
}

impl TrainJob {
    pub fn load(path: &Path) -> Result<Self> {
        let mut table = config_table(path)?;
        // `[network] kind` chooses the trainer (crate::shape_space::train::network_kind);
        // this one is "licrom".
        if let Some(toml::Value::Table(network)) = table.get_mut("network")
            && let Some(kind) = network.remove("kind")
            && kind.as_str() != Some("licrom")
        {
            return Err(Error::Scene {
                file: path.to_path_buf(),
                msg: format!("network.kind = {kind} is not the LiCROM trainer's"),
            });
        }
        let config =
            TrainConfig::deserialize(toml::Value::Table(table)).map_err(|e| Error::Scene {
                file: path.to_path_buf(),
                msg: e.to_string(),
            })?;
        config.data.validate(path)?;
        config.network.validate()?;
        config.schedule.validate()?;
        Ok(TrainJob {
            config,
            file: path.to_path_buf(),
        })
    }

    fn resolve(&self, p: &Path) -> PathBuf {
        crate::scene::resolve_against(self.file.parent().unwrap_or(Path::new("")), p)
    }

    /// Snapshots and per-point weights ([`snapshots`]).
    pub fn snapshots(&self, progress: impl FnMut(&str)) -> Result<(SnapshotSet, Vec<f64>)> {
        snapshots(&self.config.data, &self.file, progress)
    }

    /// Runs the whole job: snapshots, training, model file, loss plot.
    pub fn run(
        &self,
        resume: bool,
        mut progress: impl FnMut(&str),
        on_epoch: impl FnMut(&Progress),
    ) -> Result<TrainReport> {
        let t = Instant::now();
        let (set, weights) = self.snapshots(&mut progress)?;
        let snapshot_s = t.elapsed().as_secs_f64();
        let training = training_set(&set, weights)?;
        let out = &self.config.output;
        let checkpoints = Checkpoints {
            dir: out.checkpoints.as_ref().map(|c| self.resolve(c)),
            every: out.checkpoint_every,
            resume,
        };
        progress("training");
        let trained = licrom::train(
            &training,
            &self.config.network,
            &self.config.schedule,
            &checkpoints,
            on_epoch,
        )?;
        let losses: Vec<(usize, f64)> = trained.history.iter().map(|h| (h.epoch, h.loss)).collect();
        let (model, loss_plot) = out.write(
            &self.file,
            |p| Ok(trained.weights.save(p)?),
            "LiCROM training: relative reconstruction loss",
            &losses,
        )?;
        Ok(TrainReport {
            model,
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

/// All frames of all sequences over their (shared) points.
pub fn training_set(set: &SnapshotSet, weights: Vec<f64>) -> Result<TrainingSet> {
    let points = set.sequences[0].points.clone();
    if let Some(s) = set.sequences.iter().find(|s| s.points != points) {
        return Err(Error::param(
            "snapshots",
            format!(
                "sequence `{}` has other points than `{}`: train on one point set",
                s.name, set.sequences[0].name
            ),
        ));
    }
    Ok(TrainingSet {
        points,
        weights,
        frames: set
            .sequences
            .iter()
            .flat_map(|s| s.frames.iter().cloned())
            .collect(),
    })
}

/// log10 of (epoch, loss) pairs against the epoch: every epoch-based trainer's loss curve.
pub fn epoch_loss_plot(path: &Path, title: &str, losses: &[(usize, f64)]) -> Result<()> {
    let points: Vec<(f64, f64)> = losses
        .iter()
        .filter(|(_, l)| *l > 0.0)
        .map(|&(e, l)| (e as f64, l.log10()))
        .collect();
    crate::plot::line_plot(
        path,
        title,
        "epoch",
        "log10 loss",
        &[crate::plot::Series {
            name: "minibatch mean",
            points: &points,
        }],
    )
}

/// A training config's snapshots and per-point weights (lumped masses for scenes, uniform for
/// datasets, which carry no mesh); `file` is the config, which paths are relative to. Every
/// trainer that learns from full-space runs (LiCROM, CROM) reads its data here.
pub fn snapshots(
    data: &DataSpec,
    file: &Path,
    mut progress: impl FnMut(&str),
) -> Result<(SnapshotSet, Vec<f64>)> {
    let resolve =
        |p: &Path| crate::scene::resolve_against(file.parent().unwrap_or(Path::new("")), p);
    if let Some(d) = &data.dataset {
        let set = SnapshotSet::read(&resolve(d))?;
        let n = set.sequences[0].points.len();
        return Ok((set, vec![1.0; n]));
    }
    let mut set = SnapshotSet::default();
    let mut weights: Option<Vec<f64>> = None;
    for path in &data.scenes {
        let scene = Scene::load(&resolve(path))?;
        progress(&format!("simulating {}", path.display()));
        let prep = prepare(&scene)?;
        let geom = ElementGeometry::new(&prep.mesh)?;
        let vm = mass::lumped_vertex_masses(&prep.mesh, &geom, &prep.materials.density());
        match &weights {
            None => weights = Some(vm),
            Some(w) if w.len() == vm.len() => {}
            Some(_) => {
                return Err(Error::Scene {
                    file: scene.file.clone(),
                    msg: "training scenes must share one mesh".into(),
                });
            }
        }
        let steps = scene.spec.solve.steps;
        let run = full_space_run(&prep, &scene.spec, steps)?;
        let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("scene");
        set.sequences.push(run.to_sequence(
            name,
            &prep.mesh.vertices,
            scene.spec.solve.dt,
            data.every,
        ));
    }
    set.validate(&file.display().to_string())?;
    if let Some(out) = &data.save_dataset {
        let out = resolve(out);
        if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        }
        if out.extension().is_none() {
            #[cfg(feature = "hdf5")]
            crate::io::hdf5::write_crom_dataset(&out, &set)?;
            #[cfg(not(feature = "hdf5"))]
            return Err(Error::Unsupported(format!(
                "{}: CROM's HDF5 layout needs `--features hdf5` (or give a file name)",
                out.display()
            )));
        } else {
            set.save(&out)?;
        }
    }
    Ok((set, weights.expect("at least one scene")))
}
