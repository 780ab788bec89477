//! Local outlier factor (Breunig et al. 2000) exactly as scikit-learn's
//! `LocalOutlierFactor` computes it, so that `local_outlier_factor` equals
//! `-negative_outlier_factor_` of `LocalOutlierFactor(n_neighbors=k,
//! metric="precomputed").fit(D)`:
//!
//! - `N_k(p)`: the `k` nearest points of `p`, `p` itself excluded;
//! - `k-distance(o)`: the distance from `o` to its `k`-th nearest neighbour;
//! - `reach-dist(p, o) = max(k-distance(o), d(p, o))`;
//! - `lrd(p) = 1 / (mean over o in N_k(p) of reach-dist(p, o) + 1e-10)`;
//! - `LOF(p) = mean over o in N_k(p) of lrd(o) / lrd(p)`.
//!
//! Values near 1 are inliers; larger values are outliers. Ties among equal
//! distances are broken by index (scikit-learn's brute-force search breaks
//! them by its sort, which can pick differently for exactly equal distances).

use crate::{Error, Result};

/// LOF of each of `n` points from their `n x n` row-major distance matrix
/// (`distances[i * n + j]` = d(i, j); the diagonal is ignored, the matrix
/// need not be symmetric: row `i` gives `i`'s neighbours, as in
/// scikit-learn). Errors: a matrix of the wrong size, a distance that is
/// NaN, infinite or negative, or `k` outside `1..n`.
pub fn local_outlier_factor(distances: &[f32], n: usize, k: usize) -> Result<Vec<f32>> {
    if distances.len() != n * n {
        return Err(Error::Shape {
            what: "distance matrix",
            expected: n * n,
            got: distances.len(),
        });
    }
    if k == 0 || k >= n {
        return Err(Error::BadNeighbours { k, n });
    }
    if let Some((i, &value)) = distances
        .iter()
        .enumerate()
        .find(|(i, d)| i / n != i % n && !(d.is_finite() && **d >= 0.0))
    {
        return Err(Error::BadDistance {
            row: i / n,
            col: i % n,
            value,
        });
    }
    Ok(lof_from_rows(n, k, 0.0, 0, |i, row| {
        row.copy_from_slice(&distances[i * n..(i + 1) * n]);
    }))
}

/// The neighbourhoods of `n` points whose distance rows come from `fill`
/// (`fill(i, row)` writes d(i, j) for every j; row[i] is ignored), and their
/// LOF with every reachability distance at least `min_reach` and the points
/// within `exclusion` indices of a point never its neighbours. Keeps one row
/// and the `n x k` neighbourhoods in memory, never the whole matrix.
pub(crate) fn lof_from_rows(
    n: usize,
    k: usize,
    min_reach: f32,
    exclusion: usize,
    mut fill: impl FnMut(usize, &mut [f32]),
) -> Vec<f32> {
    debug_assert!(k >= 1 && k + 2 * exclusion < n);
    let mut row = vec![0.0f32; n];
    let mut scratch: Vec<(f32, u32)> = Vec::with_capacity(k + 1);
    // Neighbour indices and distances, k per point, nearest first.
    let mut nbr = vec![0u32; n * k];
    let mut nbr_d = vec![0.0f32; n * k];
    for i in 0..n {
        fill(i, &mut row);
        // The k nearest by insertion into a sorted list. Likely neighbours
        // go first, so that the list fills with small distances at once:
        // the points just outside `i`'s exclusion zone, and the previous
        // point's neighbours and their successors (consecutive observations
        // of an episode have similar neighbourhoods). Then the rest of the
        // row in chunks, most of which one vector comparison with the
        // list's last distance rejects. Excluded and visited points are
        // marked NaN (which every comparison rejects). The result does not
        // depend on the order: ties go to the lower index.
        let (zlo, zhi) = (i.saturating_sub(exclusion), (i + exclusion + 1).min(n));
        row[zlo..zhi].fill(f32::NAN);
        scratch.clear();
        let (lo, hi) = (zlo.saturating_sub(k), (zhi + k).min(n));
        for (j, d) in row.iter_mut().enumerate().take(hi).skip(lo) {
            insert_nearest(&mut scratch, k, *d, j);
            *d = f32::NAN;
        }
        if i > 0 {
            for s in 0..k {
                let j = nbr[(i - 1) * k + s] as usize;
                for j in [j, j + 1] {
                    if j < n {
                        insert_nearest(&mut scratch, k, row[j], j);
                        row[j] = f32::NAN;
                    }
                }
            }
        }
        for (c, chunk) in row.chunks(CHUNK).enumerate() {
            let bound = worst(&scratch, k);
            if !chunk.iter().fold(false, |any, &d| any | (d <= bound)) {
                continue;
            }
            for (o, &d) in chunk.iter().enumerate() {
                insert_nearest(&mut scratch, k, d, c * CHUNK + o);
            }
        }
        for (slot, &(d, j)) in scratch.iter().enumerate() {
            nbr[i * k + slot] = j;
            nbr_d[i * k + slot] = d;
        }
    }
    // k-distance of each point: its k-th neighbour's distance.
    let k_distance: Vec<f32> = (0..n).map(|i| nbr_d[i * k + k - 1]).collect();
    let lrd: Vec<f64> = (0..n)
        .map(|i| {
            let sum: f64 = (0..k)
                .map(|s| {
                    let o = nbr[i * k + s] as usize;
                    f64::from(nbr_d[i * k + s].max(k_distance[o]).max(min_reach))
                })
                .sum();
            1.0 / (sum / k as f64 + 1e-10)
        })
        .collect();
    (0..n)
        .map(|i| {
            let sum: f64 = (0..k).map(|s| lrd[nbr[i * k + s] as usize]).sum();
            (sum / k as f64 / lrd[i]) as f32
        })
        .collect()
}

/// Distances of a row tested together by the neighbour search.
const CHUNK: usize = 16;

/// The distance a candidate must not exceed to enter the `k` nearest.
fn worst(nearest: &[(f32, u32)], k: usize) -> f32 {
    if nearest.len() == k {
        nearest[k - 1].0
    } else {
        f32::INFINITY
    }
}

/// Inserts point `j` at distance `d` into the sorted `k` nearest if it
/// belongs there (a NaN never does); ties go to the lower index.
#[inline(always)]
fn insert_nearest(nearest: &mut Vec<(f32, u32)>, k: usize, d: f32, j: usize) {
    // `d > worst` written so that a NaN is rejected too.
    if d.is_nan() || d > worst(nearest, k) {
        return;
    }
    let by_distance = |a: &(f32, u32), b: &(f32, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    let item = (d, j as u32);
    if nearest.len() == k {
        if by_distance(&item, &nearest[k - 1]) != std::cmp::Ordering::Less {
            return;
        }
        nearest.pop();
    }
    let at = nearest.partition_point(|x| by_distance(x, &item) == std::cmp::Ordering::Less);
    nearest.insert(at, item);
}

/// Episodes longer than this are scored blockwise (see
/// [`local_outlier_factor_obs`]).
pub const MAX_EXACT: usize = 4096;

/// Bit-packs a binary occupancy map (`> 0.5` is occupied) into 64-bit words,
/// cell `c` at bit `c % 64` of word `c / 64`; `words` is `cells.div_ceil(64)`.
pub fn pack_map(map: &[f32], out: &mut [u64]) {
    for (word, cells) in out.iter_mut().zip(map.chunks(64)) {
        // Branch-free, 64 cells at a time (the compiler vectorises it).
        let mut w = 0u64;
        for (i, &v) in cells.iter().enumerate() {
            w |= u64::from(v > 0.5) << i;
        }
        *word = w;
    }
    let used = map.len().div_ceil(64).min(out.len());
    out[used..].fill(0);
}

/// Whether every value of a map is exactly 0.0 or 1.0 (branch-free, so a
/// whole map costs about as much as a copy).
pub(crate) fn is_binary(map: &[f32]) -> bool {
    map.chunks(64).all(|cells| {
        cells
            .iter()
            .fold(true, |ok, &v| ok & ((v == 0.0) | (v == 1.0)))
    })
}

/// Observations of one episode for [`local_outlier_factor_obs`]: `n`
/// bit-packed maps of `words` words each, and `n` state vectors of `dim`
/// values each, both row-major.
#[derive(Debug, Clone, Copy)]
pub struct Observations<'a> {
    /// The maps, `n * words` words (see [`pack_map`]).
    pub maps: &'a [u64],
    /// Words per map.
    pub words: usize,
    /// The state vectors, `n * dim` values.
    pub states: &'a [f32],
    /// Values per state vector.
    pub dim: usize,
}

/// How [`local_outlier_factor_obs`] scores an episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LofSettings {
    /// `lambda` of equation 3: weight of the state term (`1 - cos`, in
    /// `[0, 2]`) against the map term (differing cells).
    pub lambda: f32,
    /// Neighbours `k`.
    pub neighbours: usize,
    /// Floor of every reachability distance (0: scikit-learn's LOF).
    pub min_reach: f32,
    /// Observations within this many steps of `o_i` are never its
    /// neighbours (0: every other observation may be).
    pub exclusion: usize,
}

impl LofSettings {
    /// scikit-learn's `LocalOutlierFactor(n_neighbors=k)` on equation 3:
    /// no floor, no exclusion zone.
    pub fn scikit_learn(lambda: f32, k: usize) -> Self {
        Self {
            lambda,
            neighbours: k,
            min_reach: 0.0,
            exclusion: 0,
        }
    }
}

/// LOF of each observation of an episode under the paper's distance
/// (equation 3): `d(o_i, o_j) = |m_j - m_i|_1 + lambda (1 - cos(v_i, v_j))`,
/// the L1 distance of binary maps being the popcount of their XOR. A state
/// vector of zero norm has cosine 0 with everything.
///
/// With [`LofSettings::scikit_learn`] the result is scikit-learn's LOF. Two
/// settings go beyond it, for episodes (see `docs/PAPER-READINGS.md`):
///
/// `min_reach` floors every reachability distance. an episode repeats observations exactly (the robot
/// waits, the map does not change), duplicates have an lrd of `1e10`
/// (`1 / 1e-10`; equation 5 of the paper divides by zero), and every point
/// next to a duplicate cluster then gets a LOF near `1e10`, which swamps
/// equation 6. A floor of one map cell (`1.0`, the resolution of the map
/// term) bounds the lrd by 1 and keeps the LOF a ratio of densities.
///
/// `exclusion` keeps the observations within that many steps of `o_i` out
/// of its neighbourhood ("trivial matches" in time-series anomaly
/// detection): consecutive observations are close because they are
/// consecutive, so without a zone the LOF mostly measures how slowly the
/// robot moves (a slow phase is a dense cluster of itself), not how unusual
/// the observation is within the episode. The zone shrinks on short
/// episodes to leave `k` candidates: `min(exclusion, (n - 1 - k) / 2)`.
///
/// Up to [`MAX_EXACT`] observations the LOF is exact: distances a row at a
/// time, the neighbourhoods as in [`local_outlier_factor`]. A longer episode is cut into consecutive blocks
/// of at most `MAX_EXACT` observations (equal sizes, at least `k + 1` each)
/// and each observation gets the LOF within its block: neighbourhoods then
/// come from the observation's own stretch of the episode, which is where an
/// episode's neighbours mostly are (consecutive observations are close).
pub fn local_outlier_factor_obs(
    obs: &Observations<'_>,
    settings: &LofSettings,
) -> Result<Vec<f32>> {
    let LofSettings {
        lambda,
        neighbours: k,
        min_reach,
        exclusion,
    } = *settings;
    let n = obs.maps.len().checked_div(obs.words).unwrap_or(0);
    if obs.maps.len() != n * obs.words || n == 0 {
        return Err(Error::Shape {
            what: "maps",
            expected: n.max(1) * obs.words,
            got: obs.maps.len(),
        });
    }
    if obs.states.len() != n * obs.dim {
        return Err(Error::Shape {
            what: "state vectors",
            expected: n * obs.dim,
            got: obs.states.len(),
        });
    }
    if k == 0 || k >= n {
        return Err(Error::BadNeighbours { k, n });
    }
    if !lambda.is_finite() || lambda < 0.0 {
        return Err(Error::BadLambda(lambda));
    }
    if !min_reach.is_finite() || min_reach < 0.0 {
        return Err(Error::BadDistance {
            row: 0,
            col: 0,
            value: min_reach,
        });
    }
    if let Some(bad) = obs.states.iter().position(|v| !v.is_finite()) {
        return Err(Error::BadState {
            observation: bad / obs.dim.max(1),
            index: bad % obs.dim.max(1),
            value: obs.states[bad],
        });
    }
    let blocks = n.div_ceil(MAX_EXACT);
    let mut out = Vec::with_capacity(n);
    for b in 0..blocks {
        let (start, end) = (b * n / blocks, (b + 1) * n / blocks);
        let size = end - start;
        let k = k.min(size - 1);
        let settings = LofSettings {
            neighbours: k,
            exclusion: exclusion.min((size - 1 - k) / 2),
            ..*settings
        };
        out.extend(exact_block(obs, start, end, &settings));
    }
    Ok(out)
}

/// Exact LOF of observations `start..end` among themselves. The distances
/// are computed a row at a time, each row straight into the neighbour
/// search, so memory stays at a few rows whatever the block size.
fn exact_block(
    obs: &Observations<'_>,
    start: usize,
    end: usize,
    settings: &LofSettings,
) -> Vec<f32> {
    let LofSettings {
        lambda,
        neighbours: k,
        min_reach,
        exclusion,
    } = *settings;
    let n = end - start;
    let (words, dim) = (obs.words, obs.dim);
    // Transposed copies (`[word or value][observation]`, the observations
    // padded to a multiple of `LANES`), so that one row of distances is
    // computed `LANES` columns at a time with no horizontal sums. The state
    // vectors are made unit length first (a zero vector stays zero).
    let cols = n.div_ceil(LANES) * LANES;
    let mut maps_t = vec![0u64; words * cols];
    let mut unit_t = vec![0.0f32; dim * cols];
    let mut unit = vec![0.0f32; n * dim];
    for i in 0..n {
        let m = &obs.maps[(start + i) * words..(start + i + 1) * words];
        for (w, &x) in m.iter().enumerate() {
            maps_t[w * cols + i] = x;
        }
        let v = &obs.states[(start + i) * dim..(start + i + 1) * dim];
        let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        if norm > 0.0 {
            for (l, x) in v.iter().enumerate() {
                unit[i * dim + l] = x / norm;
                unit_t[l * cols + i] = x / norm;
            }
        }
    }
    let t = Transposed {
        maps_t: &maps_t,
        unit_t: &unit_t,
        cols,
        words,
        dim,
        lambda,
    };
    lof_from_rows(n, k, min_reach, exclusion, |i, row| {
        let mi = &obs.maps[(start + i) * words..(start + i + 1) * words];
        distance_row(&t, mi, &unit[i * dim..(i + 1) * dim], row);
    })
}

/// Columns of a distance row computed together (one 512-bit register of
/// 64-bit popcounts, two of 32-bit products).
const LANES: usize = 64;

/// The observations of a block, transposed (see [`exact_block`]).
struct Transposed<'a> {
    maps_t: &'a [u64],
    unit_t: &'a [f32],
    cols: usize,
    words: usize,
    dim: usize,
    lambda: f32,
}

/// Writes equation 3 between one observation (`mi`, unit state `ui`) and
/// every observation of the block into `row`. The popcounts dominate; on
/// x86-64 the loop is compiled twice more, for AVX-512 with vector
/// popcounts and for AVX2, and the best copy the CPU supports runs. All
/// copies give the same values (the same operations in the same order).
fn distance_row(t: &Transposed<'_>, mi: &[u64], ui: &[f32], row: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        #[target_feature(enable = "popcnt,avx2,avx512f,avx512vpopcntdq")]
        fn avx512(t: &Transposed<'_>, mi: &[u64], ui: &[f32], row: &mut [f32]) {
            row_loop(t, mi, ui, row);
        }
        #[target_feature(enable = "popcnt,avx2")]
        fn avx2(t: &Transposed<'_>, mi: &[u64], ui: &[f32], row: &mut [f32]) {
            row_loop(t, mi, ui, row);
        }
        if has!("avx512f") && has!("avx512vpopcntdq") && has!("avx2") && has!("popcnt") {
            #[expect(
                unsafe_code,
                reason = "the CPU features the function needs were detected just above"
            )]
            // SAFETY: the features are available on this CPU (checked above).
            unsafe {
                avx512(t, mi, ui, row);
            }
            return;
        }
        if has!("avx2") && has!("popcnt") {
            #[expect(
                unsafe_code,
                reason = "the CPU features the function needs were detected just above"
            )]
            // SAFETY: the features are available on this CPU (checked above).
            unsafe {
                avx2(t, mi, ui, row);
            }
            return;
        }
    }
    row_loop(t, mi, ui, row);
}

#[inline(always)]
fn row_loop(t: &Transposed<'_>, mi: &[u64], ui: &[f32], row: &mut [f32]) {
    let n = row.len();
    for j0 in (0..n).step_by(LANES) {
        let mut hamming = [0u64; LANES];
        for (w, &a) in mi.iter().enumerate().take(t.words) {
            let col = &t.maps_t[w * t.cols + j0..w * t.cols + j0 + LANES];
            for l in 0..LANES {
                hamming[l] += u64::from((a ^ col[l]).count_ones());
            }
        }
        let mut cos = [0.0f32; LANES];
        for (v, &a) in ui.iter().enumerate().take(t.dim) {
            let col = &t.unit_t[v * t.cols + j0..v * t.cols + j0 + LANES];
            for l in 0..LANES {
                cos[l] += a * col[l];
            }
        }
        for l in 0..LANES.min(n - j0) {
            // Rounding can make 1 - cos slightly negative for equal vectors.
            row[j0 + l] = (hamming[l] as f32 + t.lambda * (1.0 - cos[l])).max(0.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Equation 3 by its definition, for checking the fast path.
    fn paper_distance(mi: &[f32], mj: &[f32], vi: &[f32], vj: &[f32], lambda: f32) -> f32 {
        let l1: f32 = mi.iter().zip(mj).map(|(a, b)| (a - b).abs()).sum();
        let dot: f32 = vi.iter().zip(vj).map(|(a, b)| a * b).sum();
        let (ni, nj) = (
            vi.iter().map(|x| x * x).sum::<f32>().sqrt(),
            vj.iter().map(|x| x * x).sum::<f32>().sqrt(),
        );
        let cos = if ni > 0.0 && nj > 0.0 {
            dot / (ni * nj)
        } else {
            0.0
        };
        l1 + lambda * (1.0 - cos)
    }

    #[test]
    fn observation_lof_equals_lof_of_the_paper_distance() {
        let (n, cells, dim, lambda, k) = (60usize, 100usize, 5usize, 3.0f32, 6usize);
        let words = cells.div_ceil(64);
        let mut maps_f = vec![0.0f32; n * cells];
        let mut states = vec![0.0f32; n * dim];
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 33) as f32 / (1u64 << 31) as f32
        };
        for i in 0..n {
            // Maps drift slowly along the episode; a few are very different.
            for c in 0..cells {
                let base = ((c + i / 6) % 10) < 3;
                maps_f[i * cells + c] =
                    f32::from(u8::from(if i % 17 == 0 { next() < 0.5 } else { base }));
            }
            for s in 0..dim {
                states[i * dim + s] = next() - 0.5;
            }
        }
        let mut maps = vec![0u64; n * words];
        for i in 0..n {
            pack_map(
                &maps_f[i * cells..(i + 1) * cells],
                &mut maps[i * words..(i + 1) * words],
            );
        }
        let obs = Observations {
            maps: &maps,
            words,
            states: &states,
            dim,
        };
        let fast = local_outlier_factor_obs(&obs, &LofSettings::scikit_learn(lambda, k))
            .unwrap_or_else(|e| panic!("{e}"));
        let d: Vec<f32> = (0..n * n)
            .map(|ij| {
                let (i, j) = (ij / n, ij % n);
                paper_distance(
                    &maps_f[i * cells..(i + 1) * cells],
                    &maps_f[j * cells..(j + 1) * cells],
                    &states[i * dim..(i + 1) * dim],
                    &states[j * dim..(j + 1) * dim],
                    lambda,
                )
            })
            .collect();
        let reference = local_outlier_factor(&d, n, k).unwrap_or_else(|e| panic!("{e}"));
        for (a, b) in fast.iter().zip(&reference) {
            assert!((a - b).abs() <= 1e-4 * b.abs(), "{a} vs {b}");
        }
        assert!(reference.iter().any(|&v| v > 1.5));
        // The floor and the exclusion zone, against the definition.
        for (min_reach, exclusion) in [(0.0, 0), (0.0, 3), (20.0, 0), (20.0, 7)] {
            let settings = LofSettings {
                min_reach,
                exclusion,
                ..LofSettings::scikit_learn(lambda, k)
            };
            let fast = local_outlier_factor_obs(&obs, &settings).unwrap_or_else(|e| panic!("{e}"));
            let naive = naive_lof(&d, n, &settings);
            for (a, b) in fast.iter().zip(&naive) {
                assert!((a - b).abs() <= 1e-4 * b.abs(), "{settings:?}: {a} vs {b}");
            }
        }
    }

    /// LOF straight from its definition, with the floor and the zone.
    fn naive_lof(d: &[f32], n: usize, s: &LofSettings) -> Vec<f32> {
        let k = s.neighbours;
        let nbrs: Vec<Vec<usize>> = (0..n)
            .map(|i| {
                let mut js: Vec<usize> = (0..n).filter(|j| j.abs_diff(i) > s.exclusion).collect();
                js.sort_by(|&a, &b| d[i * n + a].total_cmp(&d[i * n + b]).then(a.cmp(&b)));
                js.truncate(k);
                js
            })
            .collect();
        let kdist: Vec<f32> = (0..n).map(|i| d[i * n + nbrs[i][k - 1]]).collect();
        let lrd: Vec<f64> = (0..n)
            .map(|i| {
                let sum: f64 = nbrs[i]
                    .iter()
                    .map(|&o| f64::from(d[i * n + o].max(kdist[o]).max(s.min_reach)))
                    .sum();
                1.0 / (sum / k as f64 + 1e-10)
            })
            .collect();
        (0..n)
            .map(|i| (nbrs[i].iter().map(|&o| lrd[o]).sum::<f64>() / k as f64 / lrd[i]) as f32)
            .collect()
    }

    #[test]
    fn long_episodes_are_scored_in_blocks() {
        let n = MAX_EXACT + 10;
        let maps: Vec<u64> = (0..n as u64).map(|i| i % 97).collect();
        let states: Vec<f32> = (0..n).map(|i| (i % 13) as f32 + 1.0).collect();
        let obs = Observations {
            maps: &maps,
            words: 1,
            states: &states,
            dim: 1,
        };
        let lof = local_outlier_factor_obs(&obs, &LofSettings::scikit_learn(1.0, 5))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(lof.len(), n);
        assert!(lof.iter().all(|v| v.is_finite() && *v > 0.0));
    }

    #[test]
    fn observation_inputs_are_checked() {
        let maps = [0u64; 4];
        let states = [0.0f32; 8];
        let ok = Observations {
            maps: &maps,
            words: 1,
            states: &states,
            dim: 2,
        };
        assert!(local_outlier_factor_obs(&ok, &LofSettings::scikit_learn(1.0, 2)).is_ok());
        assert!(matches!(
            local_outlier_factor_obs(&ok, &LofSettings::scikit_learn(1.0, 4)),
            Err(Error::BadNeighbours { k: 4, n: 4 })
        ));
        let short = Observations {
            states: &states[..7],
            ..ok
        };
        assert!(matches!(
            local_outlier_factor_obs(&short, &LofSettings::scikit_learn(1.0, 2)),
            Err(Error::Shape { .. })
        ));
        let nan = [0.0, f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let bad = Observations { states: &nan, ..ok };
        assert!(matches!(
            local_outlier_factor_obs(&bad, &LofSettings::scikit_learn(1.0, 2)),
            Err(Error::BadState {
                observation: 0,
                index: 1,
                ..
            })
        ));
        assert!(matches!(
            local_outlier_factor_obs(&ok, &LofSettings::scikit_learn(-1.0, 2)),
            Err(Error::BadLambda(_))
        ));
    }

    #[test]
    fn an_isolated_point_is_an_outlier() {
        // Four points on a unit square and one far away, on a line metric.
        let xs = [0.0f32, 1.0, 0.0, 1.0, 10.0];
        let ys = [0.0f32, 0.0, 1.0, 1.0, 10.0];
        let n = xs.len();
        let d: Vec<f32> = (0..n * n)
            .map(|ij| {
                let (i, j) = (ij / n, ij % n);
                ((xs[i] - xs[j]).powi(2) + (ys[i] - ys[j]).powi(2)).sqrt()
            })
            .collect();
        let lof = local_outlier_factor(&d, n, 2).unwrap_or_else(|e| panic!("{e}"));
        for v in &lof[..4] {
            assert!((v - 1.0).abs() < 1e-6, "{lof:?}");
        }
        assert!(lof[4] > 5.0, "{lof:?}");
    }

    #[test]
    fn bad_inputs_are_errors() {
        let d = vec![0.0f32; 9];
        assert_eq!(
            local_outlier_factor(&d, 3, 3),
            Err(Error::BadNeighbours { k: 3, n: 3 })
        );
        assert_eq!(
            local_outlier_factor(&d, 3, 0),
            Err(Error::BadNeighbours { k: 0, n: 3 })
        );
        assert!(matches!(
            local_outlier_factor(&d[..8], 3, 1),
            Err(Error::Shape { .. })
        ));
        let mut bad = d.clone();
        bad[5] = f32::NAN;
        assert!(matches!(
            local_outlier_factor(&bad, 3, 1),
            Err(Error::BadDistance { row: 1, col: 2, .. })
        ));
        // The diagonal is ignored.
        let mut diag = d;
        diag[4] = f32::NAN;
        assert!(local_outlier_factor(&diag, 3, 1).is_ok());
    }
}
