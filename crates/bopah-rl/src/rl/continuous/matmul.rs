//! Single-threaded f32 matrix products on row-major slices, through the `gemm` crate (the
//! kernel candle's CPU backend uses), without candle's per-op tensor bookkeeping. Each thread
//! counts the floating-point operations of its products (`2 m k n` each), so a benchmark can
//! report the arithmetic rate of a whole training step ([`flops`]).
//!
//! gemm picks its kernel at run time from the CPU: FMA (AVX2) on x86-64, and with the
//! `avx512` feature its AVX-512 kernels where the CPU has AVX-512F ([`kernel`] names the one
//! that runs). The kernels sum a product's terms in different orders, so their results agree
//! to float rounding, not bit for bit: a build's kernel is part of what makes a seed's
//! numbers, and the run records name it.

use std::cell::Cell;

thread_local! {
    static FLOPS: Cell<u64> = const { Cell::new(0) };
}

/// Floating-point operations of this thread's matrix products so far.
pub fn flops() -> u64 {
    FLOPS.with(Cell::get)
}

/// The kernel this build's products run on, on this CPU: `fma+avx512f` (the `avx512`
/// feature on a CPU with AVX-512F), `fma` (AVX2 and FMA), `neon`, or `generic` (gemm's
/// scalar code). The same rule as gemm's own dispatch.
pub fn kernel() -> &'static str {
    #[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
    {
        if cfg!(feature = "avx512") && std::arch::is_x86_feature_detected!("avx512f") {
            return "fma+avx512f";
        }
        if std::arch::is_x86_feature_detected!("fma") {
            return "fma";
        }
    }
    #[cfg(target_arch = "aarch64")]
    {
        if std::arch::is_aarch64_feature_detected!("neon") {
            return "neon";
        }
    }
    "generic"
}

/// `c (m x n) = [c +] op(a) op(b)` where `op(a)` is `m x k` (`a` stored `m x k`, or `k x m` if
/// `a_transposed`) and `op(b)` is `k x n` (`b` stored `k x n`, or `n x k` if `b_transposed`).
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    c: &mut [f32],
    a: &[f32],
    a_transposed: bool,
    b: &[f32],
    b_transposed: bool,
    m: usize,
    k: usize,
    n: usize,
    accumulate: bool,
) {
    assert!(
        c.len() >= m * n && a.len() >= m * k && b.len() >= k * n,
        "matmul shapes"
    );
    FLOPS.with(|f| f.set(f.get() + 2 * (m * k * n) as u64));
    let (a_rs, a_cs) = if a_transposed { (1, m as isize) } else { (k as isize, 1) };
    let (b_rs, b_cs) = if b_transposed { (1, k as isize) } else { (n as isize, 1) };
    // SAFETY: the slices hold at least the elements the strides address (checked above), and
    // `c` does not alias `a` or `b` (distinct borrows).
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
            a_cs,
            a_rs,
            b.as_ptr(),
            b_cs,
            b_rs,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `x` (`rows x cols`, row-major) stored transposed (`cols x rows`).
    fn transposed(x: &[f32], rows: usize, cols: usize) -> Vec<f32> {
        (0..cols * rows).map(|i| x[(i % rows) * cols + i / rows]).collect()
    }

    #[test]
    fn products_match_the_triple_loop_in_every_layout() {
        let (m, k, n) = (3, 4, 5);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.91).cos()).collect();
        let (at, bt) = (transposed(&a, m, k), transposed(&b, k, n));
        let mut want = vec![0.0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                want[i * n + j] = (0..k).map(|l| a[i * k + l] * b[l * n + j]).sum();
            }
        }
        for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
            let mut c = vec![1.0f32; m * n];
            let (aa, bb) = (if ta { &at } else { &a }, if tb { &bt } else { &b });
            matmul(&mut c, aa, ta, bb, tb, m, k, n, true);
            for (x, y) in c.iter().zip(&want) {
                assert!((x - 1.0 - y).abs() < 1e-5, "{ta} {tb}: {x} vs {}", y + 1.0);
            }
        }
    }

    /// Every product shape of a training step (batch 64 and one row; the 458-wide KL critic,
    /// the 100-wide critics and actor, the 750-wide VAE; inputs of 4 and 21), in all four
    /// layouts, without and with accumulation, is within the a-priori bound of float rounding
    /// of the exact product, whichever kernel runs: `|c - exact| <= (k + 1) u (|c0| + sum |a||b|)`
    /// with `u = 2^-24` and the exact product summed in f64. A kernel that dropped, repeated
    /// or misplaced a term would be off by about one term, far above the bound.
    #[test]
    fn every_step_shape_is_within_the_rounding_bound_of_the_exact_product() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let shapes = [
            (64, 4, 458),
            (64, 458, 458),
            (64, 458, 21),
            (458, 64, 458),
            (458, 64, 21),
            (64, 21, 458),
            (1, 458, 458),
            (64, 100, 100),
            (100, 64, 100),
            (64, 750, 750),
            (750, 64, 750),
            (64, 100, 1),
            (7, 13, 5),
        ];
        let u = f64::powi(2.0, -24);
        for (m, k, n) in shapes {
            let a: Vec<f32> = (0..m * k).map(|_| rng.gen_range(-1.0f32..1.0)).collect();
            let b: Vec<f32> = (0..k * n).map(|_| rng.gen_range(-1.0f32..1.0)).collect();
            let c0: Vec<f32> = (0..m * n).map(|_| rng.gen_range(-1.0f32..1.0)).collect();
            let (at, bt) = (transposed(&a, m, k), transposed(&b, k, n));
            for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
                for accumulate in [false, true] {
                    let mut c = c0.clone();
                    let (aa, bb) = (if ta { &at } else { &a }, if tb { &bt } else { &b });
                    matmul(&mut c, aa, ta, bb, tb, m, k, n, accumulate);
                    for i in 0..m {
                        for j in 0..n {
                            let start = if accumulate { c0[i * n + j] as f64 } else { 0.0 };
                            let (mut exact, mut size) = (start, start.abs());
                            for l in 0..k {
                                let t = a[i * k + l] as f64 * b[l * n + j] as f64;
                                exact += t;
                                size += t.abs();
                            }
                            let bound = (k + 1) as f64 * u * size;
                            let got = c[i * n + j] as f64;
                            assert!(
                                (got - exact).abs() <= bound,
                                "{m}x{k}x{n} {ta} {tb} {accumulate} on {}: c[{i},{j}] = {got}, exact {exact}, bound {bound}",
                                kernel()
                            );
                        }
                    }
                }
            }
        }
    }
}
