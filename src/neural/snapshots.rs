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
use std::io::Write;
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
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::parse(path, &bytes)
    }

    /// Parses the native format (`path` names the source in errors). The header's sizes are
    /// checked against the data before anything is allocated for it.
    pub fn parse(path: &Path, bytes: &[u8]) -> Result<Self> {
        let parse = |at: Location, msg: String| Error::Parse {
            file: path.to_path_buf(),
            at,
            msg,
        };
        let mut lines = bytes.splitn(3, |&b| b == b'\n');
        let magic = lines.next().unwrap_or_default();
        if magic != MAGIC.as_bytes() {
            return Err(parse(
                Location::Line(1),
                format!("not a romflex snapshot file (expected `{MAGIC}`)"),
            ));
        }
        let header_line = lines
            .next()
            .ok_or_else(|| parse(Location::Line(2), "no header".into()))?;
        let header: Vec<HeaderEntry> = std::str::from_utf8(header_line)
            .map_err(|e| e.to_string())
            .and_then(|t| serde_json::from_str(t).map_err(|e| e.to_string()))
            .map_err(|e| parse(Location::Line(2), format!("header: {e}")))?;
        let start = MAGIC.len() + 1 + header_line.len() + 1;
        let data = bytes.get(start..).unwrap_or_default();
        // Values the header promises: per sequence 3N for the points and 3N per frame.
        let expected = header.iter().try_fold(0usize, |acc, h| {
            h.points
                .checked_mul(3)
                .and_then(|p| p.checked_mul(h.times.len().checked_add(1)?))
                .and_then(|v| acc.checked_add(v))
        });
        match expected.and_then(|v| v.checked_mul(8)) {
            Some(len) if len == data.len() => {}
            Some(len) if len > data.len() => {
                return Err(parse(
                    Location::Byte(start + data.len()),
                    format!(
                        "file ends after {} of the {len} data bytes the header promises",
                        data.len()
                    ),
                ));
            }
            Some(len) => {
                return Err(parse(
                    Location::Byte(start + len),
                    format!("{} bytes after the last frame", data.len() - len),
                ));
            }
            None => return Err(parse(Location::Line(2), "header sizes overflow".into())),
        }
        let mut values = data
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")));
        let mut take = |count: usize| -> Vec<f64> { values.by_ref().take(count).collect() };
        let sequences = header
            .into_iter()
            .map(|h| {
                let pts = take(3 * h.points);
                let points = pts.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
                let frames = (0..h.times.len()).map(|_| take(3 * h.points)).collect();
                Sequence {
                    name: h.name,
                    points,
                    times: h.times,
                    frames,
                }
            })
            .collect();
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
