//! Arrays and errors between NumPy and the workspace crates: float64 views, shapes, `ValueError`s.

use std::borrow::Cow;

use numpy::{PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

/// A float64 NumPy vector and matrix handed to Python.
pub(crate) type Vector<'py> = Bound<'py, PyArray1<f64>>;
pub(crate) type Matrix<'py> = Bound<'py, PyArray2<f64>>;

pub(crate) fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// A failure of the environment itself (not of the caller's input).
pub(crate) fn env_failure(e: envs::EnvError) -> PyErr {
    PyRuntimeError::new_err(e.to_string())
}

pub(crate) fn f64_array<'py>(
    name: &str,
    obj: &'py Bound<'py, PyAny>,
) -> PyResult<(numpy::PyReadonlyArrayDyn<'py, f64>, Vec<usize>)> {
    let Ok(arr) = obj.cast::<PyArrayDyn<f64>>() else {
        let dtype = obj.getattr("dtype").map(|d| d.to_string()).unwrap_or_else(|_| obj.get_type().to_string());
        return Err(PyValueError::new_err(format!("{name}: expected a float64 NumPy array, got {dtype}")));
    };
    let ro = arr.readonly();
    let shape = ro.shape().to_vec();
    Ok((ro, shape))
}

/// `obj` as a float64 NumPy array: float64 arrays as they are, float32 and float16 arrays widened
/// (exactly); anything else is a `ValueError` naming `name`.
pub(crate) fn widened_f64<'py>(name: &str, obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    if let Ok(arr) = obj.cast::<PyArrayDyn<f64>>() {
        return Ok(arr.clone());
    }
    let dtype = obj.getattr("dtype").map(|d| d.to_string()).unwrap_or_else(|_| obj.get_type().to_string());
    if matches!(dtype.as_str(), "float32" | "float16") {
        let wide = obj.call_method1("astype", ("float64",))?;
        return Ok(wide.cast::<PyArrayDyn<f64>>()?.clone());
    }
    Err(PyValueError::new_err(format!("{name}: expected a float64 or float32 NumPy array, got {dtype}")))
}

/// The array's values in C (row-major) order: borrowed when C-contiguous, else copied.
/// (`as_slice` also accepts Fortran-ordered arrays, in memory order, so contiguity is checked first.)
pub(crate) fn flat<'a>(ro: &'a numpy::PyReadonlyArrayDyn<'_, f64>) -> Cow<'a, [f64]> {
    if ro.is_c_contiguous()
        && let Ok(s) = ro.as_slice()
    {
        return Cow::Borrowed(s);
    }
    Cow::Owned(ro.as_array().iter().copied().collect())
}

pub(crate) fn shape_str(s: &[usize]) -> String {
    format!("[{}]", s.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(", "))
}

/// Checks MU [N, d] and LS [d] or [N, d]; returns (N, d).
pub(crate) fn policy_shapes(mu: &[usize], ls: &[usize]) -> PyResult<(usize, usize)> {
    if mu.len() != 2 {
        return Err(PyValueError::new_err(format!("mu: shape {}, expected a 2-D array [N, d]", shape_str(mu))));
    }
    let (n, d) = (mu[0], mu[1]);
    if !(ls == [d] || ls == [n, d]) {
        return Err(PyValueError::new_err(format!(
            "log_std: shape {}, expected [{d}] or [{n}, {d}] to match mu {}",
            shape_str(ls),
            shape_str(mu)
        )));
    }
    Ok((n, d))
}

pub(crate) fn parse_enum<T: std::str::FromStr>(name: &str, s: &str) -> PyResult<T>
where
    T::Err: std::fmt::Display,
{
    s.parse::<T>().map_err(|e| PyValueError::new_err(format!("{name}: {e}")))
}
