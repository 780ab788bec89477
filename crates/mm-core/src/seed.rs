//! Deterministic derivation of child seeds from the configured seed.

/// Derives a child seed from `seed` and a path of indices (environment index,
/// episode index, ...) with SplitMix64 mixing.
///
/// Every random stream of the toolkit starts from the config seed through this
/// function, so results do not depend on thread count or scheduling.
pub fn derive_seed(seed: u64, path: &[u64]) -> u64 {
    let mut state = splitmix64(seed ^ 0x6a09_e667_f3bc_c908);
    for &p in path {
        state = splitmix64(state ^ splitmix64(p.wrapping_add(0x9e37_79b9_7f4a_7c15)));
    }
    state
}

/// A generator whose draws can move onto a stream of their own for a while
/// ([`ForkableRng::fork`]) and come back to the main stream where they left
/// it ([`ForkableRng::rejoin`]): an evaluation's own noise, so that
/// evaluating a learner never moves what its training draws next.
#[derive(Debug, Clone)]
pub struct ForkableRng {
    rng: rand_chacha::ChaCha8Rng,
    parked: Option<rand_chacha::ChaCha8Rng>,
}

impl ForkableRng {
    /// The main stream, seeded with `seed`.
    pub fn seed_from_u64(seed: u64) -> Self {
        use rand_chacha::rand_core::SeedableRng as _;
        Self::from_main(rand_chacha::ChaCha8Rng::seed_from_u64(seed))
    }

    /// `rng` as the main stream, no fork open (a restored checkpoint's).
    pub fn from_main(rng: rand_chacha::ChaCha8Rng) -> Self {
        Self { rng, parked: None }
    }

    /// Draws from a stream seeded with `seed` from now on, the main one
    /// parked untouched. Forking again restarts the fork from its seed and
    /// keeps the main stream parked.
    pub fn fork(&mut self, seed: u64) {
        let forked = Self::seed_from_u64(seed).rng;
        let main = std::mem::replace(&mut self.rng, forked);
        if self.parked.is_none() {
            self.parked = Some(main);
        }
    }

    /// Back to the main stream where [`ForkableRng::fork`] parked it
    /// (nothing to do without an open fork).
    pub fn rejoin(&mut self) {
        if let Some(main) = self.parked.take() {
            self.rng = main;
        }
    }

    /// The stream drawn from now: the fork's while one is open.
    pub fn current(&mut self) -> &mut rand_chacha::ChaCha8Rng {
        &mut self.rng
    }

    /// The main stream, parked or not: what a checkpoint holds (a fork is
    /// restarted from its seed, never resumed).
    pub fn main(&self) -> &rand_chacha::ChaCha8Rng {
        self.parked.as_ref().unwrap_or(&self.rng)
    }
}

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::{ForkableRng, derive_seed};
    use rand_chacha::rand_core::Rng as _;

    #[test]
    fn a_fork_leaves_the_main_stream_where_it_was() {
        let mut plain = ForkableRng::seed_from_u64(3);
        let main: Vec<u64> = (0..3).map(|_| plain.current().next_u64()).collect();
        let mut f = ForkableRng::seed_from_u64(3);
        let mut got = vec![f.current().next_u64()];
        f.fork(9);
        let fork_a = f.current().next_u64();
        // The checkpoint's stream is the main one, inside a fork too.
        let mut resumed = ForkableRng::from_main(f.main().clone());
        f.rejoin();
        got.push(f.current().next_u64());
        f.fork(9);
        f.fork(9);
        let fork_b = f.current().next_u64();
        f.rejoin();
        f.rejoin();
        got.push(f.current().next_u64());
        assert_eq!(got, main);
        assert_eq!(fork_a, fork_b, "a fork restarts from its seed");
        assert_ne!(fork_a, main[1]);
        assert_eq!(resumed.current().next_u64(), main[1]);
    }

    #[test]
    fn derived_seeds_are_stable_and_distinct() {
        assert_eq!(derive_seed(7, &[1, 2]), derive_seed(7, &[1, 2]));
        assert_ne!(derive_seed(7, &[1, 2]), derive_seed(7, &[2, 1]));
        assert_ne!(derive_seed(7, &[1]), derive_seed(8, &[1]));
        assert_ne!(derive_seed(7, &[]), derive_seed(7, &[0]));
        let mut seen = std::collections::HashSet::new();
        for env in 0..64 {
            for ep in 0..64 {
                assert!(seen.insert(derive_seed(0, &[env, ep])));
            }
        }
    }
}
