//! Snapshot datasets for training neural subspaces: sequences of displacement frames over a
//! set of reference points. Two on-disk forms:
//!
//! - native (always available): one file, `ROMFLEX-SNAPSHOTS 1\n`, a JSON header line, then
//!   little-endian f64 data (per sequence: points N × 3, then each frame's 3N displacements);
//! - CROM's layout (feature `hdf5`, see `crate::io::hdf5`): a directory with one folder per
//!   sequence, `sim_seq_<name>/h5_f_<10-digit frame>.h5` holding `/x` and `/q` (3 × N) and
//!   `/time` (1 × 1), so CROM/LiCROM data can be read too.

use crate::error::{Error, Location, Result};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;

/// One simulated sequence: reference points and displacement frames.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    pub name: String,
    pub points: Vec<[f64; 3]>,
    /// Frame times (s).
    pub times: Vec<f64>,
    /// Per frame, 3N displacements (point-major: u[3p + c]).
    pub frames: Vec<Vec<f64>>,
}

/// A dataset: one or more sequences (all over the same points when they come from one mesh).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SnapshotSet {
    pub sequences: Vec<Sequence>,
}

const MAGIC: &str = "ROMFLEX-SNAPSHOTS 1";

#[derive(Serialize, Deserialize)]
struct HeaderEntry {
    name: String,
    points: usize,
    times: Vec<f64>,
}

impl Sequence {
    /// Shapes agree and values are finite; `origin` names the source in errors.
    pub fn validate(&self, origin: &str) -> Result<()> {
        let n = self.points.len();
        let bad = |m: String| {
            Err(Error::param(
                "snapshots",
                format!("{origin}: sequence `{}`: {m}", self.name),
            ))
        };
        if n == 0 {
            return bad("has no points".into());
        }
        if self.frames.is_empty() {
            return bad("has no frames".into());
        }
        if self.times.len() != self.frames.len() {
            return bad(format!(
                "{} times for {} frames",
                self.times.len(),
                self.frames.len()
            ));
        }
        if let Some(p) = self
            .points
            .iter()
            .position(|x| x.iter().any(|v| !v.is_finite()))
        {
            return bad(format!("point {p} is not finite"));
        }
        for (f, u) in self.frames.iter().enumerate() {
            if u.len() != 3 * n {
                return bad(format!(
                    "frame {f} has {} values for {n} points (needs {})",
                    u.len(),
                    3 * n
                ));
            }
            if let Some(i) = u.iter().position(|v| !v.is_finite()) {
                return bad(format!("frame {f}, value {i} is not finite"));
            }
        }
        Ok(())
    }
}

impl SnapshotSet {
    pub fn validate(&self, origin: &str) -> Result<()> {
        if self.sequences.is_empty() {
            return Err(Error::param("snapshots", format!("{origin}: no sequences")));
        }
        self.sequences.iter().try_for_each(|s| s.validate(origin))
    }

    /// Total frames over all sequences.
    pub fn num_frames(&self) -> usize {
        self.sequences.iter().map(|s| s.frames.len()).sum()
    }

    /// Writes the native format.
    pub fn save(&self, path: &Path) -> Result<()> {
        self.validate(&path.display().to_string())?;
        let header: Vec<HeaderEntry> = self
            .sequences
            .iter()
            .map(|s| HeaderEntry {
                name: s.name.clone(),
                points: s.points.len(),
                times: s.times.clone(),
            })
            .collect();
        let mut out =
            std::io::BufWriter::new(std::fs::File::create(path).map_err(|e| Error::io(path, e))?);
        let json = serde_json::to_string(&header).expect("header serializes");
        let mut write = || -> std::io::Result<()> {
            writeln!(out, "{MAGIC}")?;
            writeln!(out, "{json}")?;
            for s in &self.sequences {
                for v in s.points.iter().flatten().chain(s.frames.iter().flatten()) {
                    out.write_all(&v.to_le_bytes())?;
                }
            }
            out.flush()
        };
        write().map_err(|e| Error::io(path, e))
    }

    /// Reads the native format, with errors naming the file and the line or byte.
    pub fn load(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let mut r = BufReader::new(file);
        let parse = |at: Location, msg: String| Error::Parse {
            file: path.to_path_buf(),
            at,
            msg,
        };
        let mut line = String::new();
        r.read_line(&mut line).map_err(|e| Error::io(path, e))?;
        if line.trim_end() != MAGIC {
            return Err(parse(
                Location::Line(1),
                format!("not a romflex snapshot file (expected `{MAGIC}`)"),
            ));
        }
        line.clear();
        r.read_line(&mut line).map_err(|e| Error::io(path, e))?;
        let header: Vec<HeaderEntry> = serde_json::from_str(&line)
            .map_err(|e| parse(Location::Line(2), format!("header: {e}")))?;
        let mut offset = MAGIC.len() + 1 + line.len();
        let mut read_f64s = |count: usize| -> Result<Vec<f64>> {
            let bytes = count
                .checked_mul(8)
                .ok_or_else(|| parse(Location::Line(2), "sizes overflow".into()))?;
            let mut buf = vec![0u8; bytes];
            r.read_exact(&mut buf).map_err(|_| {
                parse(
                    Location::Byte(offset),
                    format!("file ends before {count} values"),
                )
            })?;
            offset += bytes;
            Ok(buf
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
                .collect())
        };
        let mut sequences = Vec::with_capacity(header.len());
        for h in header {
            let pts = read_f64s(3 * h.points)?;
            let points = pts.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
            let frames = (0..h.times.len())
                .map(|_| read_f64s(3 * h.points))
                .collect::<Result<Vec<_>>>()?;
            sequences.push(Sequence {
                name: h.name,
                points,
                times: h.times,
                frames,
            });
        }
        let mut rest = Vec::new();
        r.read_to_end(&mut rest).map_err(|e| Error::io(path, e))?;
        if !rest.is_empty() {
            return Err(parse(
                Location::Byte(offset),
                format!("{} bytes after the last frame", rest.len()),
            ));
        }
        let set = SnapshotSet { sequences };
        set.validate(&path.display().to_string())?;
        Ok(set)
    }

    /// Reads a dataset: a native file, or (feature `hdf5`) a CROM-layout directory.
    pub fn read(path: &Path) -> Result<Self> {
        if path.is_dir() {
            #[cfg(feature = "hdf5")]
            return crate::io::hdf5::read_crom_dataset(path);
            #[cfg(not(feature = "hdf5"))]
            return Err(Error::Unsupported(format!(
                "{} is a directory (CROM's HDF5 layout): rebuild with `--features hdf5`",
                path.display()
            )));
        }
        Self::load(path)
    }
}
