//! Writes simulation frames in the formats a scene asks for: VTU frames with a PVD index
//! (ParaView), OBJ boundary surfaces, MEDIT meshes, (feature `hdf5`) one HDF5 trajectory, and
//! pictures of the boundary surface: PNG frames, an animated GIF and a glTF animation, made at
//! [`FrameWriter::finish`] once every frame is known (so one camera frames the whole motion).

use crate::error::{Error, Result};
use crate::mesh::io::{medit, obj, vtu, write_file};
use crate::mesh::{TetMesh, boundary_faces};
use crate::scene::OutputFormat;
use std::path::{Path, PathBuf};

pub struct FrameWriter {
    dir: PathBuf,
    formats: Vec<OutputFormat>,
    frames: Vec<(f64, String)>,
    boundary: Vec<[u32; 3]>,
    cell_youngs: Vec<f64>,
    cell_labels: Option<Vec<i32>>,
    /// The boundary surface for pictures: its vertices (mesh indices), its faces on them, and
    /// their positions at every written frame.
    surface: Option<Surface>,
    #[cfg(feature = "hdf5")]
    h5: Option<crate::io::hdf5::TrajectoryWriter>,
}

/// The surface pictures and glTF show, as its own small mesh, and its frames: the tet mesh's
/// boundary, or a render surface embedded in the tet mesh (positions carried barycentrically).
pub struct Surface {
    /// Boundary: the mesh vertex of each surface vertex (empty for an embedded surface).
    pub vertices: Vec<usize>,
    pub faces: Vec<[u32; 3]>,
    pub frames: Vec<Vec<[f64; 3]>>,
    pub times: Vec<f64>,
    /// An embedded surface: its stencils in the tet mesh.
    embedding: Option<crate::mesh::transfer::BarycentricMap>,
    /// The texture of an embedded surface: per-vertex coordinates and the PNG file's bytes.
    pub texture: Option<(Vec<[f64; 2]>, Vec<u8>)>,
}

impl Surface {
    /// The mesh's boundary, its vertices renumbered compactly.
    pub fn of(mesh: &TetMesh) -> Self {
        let faces = boundary_faces(mesh);
        let mut index = vec![u32::MAX; mesh.num_vertices()];
        let mut vertices = Vec::new();
        let faces = faces
            .iter()
            .map(|f| {
                f.map(|v| {
                    let v = v as usize;
                    if index[v] == u32::MAX {
                        index[v] = vertices.len() as u32;
                        vertices.push(v);
                    }
                    index[v]
                })
            })
            .collect();
        Surface {
            vertices,
            faces,
            frames: Vec::new(),
            times: Vec::new(),
            embedding: None,
            texture: None,
        }
    }

    /// A textured surface (given in the mesh file's units, scaled by `scale` as the mesh was)
    /// embedded in `mesh`, with the PNG it is painted with.
    pub fn embedded(
        mesh: &TetMesh,
        surface: &obj::TexturedSurface,
        scale: f64,
        png: Vec<u8>,
        png_path: &Path,
    ) -> Result<Self> {
        let png = crate::io::gltf::png_for_gltf(&png, png_path)?;
        let rest: Vec<[f64; 3]> = surface
            .positions
            .iter()
            .map(|p| p.map(|c| c * scale))
            .collect();
        Ok(Surface {
            vertices: Vec::new(),
            faces: surface.faces.clone(),
            frames: Vec::new(),
            times: Vec::new(),
            embedding: Some(crate::mesh::transfer::BarycentricMap::new(mesh, &rest)?),
            texture: Some((surface.uvs.clone(), png)),
        })
    }

    /// Records the surface's positions from flat 3n mesh positions.
    pub fn push(&mut self, time: f64, x: &[f64]) {
        self.frames.push(match &self.embedding {
            Some(map) => map.map_positions(x),
            None => self
                .vertices
                .iter()
                .map(|&v| [x[3 * v], x[3 * v + 1], x[3 * v + 2]])
                .collect(),
        });
        self.times.push(time);
    }
}

impl FrameWriter {
    pub fn new(
        dir: &Path,
        formats: &[OutputFormat],
        mesh: &TetMesh,
        cell_youngs: Vec<f64>,
        cell_labels: Option<Vec<i32>>,
    ) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        #[cfg(feature = "hdf5")]
        let h5 = if formats.contains(&OutputFormat::H5) {
            Some(crate::io::hdf5::TrajectoryWriter::create(
                &dir.join("trajectory.h5"),
                mesh,
            )?)
        } else {
            None
        };
        #[cfg(not(feature = "hdf5"))]
        if formats.contains(&OutputFormat::H5) {
            return Err(Error::param(
                "output.formats",
                "`h5` needs romflex built with the `hdf5` feature",
            ));
        }
        Ok(FrameWriter {
            dir: dir.to_path_buf(),
            formats: formats.to_vec(),
            frames: Vec::new(),
            boundary: if formats.contains(&OutputFormat::Obj) {
                boundary_faces(mesh)
            } else {
                Vec::new()
            },
            cell_youngs,
            cell_labels,
            surface: formats
                .iter()
                .any(|f| {
                    matches!(
                        f,
                        OutputFormat::Png | OutputFormat::Gif | OutputFormat::Gltf
                    )
                })
                .then(|| Surface::of(mesh)),
            #[cfg(feature = "hdf5")]
            h5,
        })
    }

    /// Pictures and glTF show `surface` instead of the mesh's boundary.
    pub fn with_surface(mut self, surface: Surface) -> Self {
        if self.surface.is_some() {
            self.surface = Some(surface);
        }
        self
    }

    /// Writes what needs every frame: PNG pictures (`frame_XXXXX.png`), the GIF (`motion.gif`,
    /// one frame per written frame, 40 ms each) and the glTF animation (`motion.glb`). Returns
    /// the files written.
    pub fn finish(self) -> Result<Vec<PathBuf>> {
        use crate::io::{gltf, render};
        let Some(surface) = &self.surface else {
            return Ok(Vec::new());
        };
        let mut written = Vec::new();
        let wants = |f: OutputFormat| self.formats.contains(&f);
        if wants(OutputFormat::Png) || wants(OutputFormat::Gif) {
            let pictures = render::render_frames(
                &surface.frames,
                &surface.faces,
                None,
                render::View::default(),
            )?;
            if wants(OutputFormat::Png) {
                for (k, p) in pictures.iter().enumerate() {
                    let path = self.dir.join(format!("frame_{k:05}.png"));
                    p.save_png(&path)?;
                    written.push(path);
                }
            }
            if wants(OutputFormat::Gif) {
                let path = self.dir.join("motion.gif");
                render::save_gif(&path, &pictures, 40)?;
                written.push(path);
            }
        }
        if wants(OutputFormat::Gltf) {
            let path = self.dir.join("motion.glb");
            gltf::write_glb(
                &path,
                &gltf::SurfaceAnimation {
                    faces: &surface.faces,
                    frames: &surface.frames,
                    times: &surface.times,
                    color: [0.75, 0.78, 0.85, 1.0],
                    texture: surface
                        .texture
                        .as_ref()
                        .map(|(uvs, png)| gltf::Texture { uvs, png }),
                },
            )?;
            written.push(path);
        }
        Ok(written)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn frames_written(&self) -> usize {
        self.frames.len()
    }

    /// Writes one frame: positions x and velocities v (flat 3n) at `time`.
    pub fn write(&mut self, mesh: &TetMesh, time: f64, x: &[f64], v: &[f64]) -> Result<()> {
        let k = self.frames.len();
        let pos: Vec<[f64; 3]> = x.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        for fmt in self.formats.clone() {
            match fmt {
                OutputFormat::Vtu => {
                    let disp: Vec<[f64; 3]> = pos
                        .iter()
                        .zip(&mesh.vertices)
                        .map(|(p, r)| [p[0] - r[0], p[1] - r[1], p[2] - r[2]])
                        .collect();
                    let vel: Vec<[f64; 3]> =
                        v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
                    let mut cells = vec![vtu::Field::Scalar("youngs", &self.cell_youngs)];
                    if let Some(l) = &self.cell_labels {
                        cells.push(vtu::Field::Int("label", l));
                    }
                    let text = vtu::write(
                        mesh,
                        &pos,
                        &[
                            vtu::Field::Vector("displacement", &disp),
                            vtu::Field::Vector("velocity", &vel),
                        ],
                        &cells,
                    );
                    let name = format!("frame_{k:05}.vtu");
                    write_file(&self.dir.join(&name), text.as_bytes())?;
                    self.frames.push((time, name));
                    let pvd = vtu::write_pvd(&self.frames);
                    write_file(&self.dir.join("frames.pvd"), pvd.as_bytes())?;
                }
                OutputFormat::Obj => {
                    let text = obj::write_faces(&self.boundary, &pos);
                    write_file(
                        &self.dir.join(format!("surface_{k:05}.obj")),
                        text.as_bytes(),
                    )?;
                }
                OutputFormat::Mesh => {
                    let deformed = TetMesh {
                        vertices: pos.clone(),
                        tets: mesh.tets.clone(),
                    };
                    let text = medit::write(&deformed, self.cell_labels.as_deref());
                    write_file(
                        &self.dir.join(format!("frame_{k:05}.mesh")),
                        text.as_bytes(),
                    )?;
                }
                OutputFormat::H5 =>
                {
                    #[cfg(feature = "hdf5")]
                    if let Some(h5) = &mut self.h5 {
                        h5.append(time, x, v)?;
                    }
                }
                // Rendered at `finish`, from the surface recorded below.
                OutputFormat::Png | OutputFormat::Gif | OutputFormat::Gltf => {}
            }
        }
        if let Some(surface) = &mut self.surface {
            surface.push(time, x);
        }
        if !self.formats.contains(&OutputFormat::Vtu) {
            self.frames.push((time, String::new()));
        }
        Ok(())
    }
}
