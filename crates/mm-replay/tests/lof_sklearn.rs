//! LOF against scikit-learn's `LocalOutlierFactor` on random continuous data
//! (fixture made by `tools/lof_fixture.py`).

use mm_replay::lof::local_outlier_factor;
use serde::Deserialize;

#[derive(Deserialize)]
struct Fixture {
    sklearn: String,
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    n: usize,
    k: usize,
    dims: usize,
    points: Vec<f64>,
    lof: Vec<f64>,
}

#[test]
fn lof_matches_scikit_learn() {
    let text = include_str!("fixtures/lof_sklearn.json");
    let fixture: Fixture = serde_json::from_str(text).unwrap_or_else(|e| panic!("fixture: {e}"));
    assert!(!fixture.sklearn.is_empty());
    assert!(fixture.cases.len() >= 5);
    for case in &fixture.cases {
        let (n, k, dims) = (case.n, case.k, case.dims);
        let p = |i: usize| &case.points[i * dims..(i + 1) * dims];
        let distances: Vec<f32> = (0..n * n)
            .map(|ij| {
                let (a, b) = (p(ij / n), p(ij % n));
                a.iter()
                    .zip(b)
                    .map(|(x, y)| (x - y) * (x - y))
                    .sum::<f64>()
                    .sqrt() as f32
            })
            .collect();
        let lof = local_outlier_factor(&distances, n, k).unwrap_or_else(|e| panic!("{e}"));
        let worst = lof
            .iter()
            .zip(&case.lof)
            .map(|(&ours, &theirs)| (f64::from(ours) - theirs).abs() / theirs.abs())
            .fold(0.0, f64::max);
        assert!(worst <= 1e-4, "n {n} k {k}: max relative error {worst}");
        // The data have outliers: LOF spreads above 1.
        assert!(case.lof.iter().any(|&v| v > 1.5), "n {n} k {k}");
    }
}
