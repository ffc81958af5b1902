//! A minimal dense tensor: row-major (C order) data with a shape, the common
//! currency between stages (images `C x H x W`, batches `N x C x H x W`).

use crate::{Error, Real, Result};

/// Dense row-major tensor of any element type.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor<T> {
    shape: Vec<usize>,
    data: Vec<T>,
}

impl<T: Copy> Tensor<T> {
    /// A tensor from its shape and row-major data; the lengths must agree.
    pub fn from_vec(shape: &[usize], data: Vec<T>) -> Result<Self> {
        let n = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        match n {
            Some(n) if n == data.len() => Ok(Tensor {
                shape: shape.to_vec(),
                data,
            }),
            _ => Err(Error::shape(
                "tensor data",
                format!("{shape:?}"),
                format!("{} elements", data.len()),
            )),
        }
    }
    /// A tensor filled with `value`.
    pub fn full(shape: &[usize], value: T) -> Self {
        let n = shape.iter().product();
        Tensor {
            shape: shape.to_vec(),
            data: vec![value; n],
        }
    }
    /// The shape.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }
    /// The row-major data.
    pub fn data(&self) -> &[T] {
        &self.data
    }
    /// The row-major data, mutable.
    pub fn data_mut(&mut self) -> &mut [T] {
        &mut self.data
    }
    /// Consume into the row-major data.
    pub fn into_vec(self) -> Vec<T> {
        self.data
    }
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.data.len()
    }
    /// True when there are no elements.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
    /// Same data under a new shape with the same element count.
    pub fn reshape(self, shape: &[usize]) -> Result<Self> {
        Self::from_vec(shape, self.data)
    }
    /// Element-wise map into a new tensor.
    pub fn map<U: Copy>(&self, f: impl Fn(T) -> U) -> Tensor<U> {
        Tensor {
            shape: self.shape.clone(),
            data: self.data.iter().map(|&x| f(x)).collect(),
        }
    }
}

impl<T: Real> Tensor<T> {
    /// A tensor of zeros.
    pub fn zeros(shape: &[usize]) -> Self {
        Self::full(shape, T::zero())
    }
    /// Element-wise conversion to another float type.
    pub fn cast<U: Real>(&self) -> Tensor<U> {
        self.map(|x| U::from_f64(x.to_f64()))
    }
    /// Error naming `what` if any element is NaN or infinite.
    pub fn ensure_finite(&self, what: &str) -> Result<()> {
        crate::base::error::ensure_finite(what, &self.data)
    }
}
