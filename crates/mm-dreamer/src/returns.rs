//! Dreamer V3's returns of imagined rollouts and their normalisation
//! (danijar/dreamerv3, `dreamerv3/agent.py`, `imag_loss` and
//! `lambda_return`; `embodied/jax/utils.py`, `Normalize`).

use serde::{Deserialize, Serialize};

/// Lambda-returns of `rows` imagined rollouts of `horizon` steps (`(rows,
/// horizon)`), written
/// into `out` (`[horizon, rows]`, step-major):
/// `R_t = r_{t+1} + gamma c_{t+1} ((1 - lambda) v_{t+1} + lambda R_{t+1})`,
/// `R_H = v_H`. `values` holds `horizon + 1` step-major blocks of `rows`
/// (the start included); `rewards` and `conts` `[rows, horizon]` (row-major,
/// as `mm_core::Imagination` holds them: entry `t` is the step into state
/// `t + 1`). The reference trains its continuation head on `gamma (1 -
/// terminal)` and discounts with 1 (`contdisc`); multiplying the predicted
/// continuation by `gamma` here is the same return.
pub fn lambda_returns(
    (rows, horizon): (usize, usize),
    rewards: &[f32],
    conts: &[f32],
    values: &[f32],
    gamma: f32,
    lambda: f32,
    out: &mut Vec<f32>,
) {
    out.clear();
    out.resize(rows * horizon, 0.0);
    for r in 0..rows {
        let mut next = values[horizon * rows + r];
        for t in (0..horizon).rev() {
            let live = gamma * conts[r * horizon + t];
            let v_next = values[(t + 1) * rows + r];
            let ret = rewards[r * horizon + t] + live * ((1.0 - lambda) * v_next + lambda * next);
            out[t * rows + r] = ret;
            next = ret;
        }
    }
}

/// Each step's weight in the losses: the predicted probability that the
/// imagined episode is still running there, discounted,
/// `w_0 = 1`, `w_t = w_{t-1} gamma c_t` (`[horizon, rows]`, step-major;
/// `conts` as in [`lambda_returns`]). The reference also multiplies in the
/// start state's continuation, which is about 1 at a real state.
pub fn step_weights(rows: usize, horizon: usize, conts: &[f32], gamma: f32, out: &mut Vec<f32>) {
    out.clear();
    out.resize(rows * horizon, 0.0);
    for r in 0..rows {
        let mut w = 1.0;
        for t in 0..horizon {
            out[t * rows + r] = w;
            w *= gamma * conts[r * horizon + t];
        }
    }
}

/// The `q`-th percentile of `values` (linear interpolation between order
/// statistics, numpy's default); NaN for no values.
pub fn percentile(values: &[f32], q: f32) -> f32 {
    if values.is_empty() {
        return f32::NAN;
    }
    let mut v: Vec<f32> = values.to_vec();
    v.sort_by(f32::total_cmp);
    let pos = (q / 100.0).clamp(0.0, 1.0) * (v.len() - 1) as f32;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let frac = pos - lo as f32;
    v[lo] + (v[hi] - v[lo]) * frac
}

/// The return scale of the actor's advantages: exponential moving averages
/// of the 5th and 95th percentiles of the returns, the scale their
/// distance but at least `limit` (`retnorm: {impl: perc, rate: 0.01,
/// limit: 1.0, perclo: 5, perchi: 95, debias: False}`), so that small
/// returns are not blown up to unit scale.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReturnNorm {
    /// EMA rate of each percentile.
    pub rate: f32,
    /// The smallest scale.
    pub limit: f32,
    /// Lower percentile.
    pub low: f32,
    /// Upper percentile.
    pub high: f32,
}

impl Default for ReturnNorm {
    fn default() -> Self {
        Self {
            rate: 0.01,
            limit: 1.0,
            low: 5.0,
            high: 95.0,
        }
    }
}

/// The running percentiles of a [`ReturnNorm`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReturnStats {
    /// EMA of the lower percentile.
    pub low: f32,
    /// EMA of the upper percentile.
    pub high: f32,
}

impl ReturnNorm {
    /// Folds a batch of returns into `stats` and returns the scale to divide
    /// advantages by, `max(limit, high - low)`.
    pub fn update(&self, stats: &mut ReturnStats, returns: &[f32]) -> f32 {
        if !returns.is_empty() {
            let (lo, hi) = (
                percentile(returns, self.low),
                percentile(returns, self.high),
            );
            stats.low += self.rate * (lo - stats.low);
            stats.high += self.rate * (hi - stats.high);
        }
        self.scale(stats)
    }

    /// The scale of `stats` without updating them.
    pub fn scale(&self, stats: &ReturnStats) -> f32 {
        (stats.high - stats.low).max(self.limit)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lambda_returns_match_the_recursion_by_hand() {
        // One row, two steps: r = [1, 2], c = [1, 0.5], v = [0, 10, 20].
        let (gamma, lambda) = (0.9, 0.5);
        let mut out = Vec::new();
        lambda_returns(
            (1, 2),
            &[1.0, 2.0],
            &[1.0, 0.5],
            &[0.0, 10.0, 20.0],
            gamma,
            lambda,
            &mut out,
        );
        let r1 = 2.0 + 0.9 * 0.5 * (0.5 * 20.0 + 0.5 * 20.0);
        let r0 = 1.0 + 0.9 * (0.5 * 10.0 + 0.5 * r1);
        assert!((out[1] - r1).abs() < 1e-5, "{out:?}");
        assert!((out[0] - r0).abs() < 1e-5, "{out:?}");
    }

    #[test]
    fn lambda_one_is_the_discounted_sum_and_lambda_zero_one_step_bootstrap() {
        let rewards = [1.0, 1.0, 1.0];
        let conts = [1.0; 3];
        let values = [5.0, 5.0, 5.0, 5.0];
        let mut out = Vec::new();
        lambda_returns((1, 3), &rewards, &conts, &values, 0.5, 1.0, &mut out);
        assert!((out[0] - (1.0 + 0.5 + 0.25 + 0.125 * 5.0)).abs() < 1e-6);
        lambda_returns((1, 3), &rewards, &conts, &values, 0.5, 0.0, &mut out);
        assert!(out.iter().all(|&r| (r - 3.5).abs() < 1e-6), "{out:?}");
    }

    #[test]
    fn rows_are_independent_and_step_major() {
        let mut both = Vec::new();
        // Rows 0 and 1, horizon 2; values step-major [v0 r0, v0 r1, v1 ..].
        lambda_returns(
            (2, 2),
            &[1.0, 2.0, 3.0, 4.0],
            &[1.0, 1.0, 0.0, 1.0],
            &[0.0, 0.0, 1.0, 2.0, 3.0, 4.0],
            1.0,
            0.0,
            &mut both,
        );
        // Row 0: R_0 = 1 + v1 = 2, R_1 = 2 + v2 = 5; row 1 (c_0 = 0):
        // R_0 = 3, R_1 = 4 + 4 = 8.
        assert_eq!(both, vec![2.0, 3.0, 5.0, 8.0]);
    }

    #[test]
    fn weights_fall_with_termination() {
        let mut w = Vec::new();
        step_weights(1, 3, &[1.0, 0.0, 1.0], 0.5, &mut w);
        assert_eq!(w, vec![1.0, 0.5, 0.0]);
    }

    #[test]
    fn percentiles_interpolate_like_numpy() {
        let v = [4.0, 1.0, 3.0, 2.0, 5.0];
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert_eq!(percentile(&v, 50.0), 3.0);
        assert!((percentile(&v, 5.0) - 1.2).abs() < 1e-6);
        assert!((percentile(&v, 95.0) - 4.8).abs() < 1e-6);
        assert!(percentile(&[], 50.0).is_nan());
    }

    #[test]
    fn the_scale_never_falls_below_its_limit() {
        let norm = ReturnNorm::default();
        let mut stats = ReturnStats::default();
        assert_eq!(norm.update(&mut stats, &[0.1, 0.2]), 1.0);
        let wide: Vec<f32> = (0..101).map(|i| i as f32 * 10.0).collect();
        for _ in 0..2000 {
            norm.update(&mut stats, &wide);
        }
        assert!((norm.scale(&stats) - 900.0).abs() < 1.0, "{stats:?}");
    }
}
