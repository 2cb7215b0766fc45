//! Caching of eigenmode bases: a basis is stored under a key hashed from everything that
//! determines it (mesh, materials, kind, count, pins, rig) and read back instead of recomputed,
//! in the native format or (feature `hdf5`) as HDF5.
//!
//! Native format (little-endian): `RFXMODES` magic, u32 version, u8 kind, u64 n (rows),
//! u64 m (modes), u64 free-vertex count, f64 shift, m eigenvalues, m residuals, the free vertex
//! indices (u32), then the n × m vectors column-major. The key uses FNV-1a (written here: std's
//! hasher is not stable across Rust releases, and a cache key must be).

use super::{ModeKind, ModeOptions, Modes, compute_modes};
use crate::error::{Error, Location, Result};
use crate::fem::MaterialField;
use crate::mesh::TetMesh;
use faer::Mat;
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"RFXMODES";
const VERSION: u32 = 1;

struct Fnv(u64);
impl Fnv {
    fn bytes(&mut self, b: &[u8]) {
        for &x in b {
            self.0 ^= x as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    fn f64(&mut self, v: f64) {
        self.bytes(&v.to_bits().to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }
}

/// A stable 64-bit FNV-1a fingerprint of `bytes`, as 16 hex digits (keys of stored results).
pub fn fingerprint(bytes: &[u8]) -> String {
    let mut h = Fnv(0xcbf2_9ce4_8422_2325);
    h.bytes(bytes);
    format!("{:016x}", h.0)
}

/// The cache key of a mode computation.
pub fn cache_key(mesh: &TetMesh, materials: &MaterialField, opts: &ModeOptions) -> String {
    let mut h = Fnv(0xcbf2_9ce4_8422_2325);
    h.u64(VERSION as u64);
    h.u64(mesh.num_vertices() as u64);
    for p in &mesh.vertices {
        p.iter().for_each(|&c| h.f64(c));
    }
    for t in &mesh.tets {
        t.iter().for_each(|&v| h.u64(v as u64));
    }
    for m in &materials.materials {
        h.f64(m.youngs);
        h.f64(m.poisson);
        h.f64(m.density);
    }
    h.u64(opts.kind as u64);
    h.u64(opts.count as u64);
    if opts.mass == crate::fem::MassKind::Consistent {
        h.bytes(b"consistent mass");
    }
    if let Some(p) = &opts.pinned {
        h.bytes(b"pins");
        p.iter().for_each(|&b| h.bytes(&[b as u8]));
    }
    if let Some(r) = &opts.rig {
        h.bytes(b"rig");
        r.handle_weights
            .col_iter()
            .for_each(|c| c.iter().for_each(|&v| h.f64(v)));
        r.leak_weight.iter().for_each(|&v| h.f64(v));
    }
    format!("{:016x}", h.0)
}

/// Writes `modes` in the native format.
pub fn write_modes(path: &Path, modes: &Modes) -> Result<()> {
    let p = &modes.pairs;
    let (n, m) = (p.vectors.nrows(), p.vectors.ncols());
    let mut b = Vec::with_capacity(64 + 8 * (n * m + 2 * m));
    b.extend_from_slice(MAGIC);
    b.extend_from_slice(&VERSION.to_le_bytes());
    b.push(modes.kind as u8);
    for v in [n as u64, m as u64, modes.dofs.free_vertices.len() as u64] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b.extend_from_slice(&p.shift.to_le_bytes());
    p.values
        .iter()
        .chain(&p.residuals)
        .for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
    modes
        .dofs
        .free_vertices
        .iter()
        .for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
    for j in 0..m {
        for i in 0..n {
            b.extend_from_slice(&p.vectors[(i, j)].to_le_bytes());
        }
    }
    crate::mesh::io::write_file(path, &b)
}

/// Reads a native mode file written by [`write_modes`]; `num_vertices` is the mesh's.
pub fn read_modes(path: &Path, num_vertices: usize) -> Result<Modes> {
    let data = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let err = |at: usize, msg: &str| Error::Parse {
        file: path.to_path_buf(),
        at: Location::Byte(at),
        msg: msg.into(),
    };
    let mut pos = 0usize;
    let mut take = |len: usize| -> Result<&[u8]> {
        let s = data
            .get(pos..pos + len)
            .ok_or_else(|| err(pos, "file ended early"))?;
        pos += len;
        Ok(s)
    };
    if take(8)? != MAGIC {
        return Err(err(0, "not a romflex mode file"));
    }
    let version = u32::from_le_bytes(take(4)?.try_into().expect("4 bytes"));
    if version != VERSION {
        return Err(err(8, &format!("unsupported version {version}")));
    }
    let kind = match take(1)?[0] {
        0 => ModeKind::Displacement,
        1 => ModeKind::Skinning,
        k => return Err(err(12, &format!("unknown mode kind {k}"))),
    };
    let mut u64s = [0u64; 3];
    for v in &mut u64s {
        *v = u64::from_le_bytes(take(8)?.try_into().expect("8 bytes"));
    }
    let [n, m, nf] = u64s.map(|v| v as usize);
    let dofs_per = if kind == ModeKind::Skinning { 1 } else { 3 };
    if nf > num_vertices || n != dofs_per * nf || m == 0 || m > n {
        return Err(err(13, "sizes do not match the mesh"));
    }
    let f64s = |bytes: &[u8]| -> Vec<f64> {
        bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8")))
            .collect()
    };
    let shift = f64s(take(8)?)[0];
    let values = f64s(take(8 * m)?);
    let residuals = f64s(take(8 * m)?);
    let free: Vec<u32> = take(4 * nf)?
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes(c.try_into().expect("4")))
        .collect();
    let vecs = f64s(take(8 * n * m)?);
    if free.iter().any(|&v| v as usize >= num_vertices) {
        return Err(err(0, "free vertex index out of range"));
    }
    let vectors = Mat::<f64>::from_fn(n, m, |i, j| vecs[j * n + i]);
    Ok(Modes::from_stored(
        kind,
        values,
        vectors,
        residuals,
        shift,
        &free,
        num_vertices,
    ))
}

/// [`compute_modes`] through a cache directory: returns the modes and whether they were read
/// from the cache. An unreadable cache entry is recomputed and overwritten.
pub fn compute_modes_cached(
    mesh: &TetMesh,
    materials: &MaterialField,
    opts: &ModeOptions,
    dir: &Path,
    format: CacheFormat,
) -> Result<(Modes, bool)> {
    let file = cache_file(dir, &cache_key(mesh, materials, opts), format);
    if file.exists()
        && let Ok(m) = load_modes(&file, mesh.num_vertices())
    {
        return Ok((m, true));
    }
    let modes = compute_modes(mesh, materials, opts)?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    save_modes(&file, &modes)?;
    Ok((modes, false))
}

/// How cache entries are stored: the native format, or HDF5 (feature `hdf5`; readable by
/// h5py, the layout of [`save_modes`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CacheFormat {
    #[default]
    Native,
    H5,
}

/// The cache entry for `key` in `dir`.
pub fn cache_file(dir: &Path, key: &str, format: CacheFormat) -> PathBuf {
    let ext = match format {
        CacheFormat::Native => "rfxm",
        CacheFormat::H5 => "h5",
    };
    dir.join(format!("modes-{key}.{ext}"))
}

/// Writes a basis to `path`: HDF5 for `.h5` (feature `hdf5`), the native format otherwise.
pub fn save_modes(path: &Path, modes: &Modes) -> Result<()> {
    if is_h5(path) {
        #[cfg(feature = "hdf5")]
        return crate::io::hdf5::write_modes_h5(path, modes);
        #[cfg(not(feature = "hdf5"))]
        return Err(Error::Unsupported(format!(
            "{}: HDF5 output needs romflex built with the `hdf5` feature",
            path.display()
        )));
    }
    write_modes(path, modes)
}

/// Reads a basis written by [`save_modes`] (format chosen by the extension, as there).
pub fn load_modes(path: &Path, num_vertices: usize) -> Result<Modes> {
    if is_h5(path) {
        #[cfg(feature = "hdf5")]
        return crate::io::hdf5::read_modes_h5(path, num_vertices);
        #[cfg(not(feature = "hdf5"))]
        return Err(Error::Unsupported(format!(
            "{}: HDF5 input needs romflex built with the `hdf5` feature",
            path.display()
        )));
    }
    read_modes(path, num_vertices)
}

fn is_h5(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("h5") || e.eq_ignore_ascii_case("hdf5"))
}
