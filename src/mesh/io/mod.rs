//! Mesh file formats. Readers return a [`LoadedMesh`] that has not been validated yet;
//! [`load_mesh`] reads and validates, which is what callers normally want.

mod cursor;
pub mod gmsh;
pub mod medit;
pub mod obj;
pub mod tetgen;
pub mod vtu;

use super::{TetMesh, ValidationOptions, ValidationReport, validate_located};
use crate::error::Location;
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// A mesh as read from a file, with the per-tet labels the format carries (MEDIT references,
/// Gmsh physical/entity tags, TetGen attributes), used by material region rules.
#[derive(Debug, Clone)]
pub struct LoadedMesh {
    pub mesh: TetMesh,
    pub labels: Option<Vec<i32>>,
    /// Where each tet was read (line or byte offset), so validation errors can point there.
    pub tet_locations: Option<Vec<Location>>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshFormat {
    Medit,
    Gmsh,
    TetGen,
}

impl MeshFormat {
    pub fn from_path(path: &Path) -> Result<Self> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref()
        {
            Some("mesh") => Ok(MeshFormat::Medit),
            Some("msh") => Ok(MeshFormat::Gmsh),
            Some("node") | Some("ele") => Ok(MeshFormat::TetGen),
            _ => Err(Error::Unsupported(format!(
                "{}: unknown mesh extension (expected .mesh, .msh, .node or .ele)",
                path.display()
            ))),
        }
    }
}

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

fn read_text(path: &Path) -> Result<String> {
    let bytes = read_bytes(path)?;
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        Error::Parse {
            file: path.to_path_buf(),
            at: Location::Byte(at),
            msg: "not a text file".into(),
        }
    })
}

/// Reads a mesh file without validating it.
pub fn read_mesh(path: &Path) -> Result<LoadedMesh> {
    match MeshFormat::from_path(path)? {
        MeshFormat::Medit => medit::parse(path, &read_text(path)?),
        MeshFormat::Gmsh => gmsh::parse(path, &read_bytes(path)?),
        MeshFormat::TetGen => {
            let node: PathBuf = path.with_extension("node");
            let ele: PathBuf = path.with_extension("ele");
            tetgen::parse(&node, &read_text(&node)?, &ele, &read_text(&ele)?)
        }
    }
}

/// Reads and validates a mesh; validation errors name the file.
pub fn load_mesh(path: &Path, opts: ValidationOptions) -> Result<(LoadedMesh, ValidationReport)> {
    let mut loaded = read_mesh(path)?;
    let before = loaded.mesh.vertices.len();
    let report = validate_located(&mut loaded.mesh, opts, loaded.tet_locations.as_deref())
        .map_err(|e| e.with_origin(path))?;
    debug_assert!(loaded.mesh.vertices.len() + report.removed_vertices == before);
    Ok((loaded, report))
}

/// Writes `contents` to `path` atomically enough for our needs: to a temporary file first, so a
/// failure never leaves a half-written output behind.
pub fn write_file(path: &Path, contents: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let tmp = path.with_extension("tmp-romflex");
    std::fs::write(&tmp, contents).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}
