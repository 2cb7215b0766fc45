//! File formats beyond meshes: HDF5 trajectories readable by h5py (feature `hdf5`), glTF
//! animations any viewer plays, and the software renderer's PNG/GIF pictures.

pub mod gltf;
#[cfg(feature = "hdf5")]
pub mod hdf5;
pub mod render;
