//! Planning in the latent: the reference's `_estimate_value` (with its
//! episodic terminations) and its policy rollouts, as an
//! `mm_planner::SequenceValue` for MPPI.

use mm_planner::SequenceValue;
use rand_chacha::ChaCha8Rng;

use crate::model::TdMpc2;

/// The model seen from one latent state, for one MPPI call.
#[derive(Debug)]
pub struct LatentPlanner<'a> {
    model: &'a TdMpc2,
    z: Vec<f32>,
    rng: &'a mut ChaCha8Rng,
}

impl<'a> LatentPlanner<'a> {
    /// Plans from latent `z` (`latent_dim` values), drawing the policy's
    /// samples and the value members from `rng`.
    pub fn new(model: &'a TdMpc2, z: Vec<f32>, rng: &'a mut ChaCha8Rng) -> crate::Result<Self> {
        crate::check_len("planning latent", model.config().latent_dim, z.len())?;
        Ok(Self { model, z, rng })
    }

    fn repeated(&self, count: usize) -> Vec<f32> {
        let mut z = Vec::with_capacity(count * self.z.len());
        for _ in 0..count {
            z.extend_from_slice(&self.z);
        }
        z
    }
}

impl SequenceValue for LatentPlanner<'_> {
    fn values(
        &mut self,
        actions: &[f32],
        horizon: usize,
        count: usize,
        out: &mut [f32],
    ) -> mm_core::Result<()> {
        let m = self.model;
        let ad = m.config().action_dim;
        let gamma = m.config().gamma;
        let mut z = self.repeated(count);
        out[..count].fill(0.0);
        // 0.0 once a sequence has (by the termination head) ended: the
        // reference counts a step's reward if no earlier step terminated,
        // and the value at the horizon if none did.
        let mut alive = vec![1.0f32; count];
        let mut discount = 1.0f32;
        for t in 0..horizon {
            let a = &actions[t * count * ad..(t + 1) * count * ad];
            let r = m.rewards(&z, a, count)?;
            z = m.next(&z, a, count)?;
            for ((o, rv), live) in out.iter_mut().zip(&r).zip(&alive) {
                *o += discount * live * rv;
            }
            discount *= gamma;
            if let Some(p) = m.terminations(&z, count)? {
                for (live, pv) in alive.iter_mut().zip(p) {
                    if pv > 0.5 {
                        *live = 0.0;
                    }
                }
            }
        }
        let a = m.policy_actions(&z, count, Some(&mut *self.rng))?;
        let v = m.value(&z, &a, count, self.rng)?;
        for ((o, vv), live) in out.iter_mut().zip(&v).zip(&alive) {
            *o += discount * live * vv;
        }
        Ok(())
    }

    fn policy_sequences(
        &mut self,
        horizon: usize,
        count: usize,
        out: &mut [f32],
    ) -> mm_core::Result<()> {
        let m = self.model;
        let ad = m.config().action_dim;
        let mut z = self.repeated(count);
        for t in 0..horizon {
            let a = m.policy_actions(&z, count, Some(&mut *self.rng))?;
            out[t * count * ad..(t + 1) * count * ad].copy_from_slice(&a);
            if t + 1 < horizon {
                z = m.next(&z, &a, count)?;
            }
        }
        Ok(())
    }
}
