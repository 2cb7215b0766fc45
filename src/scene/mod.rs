//! Scene files (TOML): what to simulate and how. Parsing validates every parameter at the
//! boundary and names it in errors; [`Scene::prepare`] builds only what the scene needs.

mod build;
pub mod reduced;
mod spec;

pub use build::{Selector, prepare};
pub use spec::*;

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// A parsed scene and the directory its relative paths are resolved against.
#[derive(Debug, Clone)]
pub struct Scene {
    pub spec: SceneSpec,
    pub file: PathBuf,
    pub base_dir: PathBuf,
}

impl Scene {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_str(&text, path)
    }

    /// Parses scene text; `path` is used for messages and to resolve relative mesh paths.
    pub fn from_str(text: &str, path: &Path) -> Result<Self> {
        let mut spec: SceneSpec = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].lines().count().max(1));
            let msg = e.message().trim().to_string();
            Error::Scene {
                file: path.to_path_buf(),
                msg: match line {
                    Some(l) => format!("line {l}: {msg}"),
                    None => msg,
                },
            }
        })?;
        let base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        // The model path is resolved now, so that whoever builds the subspace needs no scene.
        if let Some(sub) = spec.subspace.as_mut() {
            if let Some(m) = sub.model.as_mut() {
                *m = resolve_against(&base_dir, m);
            }
            for s in &mut sub.snapshot_scenes {
                *s = resolve_against(&base_dir, s);
            }
        }
        if let Some(shape) = spec.mesh.shape.as_mut() {
            shape.model = resolve_against(&base_dir, &shape.model);
        }
        let scene = Scene {
            spec,
            file: path.to_path_buf(),
            base_dir,
        };
        scene.spec.validate().map_err(|e| match e {
            Error::InvalidParameter { name, msg } => Error::Scene {
                file: path.to_path_buf(),
                msg: format!("invalid `{name}`: {msg}"),
            },
            e => e,
        })?;
        Ok(scene)
    }

    pub fn resolve(&self, p: &Path) -> PathBuf {
        resolve_against(&self.base_dir, p)
    }
}

/// `p` relative to `base_dir` unless it is absolute: how every file a scene or config names is
/// found.
pub fn resolve_against(base_dir: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base_dir.join(p)
    }
}
