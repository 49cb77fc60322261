//! Linear solves for exact policy evaluation.
//!
//! Every exact evaluation in the paper (the Bellman fixed points of §3, eq. 4, and the auxiliary
//! evaluations of Theorem 5.1) is a solve with the matrix `I - gamma P_pi`. [`PolicySystem`] hides
//! the method: a direct LU on the model's sparsity pattern ([`crate::rl::sparse_lu`]) for small
//! state spaces, and BiCGSTAB on a CSR matrix (falling back to the Neumann fixed-point
//! iteration) for large ones. Both offer the transposed solve that the adjoint hypergradient
//! needs. [`DenseLu`] is the plain dense factorisation the direct path is tested against.

/// Largest state count factored directly; larger systems use the iterative path.
pub const DIRECT_MAX_STATES: usize = 400;

/// Tolerance (max-norm of the residual) of the iterative solver.
pub const ITERATIVE_TOLERANCE: f64 = 1e-13;

/// Dense LU factorisation `P A = L U` of an `n x n` matrix, row-major, with partial pivoting.
#[derive(Debug, Clone)]
pub struct DenseLu {
    n: usize,
    lu: Vec<f64>,
    pivots: Vec<usize>,
}

impl DenseLu {
    /// Factor `a` (row-major, `n * n`).
    pub fn factor(mut a: Vec<f64>, n: usize) -> Self {
        assert_eq!(a.len(), n * n);
        let mut pivots = vec![0usize; n];
        for k in 0..n {
            let p = (k..n)
                .max_by(|&i, &j| a[i * n + k].abs().total_cmp(&a[j * n + k].abs()))
                .unwrap_or(k);
            pivots[k] = p;
            if p != k {
                for j in 0..n {
                    a.swap(k * n + j, p * n + j);
                }
            }
            let pivot = a[k * n + k];
            if pivot == 0.0 {
                continue;
            }
            let (top, bottom) = a.split_at_mut((k + 1) * n);
            let row_k = &top[k * n + k + 1..(k + 1) * n];
            for row_i in bottom.chunks_exact_mut(n) {
                let f = row_i[k] / pivot;
                row_i[k] = f;
                for (x, y) in row_i[k + 1..].iter_mut().zip(row_k) {
                    *x -= f * y;
                }
            }
        }
        DenseLu { n, lu: a, pivots }
    }

    /// Solve `A x = b` in place.
    pub fn solve_in_place(&self, b: &mut [f64]) {
        let (n, lu) = (self.n, &self.lu);
        for k in 0..n {
            b.swap(k, self.pivots[k]);
        }
        for i in 0..n {
            let s: f64 = lu[i * n..i * n + i].iter().zip(&b[..i]).map(|(l, x)| l * x).sum();
            b[i] -= s;
        }
        for i in (0..n).rev() {
            let s: f64 = lu[i * n + i + 1..(i + 1) * n]
                .iter()
                .zip(&b[i + 1..])
                .map(|(u, x)| u * x)
                .sum();
            b[i] = (b[i] - s) / lu[i * n + i];
        }
    }

    /// Solve `A^T x = b` in place.
    pub fn solve_transpose_in_place(&self, b: &mut [f64]) {
        let (n, lu) = (self.n, &self.lu);
        for i in 0..n {
            b[i] /= lu[i * n + i];
            let bi = b[i];
            for (x, u) in b[i + 1..].iter_mut().zip(&lu[i * n + i + 1..(i + 1) * n]) {
                *x -= u * bi;
            }
        }
        for i in (0..n).rev() {
            let bi = b[i];
            for (x, l) in b[..i].iter_mut().zip(&lu[i * n..i * n + i]) {
                *x -= l * bi;
            }
        }
        for k in (0..n).rev() {
            b.swap(k, self.pivots[k]);
        }
    }
}

/// Compressed sparse rows.
#[derive(Debug, Clone, Default)]
pub struct CsrMatrix {
    pub rows: usize,
    pub cols: usize,
    pub row_ptr: Vec<usize>,
    /// Column of each stored value (`u32` halves the index traffic of the matrix-vector product).
    pub col_idx: Vec<u32>,
    pub values: Vec<f64>,
}

impl CsrMatrix {
    /// `y = M x`.
    pub fn mul_vec(&self, x: &[f64], y: &mut [f64]) {
        for (r, out) in y.iter_mut().enumerate().take(self.rows) {
            let mut s = 0.0;
            for k in self.row_ptr[r]..self.row_ptr[r + 1] {
                s += self.values[k] * x[self.col_idx[k] as usize];
            }
            *out = s;
        }
    }

    /// The transpose, as a new CSR matrix.
    pub fn transpose(&self) -> CsrMatrix {
        let mut counts = vec![0usize; self.cols + 1];
        for &c in &self.col_idx {
            counts[c as usize + 1] += 1;
        }
        for i in 0..self.cols {
            counts[i + 1] += counts[i];
        }
        let mut next = counts.clone();
        let mut col_idx = vec![0u32; self.col_idx.len()];
        let mut values = vec![0.0; self.values.len()];
        for r in 0..self.rows {
            for k in self.row_ptr[r]..self.row_ptr[r + 1] {
                let c = self.col_idx[k] as usize;
                let dst = next[c];
                next[c] += 1;
                col_idx[dst] = r as u32;
                values[dst] = self.values[k];
            }
        }
        CsrMatrix {
            rows: self.cols,
            cols: self.rows,
            row_ptr: counts,
            col_idx,
            values,
        }
    }
}

/// `I - gamma M` with `M` sparse and row-substochastic, solved iteratively.
#[derive(Debug, Clone)]
pub struct SparseDiscountedSystem {
    gamma: f64,
    m: CsrMatrix,
    mt: CsrMatrix,
}

impl SparseDiscountedSystem {
    pub fn new(gamma: f64, m: CsrMatrix) -> Self {
        let mt = m.transpose();
        SparseDiscountedSystem { gamma, m, mt }
    }

    pub fn solve(&self, b: &mut [f64]) {
        solve_discounted(self.gamma, &self.m, b, None)
    }

    /// Solve starting from an approximate solution (e.g. the previous policy's values).
    pub fn solve_from(&self, b: &mut [f64], guess: &[f64]) {
        solve_discounted(self.gamma, &self.m, b, Some(guess))
    }

    pub fn solve_transpose(&self, b: &mut [f64]) {
        solve_discounted(self.gamma, &self.mt, b, None)
    }

    pub fn solve_transpose_from(&self, b: &mut [f64], guess: &[f64]) {
        solve_discounted(self.gamma, &self.mt, b, Some(guess))
    }
}

fn apply(gamma: f64, m: &CsrMatrix, x: &[f64], y: &mut [f64]) {
    m.mul_vec(x, y);
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi = xi - gamma * *yi;
    }
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// A fixed pseudo-random shadow vector in `[0.5, 1.5)`: unlike `r_hat = r0`, it cannot be
/// orthogonal to a residual that is zero outside a few states (e.g. `e_s0`).
fn shadow(n: usize) -> Vec<f64> {
    (0..n as u64)
        .map(|i| {
            let z = (i + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            let z = (z ^ (z >> 31)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            0.5 + ((z >> 11) as f64) / ((1u64 << 53) as f64)
        })
        .collect()
}

/// Solve `(I - gamma M) x = b` by BiCGSTAB started from `guess` (or `b`), restarting on
/// breakdown; if it still has not converged, finish with the fixed-point iteration
/// `x <- b + gamma M x`, which converges since `||gamma M|| < 1`.
fn solve_discounted(gamma: f64, m: &CsrMatrix, b: &mut [f64], guess: Option<&[f64]>) {
    let n = b.len();
    let rhs = b.to_vec();
    let tol = ITERATIVE_TOLERANCE * max_abs(&rhs).max(1.0);
    let mut x = guess.map_or_else(|| rhs.clone(), |g| g.to_vec());
    let mut ax = vec![0.0; n];
    let r_hat = shadow(n);
    let (mut v, mut p, mut s, mut t) = (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let mut converged = false;
    let mut budget = 2000usize;
    'restart: for _ in 0..5 {
        apply(gamma, m, &x, &mut ax);
        let mut r: Vec<f64> = rhs.iter().zip(&ax).map(|(b, a)| b - a).collect();
        if max_abs(&r) <= tol {
            converged = true;
            break;
        }
        let (mut rho, mut alpha, mut omega) = (1.0, 1.0, 1.0);
        v.iter_mut().for_each(|x| *x = 0.0);
        p.iter_mut().for_each(|x| *x = 0.0);
        while budget > 0 {
            budget -= 1;
            let rho_new = dot(&r_hat, &r);
            if rho_new.abs() < 1e-300 {
                continue 'restart;
            }
            let beta = (rho_new / rho) * (alpha / omega);
            rho = rho_new;
            for i in 0..n {
                p[i] = r[i] + beta * (p[i] - omega * v[i]);
            }
            apply(gamma, m, &p, &mut v);
            let denom = dot(&r_hat, &v);
            if denom.abs() < 1e-300 {
                continue 'restart;
            }
            alpha = rho / denom;
            for i in 0..n {
                s[i] = r[i] - alpha * v[i];
            }
            if max_abs(&s) <= tol {
                for i in 0..n {
                    x[i] += alpha * p[i];
                }
                converged = true;
                break 'restart;
            }
            apply(gamma, m, &s, &mut t);
            let tt = dot(&t, &t);
            if tt < 1e-300 {
                continue 'restart;
            }
            omega = dot(&t, &s) / tt;
            for i in 0..n {
                x[i] += alpha * p[i] + omega * s[i];
                r[i] = s[i] - omega * t[i];
            }
            if max_abs(&r) <= tol {
                converged = true;
                break 'restart;
            }
            if omega.abs() < 1e-300 {
                continue 'restart;
            }
        }
        break;
    }
    if !converged {
        let mut mx = vec![0.0; n];
        for _ in 0..200_000 {
            m.mul_vec(&x, &mut mx);
            let mut change = 0.0f64;
            for i in 0..n {
                let nx = rhs[i] + gamma * mx[i];
                change = change.max((nx - x[i]).abs());
                x[i] = nx;
            }
            if change <= tol * (1.0 - gamma) {
                break;
            }
        }
    }
    b.copy_from_slice(&x);
}

/// A factored `I - gamma P_pi`, ready for repeated solves with it and its transpose.
#[derive(Debug, Clone)]
pub enum PolicySystem {
    /// Direct: LU on the model's fixed sparsity pattern.
    Direct(crate::rl::sparse_lu::SparseLu),
    Sparse(SparseDiscountedSystem),
}

impl PolicySystem {
    pub fn solve(&self, b: &mut [f64]) {
        match self {
            PolicySystem::Direct(lu) => lu.solve_in_place(b),
            PolicySystem::Sparse(sp) => sp.solve(b),
        }
    }

    /// Solve `A x = b` using `guess` as the starting point of an iterative method (a direct
    /// factorisation ignores it).
    pub fn solve_from(&self, b: &mut [f64], guess: Option<&[f64]>) {
        match (self, guess) {
            (PolicySystem::Sparse(sp), Some(g)) => sp.solve_from(b, g),
            _ => self.solve(b),
        }
    }

    /// Solve `A^T x = b` from `guess` (see [`PolicySystem::solve_from`]).
    pub fn solve_transpose_from(&self, b: &mut [f64], guess: Option<&[f64]>) {
        match (self, guess) {
            (PolicySystem::Sparse(sp), Some(g)) => sp.solve_transpose_from(b, g),
            _ => self.solve_transpose(b),
        }
    }

    pub fn solve_transpose(&self, b: &mut [f64]) {
        match self {
            PolicySystem::Direct(lu) => lu.solve_transpose_in_place(b),
            PolicySystem::Sparse(sp) => sp.solve_transpose(b),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_stochastic(n: usize, seed: u64) -> Vec<f64> {
        let mut state = seed;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64) / ((1u64 << 53) as f64)
        };
        let mut m = vec![0.0; n * n];
        for i in 0..n {
            let mut sum = 0.0;
            for j in 0..n {
                let v = if next() < 0.3 { next() } else { 0.0 };
                m[i * n + j] = v;
                sum += v;
            }
            if sum == 0.0 {
                m[i * n + i] = 1.0;
                sum = 1.0;
            }
            for j in 0..n {
                m[i * n + j] /= sum;
            }
        }
        m
    }

    fn residual(a: &[f64], x: &[f64], b: &[f64], n: usize, transpose: bool) -> f64 {
        let mut worst = 0.0f64;
        for i in 0..n {
            let mut s = 0.0;
            for j in 0..n {
                let aij = if transpose { a[j * n + i] } else { a[i * n + j] };
                s += aij * x[j];
            }
            worst = worst.max((s - b[i]).abs());
        }
        worst
    }

    #[test]
    fn dense_lu_solves_a_system_and_its_transpose() {
        let n = 30;
        let p = random_stochastic(n, 7);
        let a: Vec<f64> = (0..n * n)
            .map(|k| if k / n == k % n { 1.0 } else { 0.0 } - 0.9 * p[k])
            .collect();
        let lu = DenseLu::factor(a.clone(), n);
        let b: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
        let mut x = b.clone();
        lu.solve_in_place(&mut x);
        assert!(residual(&a, &x, &b, n, false) < 1e-12);
        let mut y = b.clone();
        lu.solve_transpose_in_place(&mut y);
        assert!(residual(&a, &y, &b, n, true) < 1e-12);
    }

    #[test]
    fn sparse_solver_agrees_with_dense_lu() {
        let n = 60;
        let p = random_stochastic(n, 11);
        let mut csr = CsrMatrix {
            rows: n,
            cols: n,
            row_ptr: vec![0],
            ..Default::default()
        };
        for i in 0..n {
            for j in 0..n {
                if p[i * n + j] != 0.0 {
                    csr.col_idx.push(j as u32);
                    csr.values.push(p[i * n + j]);
                }
            }
            csr.row_ptr.push(csr.col_idx.len());
        }
        let gamma = 0.95;
        let a: Vec<f64> = (0..n * n)
            .map(|k| if k / n == k % n { 1.0 } else { 0.0 } - gamma * p[k])
            .collect();
        let lu = DenseLu::factor(a, n);
        let sys = SparseDiscountedSystem::new(gamma, csr);
        let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).cos()).collect();
        for transpose in [false, true] {
            let (mut xd, mut xs) = (b.clone(), b.clone());
            if transpose {
                lu.solve_transpose_in_place(&mut xd);
                sys.solve_transpose(&mut xs);
            } else {
                lu.solve_in_place(&mut xd);
                sys.solve(&mut xs);
            }
            let err = xd.iter().zip(&xs).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(err < 1e-10, "transpose={transpose}: {err}");
        }
    }
}
