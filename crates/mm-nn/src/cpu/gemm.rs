//! A safe, shape-checked front to the `gemm` crate for row-major buffers.

/// `c = (accumulate ? c : 0) + op(a) op(b)` for row-major `c` `[m, n]`,
/// where `op(a)` is `[m, k]` (`a` stored `[m, k]`, or `[k, m]` when
/// `a_t`) and `op(b)` is `[k, n]` (`b` stored `[k, n]`, or `[n, k]` when
/// `b_t`). `parallel` spreads the product over rayon's threads.
///
/// # Panics
/// When a buffer is shorter than its shape: these are internal shapes, a
/// mismatch is a bug of the caller.
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    c: &mut [f32],
    a: &[f32],
    b: &[f32],
    [m, k, n]: [usize; 3],
    a_t: bool,
    b_t: bool,
    accumulate: bool,
    parallel: bool,
) {
    assert!(
        c.len() >= m * n && a.len() >= m * k && b.len() >= k * n,
        "matmul [{m}, {k}] x [{k}, {n}]: buffers of {}, {}, {}",
        a.len(),
        b.len(),
        c.len()
    );
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c[..m * n].fill(0.0);
        }
        return;
    }
    // (row stride, column stride) of each operand as the product sees it.
    let (a_rs, a_cs) = if a_t { (1, m) } else { (k, 1) };
    let (b_rs, b_cs) = if b_t { (1, k) } else { (n, 1) };
    let parallelism = if parallel && m * n * k >= 1 << 16 {
        gemm::Parallelism::Rayon(rayon::current_num_threads())
    } else {
        gemm::Parallelism::None
    };
    #[allow(
        unsafe_code,
        reason = "gemm takes raw pointers and strides; the checks above bound them"
    )]
    // SAFETY: the assertion above keeps every element the strides reach
    // (row < m, depth < k, column < n) inside its buffer; `c` does not
    // alias `a` or `b` (distinct borrows).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            a_cs as isize,
            a_rs as isize,
            b.as_ptr(),
            b_cs as isize,
            b_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &[f32], b: &[f32], [m, k, n]: [usize; 3], a_t: bool, b_t: bool) -> Vec<f32> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                for p in 0..k {
                    let x = if a_t { a[p * m + i] } else { a[i * k + p] };
                    let y = if b_t { b[j * k + p] } else { b[p * n + j] };
                    c[i * n + j] += x * y;
                }
            }
        }
        c
    }

    #[test]
    fn every_transpose_matches_the_naive_product() {
        let (m, k, n) = (7, 5, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.71).cos()).collect();
        for a_t in [false, true] {
            for b_t in [false, true] {
                let want = naive(&a, &b, [m, k, n], a_t, b_t);
                let mut c = vec![1.0; m * n];
                matmul(&mut c, &a, &b, [m, k, n], a_t, b_t, true, false);
                for (got, want) in c.iter().zip(&want) {
                    assert!((got - (want + 1.0)).abs() < 1e-5);
                }
                matmul(&mut c, &a, &b, [m, k, n], a_t, b_t, false, true);
                for (got, want) in c.iter().zip(&want) {
                    assert!((got - want).abs() < 1e-5);
                }
            }
        }
    }
}
