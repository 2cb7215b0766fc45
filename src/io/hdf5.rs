//! HDF5 trajectories (feature `hdf5`), laid out for h5py:
//!
//! ```text
//! /rest_positions   (n, 3) f64
//! /tets             (m, 4) u32
//! /frames/00000/positions   (n, 3) f64   attribute `time` (s)
//! /frames/00000/velocities  (n, 3) f64
//! ...
//! ```

use crate::error::{Error, Result};
use crate::mesh::TetMesh;
use ndarray::ArrayView2;
use std::path::{Path, PathBuf};

fn h5err(path: &Path) -> impl Fn(hdf5::Error) -> Error + '_ {
    move |e| Error::io(path, std::io::Error::other(e.to_string()))
}

fn view(data: &[f64], cols: usize) -> ArrayView2<'_, f64> {
    ArrayView2::from_shape((data.len() / cols, cols), data).expect("row-major (n, cols) data")
}

pub struct TrajectoryWriter {
    path: PathBuf,
    file: hdf5::File,
    frames: usize,
}

impl TrajectoryWriter {
    pub fn create(path: &Path, mesh: &TetMesh) -> Result<Self> {
        let e = h5err(path);
        let file = hdf5::File::create(path).map_err(&e)?;
        let rest: Vec<f64> = mesh.vertices.iter().flatten().copied().collect();
        file.new_dataset_builder()
            .with_data(&view(&rest, 3))
            .create("rest_positions")
            .map_err(&e)?;
        let tets: Vec<u32> = mesh.tets.iter().flatten().copied().collect();
        let tets =
            ndarray::ArrayView2::from_shape((mesh.tets.len(), 4), &tets[..]).expect("(m, 4) tets");
        file.new_dataset_builder()
            .with_data(&tets)
            .create("tets")
            .map_err(&e)?;
        file.create_group("frames").map_err(&e)?;
        Ok(TrajectoryWriter {
            path: path.to_path_buf(),
            file,
            frames: 0,
        })
    }

    /// Appends a frame of flat 3n positions and velocities.
    pub fn append(&mut self, time: f64, x: &[f64], v: &[f64]) -> Result<()> {
        let e = h5err(&self.path);
        let g = self
            .file
            .create_group(&format!("frames/{:05}", self.frames))
            .map_err(&e)?;
        g.new_dataset_builder()
            .with_data(&view(x, 3))
            .create("positions")
            .map_err(&e)?;
        g.new_dataset_builder()
            .with_data(&view(v, 3))
            .create("velocities")
            .map_err(&e)?;
        g.new_attr::<f64>()
            .create("time")
            .and_then(|a| a.write_scalar(&time))
            .map_err(&e)?;
        self.frames += 1;
        Ok(())
    }
}

/// A trajectory read back: rest positions, tets, and (time, positions, velocities) per frame.
pub struct Trajectory {
    pub rest: Vec<f64>,
    pub tets: Vec<u32>,
    pub frames: Vec<(f64, Vec<f64>, Vec<f64>)>,
}

pub fn read_trajectory(path: &Path) -> Result<Trajectory> {
    let e = h5err(path);
    let file = hdf5::File::open(path).map_err(&e)?;
    let rest = file
        .dataset("rest_positions")
        .and_then(|d| d.read_raw::<f64>())
        .map_err(&e)?;
    let tets = file
        .dataset("tets")
        .and_then(|d| d.read_raw::<u32>())
        .map_err(&e)?;
    let group = file.group("frames").map_err(&e)?;
    let mut names = group.member_names().map_err(&e)?;
    names.sort();
    let mut frames = Vec::with_capacity(names.len());
    for name in names {
        let g = group.group(&name).map_err(&e)?;
        let time = g
            .attr("time")
            .and_then(|a| a.read_scalar::<f64>())
            .map_err(&e)?;
        let x = g
            .dataset("positions")
            .and_then(|d| d.read_raw::<f64>())
            .map_err(&e)?;
        let v = g
            .dataset("velocities")
            .and_then(|d| d.read_raw::<f64>())
            .map_err(&e)?;
        frames.push((time, x, v));
    }
    Ok(Trajectory { rest, tets, frames })
}

/// Eigenmode bases, laid out for h5py: `/vectors` (m, rows) f64 — row j is mode j over the free
/// DOFs —, `/eigenvalues` (m), `/residuals` (m), `/free_vertices` (u32), attributes `kind`
/// (0 displacement, 1 skinning) and `shift`.
pub fn write_modes_h5(path: &Path, modes: &crate::subspace::Modes) -> Result<()> {
    let e = h5err(path);
    let p = &modes.pairs;
    let (n, m) = (p.vectors.nrows(), p.vectors.ncols());
    let file = hdf5::File::create(path).map_err(&e)?;
    let rows: Vec<f64> = (0..m)
        .flat_map(|j| (0..n).map(move |i| p.vectors[(i, j)]))
        .collect();
    file.new_dataset_builder()
        .with_data(&view(&rows, n))
        .create("vectors")
        .map_err(&e)?;
    for (name, data) in [("eigenvalues", &p.values), ("residuals", &p.residuals)] {
        file.new_dataset_builder()
            .with_data(&data[..])
            .create(name)
            .map_err(&e)?;
    }
    file.new_dataset_builder()
        .with_data(&modes.dofs.free_vertices[..])
        .create("free_vertices")
        .map_err(&e)?;
    file.new_attr::<u8>()
        .create("kind")
        .and_then(|a| a.write_scalar(&(modes.kind as u8)))
        .map_err(&e)?;
    file.new_attr::<f64>()
        .create("shift")
        .and_then(|a| a.write_scalar(&p.shift))
        .map_err(&e)?;
    Ok(())
}

/// Reads a basis written by [`write_modes_h5`] for a mesh of `num_vertices` vertices.
pub fn read_modes_h5(path: &Path, num_vertices: usize) -> Result<crate::subspace::Modes> {
    use crate::subspace::ModeKind;
    let e = h5err(path);
    let bad = |msg: &str| Error::Parse {
        file: path.to_path_buf(),
        at: crate::error::Location::File,
        msg: msg.into(),
    };
    let file = hdf5::File::open(path).map_err(&e)?;
    let kind = match file
        .attr("kind")
        .and_then(|a| a.read_scalar::<u8>())
        .map_err(&e)?
    {
        0 => ModeKind::Displacement,
        1 => ModeKind::Skinning,
        k => return Err(bad(&format!("unknown mode kind {k}"))),
    };
    let shift = file
        .attr("shift")
        .and_then(|a| a.read_scalar::<f64>())
        .map_err(&e)?;
    let vec_ds = file.dataset("vectors").map_err(&e)?;
    let shape = vec_ds.shape();
    let rows = vec_ds.read_raw::<f64>().map_err(&e)?;
    let read = |name: &str| file.dataset(name).and_then(|d| d.read_raw::<f64>());
    let values = read("eigenvalues").map_err(&e)?;
    let residuals = read("residuals").map_err(&e)?;
    let free = file
        .dataset("free_vertices")
        .and_then(|d| d.read_raw::<u32>())
        .map_err(&e)?;
    let per = if kind == ModeKind::Skinning { 1 } else { 3 };
    let (m, n) = match shape[..] {
        [m, n] => (m, n),
        _ => return Err(bad("`vectors` must be 2-D (modes, rows)")),
    };
    if m == 0
        || values.len() != m
        || residuals.len() != m
        || n != per * free.len()
        || free.iter().any(|&v| v as usize >= num_vertices)
    {
        return Err(bad("sizes do not match each other or the mesh"));
    }
    if rows.iter().chain(&values).any(|v| !v.is_finite()) {
        return Err(bad("contains a non-finite value"));
    }
    Ok(crate::subspace::Modes::from_stored(
        kind,
        values,
        faer::Mat::from_fn(n, m, |i, j| rows[j * n + i]),
        residuals,
        shift,
        &free,
        num_vertices,
    ))
}

/// Writes a snapshot dataset in CROM's layout: `<dir>/sim_seq_<name>/h5_f_<frame:010>.h5`, each
/// with `/x` and `/q` (3 × N: reference positions and displacements, i.e. N × 3 transposed)
/// and `/time` (1 × 1).
pub fn write_crom_dataset(dir: &Path, set: &crate::neural::SnapshotSet) -> Result<()> {
    set.validate(&dir.display().to_string())?;
    for s in &set.sequences {
        let seq = dir.join(format!("sim_seq_{}", s.name));
        std::fs::create_dir_all(&seq).map_err(|e| Error::io(&seq, e))?;
        let n = s.points.len();
        let x: Vec<f64> = (0..3)
            .flat_map(|d| s.points.iter().map(move |p| p[d]))
            .collect();
        for (f, (u, t)) in s.frames.iter().zip(&s.times).enumerate() {
            let path = seq.join(format!("h5_f_{f:010}.h5"));
            let e = h5err(&path);
            let file = hdf5::File::create(&path).map_err(&e)?;
            let q: Vec<f64> = (0..3)
                .flat_map(|d| (0..n).map(move |p| u[3 * p + d]))
                .collect();
            for (name, data) in [("x", &x), ("q", &q)] {
                file.new_dataset_builder()
                    .with_data(&view(data, n))
                    .create(name)
                    .map_err(&e)?;
            }
            file.new_dataset_builder()
                .with_data(&view(&[*t], 1))
                .create("time")
                .map_err(&e)?;
        }
    }
    Ok(())
}

/// Reads a CROM-layout dataset (see [`write_crom_dataset`]): every `sim_seq_*` folder of `dir`
/// is a sequence, its `h5_f_*.h5` files the frames in name order.
pub fn read_crom_dataset(dir: &Path) -> Result<crate::neural::SnapshotSet> {
    use crate::neural::{Sequence, SnapshotSet};
    let list = |d: &Path, prefix: &str| -> Result<Vec<PathBuf>> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(d)
            .map_err(|e| Error::io(d, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with(prefix))
            })
            .collect();
        v.sort();
        Ok(v)
    };
    let bad = |path: &Path, msg: String| Error::Parse {
        file: path.to_path_buf(),
        at: crate::error::Location::File,
        msg,
    };
    let mut sequences = Vec::new();
    for seq in list(dir, "sim_seq_")? {
        let name = seq
            .file_name()
            .and_then(|n| n.to_str())
            .map(|n| n.trim_start_matches("sim_seq_").to_string())
            .unwrap_or_default();
        let mut points: Vec<[f64; 3]> = Vec::new();
        let mut times = Vec::new();
        let mut frames = Vec::new();
        for path in list(&seq, "h5_f_")? {
            let e = h5err(&path);
            let file = hdf5::File::open(&path).map_err(&e)?;
            let read = |name: &str| -> Result<(Vec<usize>, Vec<f64>)> {
                let d = file.dataset(name).map_err(&e)?;
                Ok((d.shape(), d.read_raw::<f64>().map_err(&e)?))
            };
            let (xs, x) = read("x")?;
            let (qs, q) = read("q")?;
            let (_, t) = read("time")?;
            let n = match xs[..] {
                [3, n] if qs == xs => n,
                _ => {
                    return Err(bad(
                        &path,
                        format!("/x is {xs:?} and /q is {qs:?}; both must be 3 × N"),
                    ));
                }
            };
            if t.len() != 1 {
                return Err(bad(&path, format!("/time holds {} values, not 1", t.len())));
            }
            let these: Vec<[f64; 3]> = (0..n).map(|p| [x[p], x[n + p], x[2 * n + p]]).collect();
            if points.is_empty() {
                points = these;
            } else if these != points {
                return Err(bad(
                    &path,
                    "/x differs from the sequence's first frame".into(),
                ));
            }
            frames.push((0..3 * n).map(|i| q[(i % 3) * n + i / 3]).collect());
            times.push(t[0]);
        }
        sequences.push(Sequence {
            name,
            points,
            times,
            frames,
        });
    }
    let set = SnapshotSet { sequences };
    set.validate(&dir.display().to_string())?;
    Ok(set)
}
