//! File formats beyond meshes. HDF5 (feature `hdf5`) holds trajectories readable by h5py.

pub mod hdf5;
