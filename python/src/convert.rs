//! numpy ↔ Rust at the boundary: dtype, shape and finiteness checked, errors naming the
//! argument. Arrays are read through views in their own memory order (C or Fortran); only the
//! mesh and weights, which romflex owns afterwards, are copied.

use numpy::{
    IntoPyArray, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArrayDyn,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyFloat;

pub fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

/// romflex errors as Python ones: bad input is a `ValueError`, a file that cannot be read an
/// `OSError`, a solver that fails a `RuntimeError`.
pub fn err(e: romflex::Error) -> PyErr {
    match e {
        romflex::Error::Solver(_) => PyRuntimeError::new_err(e.to_string()),
        romflex::Error::Io { .. } => PyOSError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

/// "ndarray of shape (3,) and dtype float32", or the Python type for a non-array.
fn describe(obj: &Bound<'_, PyAny>) -> String {
    match (obj.getattr("shape"), obj.getattr("dtype")) {
        (Ok(s), Ok(d)) => format!("an array of shape {s} and dtype {d}"),
        _ => obj
            .get_type()
            .name()
            .map(|n| n.to_string())
            .unwrap_or_default(),
    }
}

fn check_finite<'a>(
    name: &str,
    values: impl Iterator<Item = &'a f64>,
    cols: usize,
) -> PyResult<()> {
    for (i, v) in values.enumerate() {
        if !v.is_finite() {
            let at = if cols > 1 {
                format!("[{}, {}]", i / cols, i % cols)
            } else {
                format!("[{i}]")
            };
            return Err(value_error(format!("{name}{at} is not finite ({v})")));
        }
    }
    Ok(())
}

/// A finite float64 matrix (rows, cols, values row-major); `cols` fixes the column count.
pub fn floats2(
    obj: &Bound<'_, PyAny>,
    name: &str,
    cols: Option<usize>,
) -> PyResult<(usize, usize, Vec<f64>)> {
    let arr: PyReadonlyArray2<f64> = obj.extract().map_err(|_| {
        value_error(format!(
            "{name} must be a 2-D float64 array, got {}",
            describe(obj)
        ))
    })?;
    let a = arr.as_array();
    let (r, c) = a.dim();
    if let Some(want) = cols
        && c != want
    {
        return Err(value_error(format!(
            "{name} must have {want} columns, got shape ({r}, {c})"
        )));
    }
    check_finite(name, a.iter(), c)?;
    Ok((r, c, a.iter().copied().collect()))
}

/// A finite float64 vector; `len` fixes its length.
pub fn floats1(obj: &Bound<'_, PyAny>, name: &str, len: Option<usize>) -> PyResult<Vec<f64>> {
    let arr: PyReadonlyArray1<f64> = obj.extract().map_err(|_| {
        value_error(format!(
            "{name} must be a 1-D float64 array, got {}",
            describe(obj)
        ))
    })?;
    let a = arr.as_array();
    if let Some(want) = len
        && a.len() != want
    {
        return Err(value_error(format!(
            "{name} must have {want} entries, got {}",
            a.len()
        )));
    }
    check_finite(name, a.iter(), 1)?;
    Ok(a.iter().copied().collect())
}

/// V: n × 3 float64.
pub fn vertices(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<[f64; 3]>> {
    let (_, _, v) = floats2(obj, name, Some(3))?;
    Ok(v.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect())
}

/// Integer entries (int32 or int64, any memory order) of a 1-D or 2-D array.
fn integers(obj: &Bound<'_, PyAny>, name: &str, ndim: usize) -> PyResult<(Vec<usize>, Vec<i64>)> {
    let wrong = || {
        value_error(format!(
            "{name} must be a {ndim}-D int32 or int64 array, got {}",
            describe(obj)
        ))
    };
    let (shape, values): (Vec<usize>, Vec<i64>) =
        if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<i64>>() {
            (a.shape().to_vec(), a.as_array().iter().copied().collect())
        } else if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<i32>>() {
            (
                a.shape().to_vec(),
                a.as_array().iter().map(|&v| i64::from(v)).collect(),
            )
        } else {
            return Err(wrong());
        };
    if shape.len() != ndim {
        return Err(wrong());
    }
    Ok((shape, values))
}

/// T: m × 4 vertex indices in [0, n).
pub fn indices2(obj: &Bound<'_, PyAny>, name: &str, n: usize) -> PyResult<Vec<[u32; 4]>> {
    let (shape, values) = integers(obj, name, 2)?;
    if shape[1] != 4 {
        return Err(value_error(format!(
            "{name} must have 4 columns (tets), got shape ({}, {})",
            shape[0], shape[1]
        )));
    }
    if let Some(i) = values.iter().position(|&v| v < 0 || v as usize >= n) {
        return Err(value_error(format!(
            "{name}[{}, {}] = {} is not a vertex index (V has {n} rows)",
            i / 4,
            i % 4,
            values[i]
        )));
    }
    Ok(values
        .chunks_exact(4)
        .map(|t| [t[0] as u32, t[1] as u32, t[2] as u32, t[3] as u32])
        .collect())
}

/// A vertex index list in [0, n).
pub fn indices1(obj: &Bound<'_, PyAny>, name: &str, n: usize) -> PyResult<Vec<usize>> {
    let (_, values) = integers(obj, name, 1)?;
    if let Some(i) = values.iter().position(|&v| v < 0 || v as usize >= n) {
        return Err(value_error(format!(
            "{name}[{i}] = {} is not a vertex index (V has {n} rows)",
            values[i]
        )));
    }
    Ok(values.into_iter().map(|v| v as usize).collect())
}

/// A scalar for every tet, or one float64 per tet.
pub fn per_tet(obj: &Bound<'_, PyAny>, name: &str, nt: usize) -> PyResult<Vec<f64>> {
    if let Ok(x) = obj.extract::<f64>()
        && !obj.hasattr("shape")?
    {
        if !x.is_finite() {
            return Err(value_error(format!("{name} is not finite ({x})")));
        }
        return Ok(vec![x; nt]);
    }
    floats1(obj, name, Some(nt)).map_err(|e| {
        value_error(format!(
            "{name} must be a number or one float64 per tet: {}",
            e.value(obj.py())
        ))
    })
}

/// The default material of the mode functions: E = 1, ν = 0, ρ = 1 (a unit operator).
pub struct Defaults<'py> {
    pub youngs: Bound<'py, PyAny>,
    pub poisson: Bound<'py, PyAny>,
    pub density: Bound<'py, PyAny>,
}

impl<'py> Defaults<'py> {
    pub fn new(py: Python<'py>) -> Self {
        Defaults {
            youngs: PyFloat::new(py, 1.0).into_any(),
            poisson: PyFloat::new(py, 0.0).into_any(),
            density: PyFloat::new(py, 1.0).into_any(),
        }
    }
}

/// A faer matrix as a new float64 numpy array.
pub fn mat_to_numpy<'py>(py: Python<'py>, m: &faer::Mat<f64>) -> Bound<'py, PyArray2<f64>> {
    numpy::ndarray::Array2::from_shape_fn((m.nrows(), m.ncols()), |(i, j)| m[(i, j)])
        .into_pyarray(py)
}

/// Flat (3n) positions as an n × 3 float64 array (one copy, into numpy's memory).
pub fn points_to_numpy<'py>(
    py: Python<'py>,
    flat: Vec<f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let n = flat.len() / 3;
    let a = numpy::ndarray::Array2::from_shape_vec((n, 3), flat)
        .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    Ok(a.into_pyarray(py))
}

/// A rig pose as romflex's coordinates p (12 per bone: T_k − [I | 0], column-major per bone),
/// from the transforms [`rig_transforms`] reads.
pub fn rig_pose(obj: &Bound<'_, PyAny>, name: &str, bones: usize) -> PyResult<Vec<f64>> {
    Ok(romflex::rig::pose_to_coordinates(&rig_transforms(
        obj, name, bones,
    )?))
}

/// The bones' 3 × 4 transforms relative to rest, given as a (b, 3, 4) array or in fast_cody's
/// flat layout (12b or 12b × 1, p[4b·r + 4k + c] = T_k[r, c]).
pub fn rig_transforms(
    obj: &Bound<'_, PyAny>,
    name: &str,
    bones: usize,
) -> PyResult<Vec<romflex::rig::Affine>> {
    let arr: PyReadonlyArrayDyn<f64> = obj.extract().map_err(|_| {
        value_error(format!(
            "{name} must be a float64 array of shape ({bones}, 3, 4) or ({}), got {}",
            12 * bones,
            describe(obj)
        ))
    })?;
    let a = arr.as_array();
    let shape = a.shape().to_vec();
    let flat: Vec<f64> = a.iter().copied().collect();
    check_finite(name, flat.iter(), 1)?;
    let entry: Box<dyn Fn(usize, usize, usize) -> f64> = match shape.as_slice() {
        [b, 3, 4] if *b == bones => Box::new(|k, r, c| flat[12 * k + 4 * r + c]),
        [len] | [len, 1] if *len == 12 * bones => {
            Box::new(|k, r, c| flat[4 * bones * r + 4 * k + c])
        }
        _ => {
            return Err(value_error(format!(
                "{name} must have shape ({bones}, 3, 4) or ({}), got {shape:?}",
                12 * bones
            )));
        }
    };
    Ok((0..bones)
        .map(|k| std::array::from_fn(|r| std::array::from_fn(|c| entry(k, r, c))))
        .collect())
}
