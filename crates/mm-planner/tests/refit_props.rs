//! Properties of CEM's elite selection and refit on random candidates:
//! `top_k` returns the k best scores (ties to the earlier index) and `refit`
//! the elites' mean and clamped population standard deviation, whatever
//! the elites' order.

use mm_planner::{refit, top_k};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn top_k_returns_the_best_scores_best_first(
        scores in prop::collection::vec(prop_oneof![-5.0f32..5.0, Just(1.0f32)], 1..60),
        k_pick in 0usize..1000,
    ) {
        let k = k_pick % (scores.len() + 1);
        let mut out = Vec::new();
        top_k(&scores, k, &mut out);
        prop_assert_eq!(out.len(), k);
        let mut seen = std::collections::HashSet::new();
        for w in out.windows(2) {
            let (a, b) = (w[0], w[1]);
            prop_assert!(scores[a] > scores[b] || (scores[a] == scores[b] && a < b));
        }
        for &i in &out {
            prop_assert!(seen.insert(i), "index {} twice", i);
        }
        if let Some(&worst) = out.last() {
            for (i, &s) in scores.iter().enumerate() {
                if !seen.contains(&i) {
                    // Every candidate left out is worse, or as good with a
                    // later index.
                    prop_assert!(s < scores[worst] || (s == scores[worst] && i > worst));
                }
            }
        }
    }

    #[test]
    fn refit_is_the_elites_mean_and_clamped_deviation(
        (candidates, width, samples) in (1usize..24, 1usize..10).prop_flat_map(|(c, w)| {
            (Just(c), Just(w), prop::collection::vec(-3.0f32..3.0, c * w))
        }),
        pick in prop::collection::vec(any::<prop::sample::Index>(), 1..8),
        min_std in 0.0f32..0.5,
        span in 0.0f32..2.0,
    ) {
        let max_std = min_std + span;
        let mut elites: Vec<usize> = pick.iter().map(|i| i.index(candidates)).collect();
        elites.sort_unstable();
        elites.dedup();
        let (mut mean, mut std) = (vec![0.0; width], vec![0.0; width]);
        refit(&samples, width, &elites, min_std, max_std, &mut mean, &mut std);
        let n = elites.len() as f64;
        for j in 0..width {
            let column: Vec<f64> = elites.iter().map(|&e| f64::from(samples[e * width + j])).collect();
            let m = column.iter().sum::<f64>() / n;
            let sd = (column.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt();
            let lo = column.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = column.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            prop_assert!((f64::from(mean[j]) - m).abs() < 1e-4, "mean {} != {}", mean[j], m);
            prop_assert!(f64::from(mean[j]) >= lo - 1e-4 && f64::from(mean[j]) <= hi + 1e-4);
            let clamped = sd.clamp(f64::from(min_std), f64::from(max_std));
            prop_assert!((f64::from(std[j]) - clamped).abs() < 1e-4, "std {} != {}", std[j], clamped);
            prop_assert!(std[j] >= min_std && std[j] <= max_std);
        }
        // The elites' order does not matter.
        let mut reversed = elites.clone();
        reversed.reverse();
        let (mut mean2, mut std2) = (vec![0.0; width], vec![0.0; width]);
        refit(&samples, width, &reversed, min_std, max_std, &mut mean2, &mut std2);
        for j in 0..width {
            prop_assert!((mean[j] - mean2[j]).abs() < 1e-5 && (std[j] - std2[j]).abs() < 1e-5);
        }
    }
}
