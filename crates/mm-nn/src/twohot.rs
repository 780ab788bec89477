//! Dreamer V3's value transforms: symlog / symexp and the two-hot encoding
//! over exponentially spaced bins.

use burn::tensor::Tensor;

/// `sign(x) ln(1 + |x|)`.
pub fn symlog<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    x.clone().sign() * (x.abs() + 1.0).log()
}

/// `sign(x) (exp(|x|) - 1)`, the inverse of [`symlog`].
pub fn symexp<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    x.clone().sign() * (x.abs().exp() - 1.0)
}

/// Two-hot encoding of scalars over bins equally spaced in symlog space
/// (Dreamer V3: 255 bins on `[-20, 20]`).
#[derive(Debug, Clone, PartialEq)]
pub struct TwoHot {
    /// Bin centres in symlog space, ascending.
    pub bins: Vec<f32>,
}

impl TwoHot {
    /// `count` bins equally spaced on `[low, high]` in symlog space.
    pub fn new(count: usize, low: f32, high: f32) -> Self {
        let step = (high - low) / (count.max(2) - 1) as f32;
        Self {
            bins: (0..count).map(|i| low + step * i as f32).collect(),
        }
    }

    /// Dreamer V3's bins: 255 on `[-20, 20]`.
    pub fn dreamer() -> Self {
        Self::new(255, -20.0, 20.0)
    }

    /// The two-hot target of each value (`symlog` applied first): weight on
    /// the two nearest bins in proportion to closeness, all on the end bin
    /// outside the range. `[values.len() * bins]`, row-major.
    pub fn encode(&self, values: &[f32]) -> Vec<f32> {
        let n = self.bins.len();
        let mut out = vec![0.0; values.len() * n];
        for (row, &v) in out.chunks_exact_mut(n).zip(values) {
            let y = v.signum() * v.abs().ln_1p();
            let above = self.bins.partition_point(|&b| b <= y);
            if above == 0 {
                row[0] = 1.0;
            } else if above == n {
                row[n - 1] = 1.0;
            } else {
                let (lo, hi) = (self.bins[above - 1], self.bins[above]);
                let w = (y - lo) / (hi - lo);
                row[above - 1] = 1.0 - w;
                row[above] = w;
            }
        }
        out
    }

    /// The expected value under the softmax of one row of `logits` (one
    /// per bin), mapped back with `symexp`: [`TwoHot::decode`] of the
    /// softmax, on the host.
    pub fn mean_of_logits(&self, logits: &[f32]) -> f32 {
        let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let (mut total, mut acc) = (0.0f32, 0.0f32);
        for (v, b) in logits.iter().zip(&self.bins) {
            let e = (v - m).exp();
            total += e;
            acc += e * b;
        }
        let y = acc / total;
        y.signum() * (y.abs().exp() - 1.0)
    }

    /// The expected value under probabilities `[batch, bins]`, mapped back
    /// with `symexp`: `[batch, 1]`.
    pub fn decode(&self, probs: Tensor<2>) -> Tensor<2> {
        let device = probs.device();
        let n = self.bins.len();
        let bins = Tensor::<1>::from_floats(self.bins.as_slice(), &device).reshape([n, 1]);
        symexp(probs.matmul(bins))
    }
}
