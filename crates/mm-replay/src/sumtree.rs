//! A sum tree: priorities at the leaves, every inner node the sum of its two
//! children, so that the total is the root and the leaf whose prefix-sum
//! interval holds a given mass is found in `O(log n)` (proportional
//! sampling, as in prioritized experience replay).

use crate::{Error, Result};

/// Priorities over `capacity` slots with `O(log n)` update and proportional
/// lookup. Sums are kept in `f64` and every inner node is recomputed from its
/// children on update (no accumulated deltas, so no drift).
#[derive(Debug, Clone, PartialEq)]
pub struct SumTree {
    pub(crate) capacity: usize,
    /// Leaves start here (a power of two, at least 1).
    pub(crate) base: usize,
    /// `nodes[1]` is the root; node `i` has children `2i`, `2i + 1`; the
    /// leaves are `nodes[base..base + capacity]`.
    pub(crate) nodes: Vec<f64>,
}

impl SumTree {
    /// A tree of `capacity` slots, all with priority 0.
    pub fn new(capacity: usize) -> Self {
        let base = capacity.next_power_of_two().max(1);
        Self {
            capacity,
            base,
            nodes: vec![0.0; 2 * base],
        }
    }

    /// Number of slots.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Sets slot `index` to `priority` (finite and non-negative, else an
    /// error and the tree is unchanged).
    pub fn set(&mut self, index: usize, priority: f64) -> Result<()> {
        if index >= self.capacity {
            return Err(Error::IndexOutOfRange {
                index,
                capacity: self.capacity,
            });
        }
        if !(priority.is_finite() && priority >= 0.0) {
            return Err(Error::BadPriority {
                index,
                value: priority,
            });
        }
        let mut i = self.base + index;
        self.nodes[i] = priority;
        while i > 1 {
            i /= 2;
            self.nodes[i] = self.nodes[2 * i] + self.nodes[2 * i + 1];
        }
        Ok(())
    }

    /// The priority of slot `index` (0 past the capacity).
    pub fn get(&self, index: usize) -> f64 {
        if index < self.capacity {
            self.nodes[self.base + index]
        } else {
            0.0
        }
    }

    /// The sum of all priorities.
    pub fn total(&self) -> f64 {
        self.nodes[1]
    }

    /// The slot whose prefix-sum interval (from the sum of the slots before
    /// it, up to that sum plus its own priority, exclusive) contains `mass`,
    /// for `mass` in `[0, total)`. Slots with priority 0 are never returned.
    /// An error for a mass outside the range (or any mass on an empty tree).
    pub fn find(&self, mass: f64) -> Result<usize> {
        let total = self.total();
        if !(mass >= 0.0 && mass < total) {
            return Err(Error::MassOutOfRange { mass, total });
        }
        let mut i = 1;
        let mut m = mass;
        while i < self.base {
            let left = self.nodes[2 * i];
            if m < left {
                i *= 2;
            } else {
                m -= left;
                i = 2 * i + 1;
            }
        }
        let leaf = i - self.base;
        // Rounding in the subtractions can overshoot into an empty slot at
        // the end of a run; the mass then belongs to the last non-empty slot
        // before it.
        if leaf < self.capacity && self.nodes[i] > 0.0 {
            return Ok(leaf);
        }
        (0..leaf.min(self.capacity))
            .rev()
            .find(|&j| self.get(j) > 0.0)
            .or_else(|| (leaf..self.capacity).find(|&j| self.get(j) > 0.0))
            .ok_or(Error::MassOutOfRange { mass, total })
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;
    use rand::SeedableRng as _;

    use super::*;

    #[test]
    fn finds_the_interval_holding_the_mass() {
        let mut t = SumTree::new(5);
        for (i, p) in [1.0, 0.0, 2.0, 0.5, 0.0].into_iter().enumerate() {
            t.set(i, p).unwrap_or_else(|e| panic!("{e}"));
        }
        assert_eq!(t.total(), 3.5);
        let at = |m| t.find(m).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(at(0.0), 0);
        assert_eq!(at(0.999), 0);
        assert_eq!(at(1.0), 2); // slot 1 is empty
        assert_eq!(at(2.999), 2);
        assert_eq!(at(3.0), 3);
        assert_eq!(at(3.4999), 3);
        assert!(matches!(t.find(3.5), Err(Error::MassOutOfRange { .. })));
        assert!(matches!(t.find(-0.1), Err(Error::MassOutOfRange { .. })));
        assert!(matches!(
            t.find(f64::NAN),
            Err(Error::MassOutOfRange { .. })
        ));
    }

    #[test]
    fn bad_priorities_never_enter() {
        let mut t = SumTree::new(3);
        t.set(1, 2.0).unwrap_or_else(|e| panic!("{e}"));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -1.0] {
            assert!(matches!(
                t.set(1, bad),
                Err(Error::BadPriority { index: 1, .. })
            ));
        }
        assert!(matches!(
            t.set(3, 1.0),
            Err(Error::IndexOutOfRange {
                index: 3,
                capacity: 3
            })
        ));
        assert_eq!(t.get(1), 2.0);
        assert_eq!(t.total(), 2.0);
    }

    #[test]
    fn an_empty_tree_has_nothing_to_find() {
        assert!(SumTree::new(0).find(0.0).is_err());
        assert!(SumTree::new(4).find(0.0).is_err());
    }

    proptest! {
        #[test]
        fn root_is_the_sum_of_the_leaves(
            capacity in 1usize..200,
            updates in proptest::collection::vec((0usize..200, 0.0f64..10.0), 1..400),
        ) {
            let mut t = SumTree::new(capacity);
            let mut leaves = vec![0.0; capacity];
            for (i, p) in updates {
                let i = i % capacity;
                t.set(i, p).unwrap_or_else(|e| panic!("{e}"));
                leaves[i] = p;
            }
            let sum: f64 = leaves.iter().sum();
            prop_assert!((t.total() - sum).abs() <= 1e-9 * sum.max(1.0));
            for (i, &p) in leaves.iter().enumerate() {
                prop_assert_eq!(t.get(i), p);
            }
            // Every returned slot holds priority.
            if t.total() > 0.0 {
                for k in 0..50 {
                    let m = t.total() * f64::from(k) / 50.0;
                    let slot = t.find(m).unwrap_or_else(|e| panic!("{e}"));
                    prop_assert!(t.get(slot) > 0.0);
                }
            }
        }
    }

    /// Sampling frequencies match the priorities: Pearson's chi-square over
    /// 20 slots (19 degrees of freedom) below its 0.999 quantile, 43.82, at a
    /// fixed seed.
    #[test]
    fn sampling_frequencies_match_priorities() {
        let priorities: Vec<f64> = (0..20).map(|i| 0.5 + f64::from(i % 7) * 1.3).collect();
        let mut t = SumTree::new(priorities.len());
        for (i, &p) in priorities.iter().enumerate() {
            t.set(i, p).unwrap_or_else(|e| panic!("{e}"));
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let draws = 200_000;
        let mut counts = vec![0u32; priorities.len()];
        for _ in 0..draws {
            let m = rng.random_range(0.0..t.total());
            counts[t.find(m).unwrap_or_else(|e| panic!("{e}"))] += 1;
        }
        let total: f64 = priorities.iter().sum();
        let chi2: f64 = priorities
            .iter()
            .zip(&counts)
            .map(|(&p, &c)| {
                let expected = f64::from(draws) * p / total;
                (f64::from(c) - expected).powi(2) / expected
            })
            .sum();
        assert!(chi2 < 43.82, "chi-square {chi2}");
    }
}
