//! Simplicial normalisation (TD-MPC2's `SimNorm`, Hansen et al. 2024;
//! nicklashansen/tdmpc2 `tdmpc2/common/layers.py`): a latent vector cut
//! into groups of `group` values, each group replaced by its softmax, so
//! that the latent lies on a product of simplices. The reference uses
//! groups of 8 (`simnorm_dim: 8`).

use crate::{Error, Result};

fn check(what: &str, len: usize, group: usize) -> Result<()> {
    if group == 0 || !len.is_multiple_of(group) {
        return Err(Error::Config(format!(
            "simnorm: {what} holds {len} values, not a whole number of groups of {group}"
        )));
    }
    Ok(())
}

/// `out` = the softmax of every `group` consecutive values of `x` (any
/// number of rows, laid out one after the other). Refused when the
/// lengths differ or are not whole groups.
pub fn simnorm(x: &[f32], group: usize, out: &mut [f32]) -> Result<()> {
    check("the input", x.len(), group)?;
    if out.len() != x.len() {
        return Err(Error::Config(format!(
            "simnorm: {} outputs for {} inputs",
            out.len(),
            x.len()
        )));
    }
    for (xs, ys) in x.chunks_exact(group).zip(out.chunks_exact_mut(group)) {
        let max = xs.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0.0f32;
        for (y, &v) in ys.iter_mut().zip(xs) {
            *y = (v - max).exp();
            sum += *y;
        }
        let inv = 1.0 / sum;
        ys.iter_mut().for_each(|y| *y *= inv);
    }
    Ok(())
}

/// The gradient through [`simnorm`]: given its output `y` and the
/// gradient `dy` of a loss with respect to it, writes the gradient with
/// respect to its input into `dx` (per group, `y * (dy - <dy, y>)`).
pub fn simnorm_backward(y: &[f32], dy: &[f32], group: usize, dx: &mut [f32]) -> Result<()> {
    check("the output", y.len(), group)?;
    if dy.len() != y.len() || dx.len() != y.len() {
        return Err(Error::Config(format!(
            "simnorm backward: {} outputs, {} output gradients, {} input gradients",
            y.len(),
            dy.len(),
            dx.len()
        )));
    }
    for ((ys, dys), dxs) in y
        .chunks_exact(group)
        .zip(dy.chunks_exact(group))
        .zip(dx.chunks_exact_mut(group))
    {
        let dot: f32 = ys.iter().zip(dys).map(|(a, b)| a * b).sum();
        for ((d, &a), &g) in dxs.iter_mut().zip(ys).zip(dys) {
            *d = a * (g - dot);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(n: usize, seed: u32) -> Vec<f32> {
        // A fixed, irregular sequence in about [-3, 3].
        (0..n)
            .map(|i| (i as f32 * 1.618 + seed as f32 * 0.7).sin() * 3.0)
            .collect()
    }

    #[test]
    fn every_group_is_a_distribution() {
        let x = values(48, 1);
        let mut y = vec![0.0; 48];
        simnorm(&x, 8, &mut y).expect("whole groups");
        for g in y.chunks_exact(8) {
            let sum: f32 = g.iter().sum();
            assert!((sum - 1.0).abs() < 1e-6, "{sum}");
            assert!(g.iter().all(|&v| v > 0.0));
        }
        // Shifting a group's inputs by a constant changes nothing.
        let shifted: Vec<f32> = x.iter().map(|v| v + 100.0).collect();
        let mut z = vec![0.0; 48];
        simnorm(&shifted, 8, &mut z).expect("whole groups");
        for (a, b) in y.iter().zip(&z) {
            assert!((a - b).abs() < 1e-5);
        }
    }

    #[test]
    fn the_gradient_matches_finite_differences() {
        let (n, group) = (24, 8);
        let x = values(n, 2);
        let w = values(n, 5);
        let loss = |x: &[f32]| -> f64 {
            let mut y = vec![0.0; x.len()];
            simnorm(x, group, &mut y).expect("whole groups");
            y.iter().zip(&w).map(|(a, b)| f64::from(a * b)).sum()
        };
        let mut y = vec![0.0; n];
        simnorm(&x, group, &mut y).expect("whole groups");
        let mut dx = vec![0.0; n];
        simnorm_backward(&y, &w, group, &mut dx).expect("whole groups");
        let eps = 1e-3f32;
        for i in 0..n {
            let mut plus = x.clone();
            plus[i] += eps;
            let mut minus = x.clone();
            minus[i] -= eps;
            let numeric = (loss(&plus) - loss(&minus)) / (2.0 * f64::from(eps));
            assert!(
                (numeric - f64::from(dx[i])).abs() < 1e-3,
                "{i}: {numeric} vs {}",
                dx[i]
            );
        }
    }

    #[test]
    fn partial_groups_and_mismatched_buffers_are_refused() {
        let mut out = vec![0.0; 12];
        assert!(simnorm(&[0.0; 12], 8, &mut out).is_err());
        assert!(simnorm(&[0.0; 16], 8, &mut out).is_err());
        assert!(simnorm(&[0.0; 8], 0, &mut out[..8]).is_err());
        let mut dx = vec![0.0; 8];
        assert!(simnorm_backward(&[0.125; 8], &[0.0; 7], 8, &mut dx).is_err());
    }
}
