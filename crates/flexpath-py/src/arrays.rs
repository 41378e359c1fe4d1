//! numpy arrays in and out: shapes checked with messages that name the argument.

use numpy::{AllowTypeChange, PyArray1, PyArrayLikeDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::error;

/// Any array-like of numbers (lists too), converted to float64.
pub(crate) type ArrayIn<'py> = PyArrayLikeDyn<'py, f64, AllowTypeChange>;

fn shape_text(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// The values of `a` in C order after checking its shape against `want` (`None`: any
/// length), with `what` in the message.
pub(crate) fn values(a: &ArrayIn<'_>, what: &str, want: &[Option<usize>]) -> PyResult<Vec<f64>> {
    let shape = a.shape();
    let ok = shape.len() == want.len()
        && shape
            .iter()
            .zip(want)
            .all(|(s, w)| w.is_none_or(|w| *s == w));
    if !ok {
        let expected: Vec<String> = want
            .iter()
            .map(|w| w.map_or("N".to_string(), |v| v.to_string()))
            .collect();
        let expected = if expected.len() == 1 {
            format!("({},)", expected[0])
        } else {
            format!("({})", expected.join(", "))
        };
        return Err(error(format!(
            "{what} must have shape {expected}, got {}",
            shape_text(shape)
        )));
    }
    Ok(a.as_array().iter().copied().collect())
}

/// A joint vector `(7,)`, every entry finite.
pub(crate) fn joints(a: &ArrayIn<'_>, what: &str) -> PyResult<[f64; 7]> {
    let v = values(a, what, &[Some(7)])?;
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(error(format!("{what}[{i}] is not finite")));
    }
    let mut q = [0.0; 7];
    q.copy_from_slice(&v);
    Ok(q)
}

/// `values` reshaped to `shape` (C order).
pub(crate) fn out<'py, const N: usize>(
    py: Python<'py>,
    values: Vec<f64>,
    shape: [usize; N],
) -> PyResult<Bound<'py, PyAny>>
where
    [usize; N]: numpy::ndarray::IntoDimension,
{
    let a = PyArray1::from_vec(py, values);
    Ok(a.reshape(shape)?.into_any())
}

/// A 1-D array of `values`.
pub(crate) fn vector<'py>(py: Python<'py>, values: &[f64]) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, values)
}
