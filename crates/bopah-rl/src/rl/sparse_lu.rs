//! LU factorisation of `I - gamma P_pi` that exploits the sparsity of logged-data models.
//!
//! The non-zero pattern of `P_pi` is the union of the successor rows of the actions with
//! `pi(a|s) > 0`; for the soft policies of KL-regularised policy iteration that is the union over
//! all actions, fixed per model. So the ordering (greedy minimum degree on `A + A^T`) and the fill
//! pattern are computed once per model ([`SymbolicLu`]), and every factorisation afterwards only
//! touches the structurally non-zero entries ([`SparseLu`]). No pivoting is needed: with
//! `gamma < 1` and a substochastic `P`, `I - gamma P_pi` is strictly diagonally dominant by rows,
//! and Gaussian elimination keeps that property.

use std::sync::Arc;

/// Ordering and fill pattern for one sparsity pattern.
#[derive(Debug, Clone)]
pub struct SymbolicLu {
    n: usize,
    /// `perm[new] = old` and `inv[old] = new`.
    perm: Vec<usize>,
    inv: Vec<usize>,
    /// For each pivot `k` (new numbering): rows `i > k` with `L(i, k) != 0`.
    l_rows: Vec<Vec<usize>>,
    /// For each pivot `k`: columns `j > k` with `U(k, j) != 0`.
    u_cols: Vec<Vec<usize>>,
}

impl SymbolicLu {
    /// Analyse a pattern given as `pattern[i]` = column indices of row `i` (old numbering).
    pub fn analyse(n: usize, pattern: &[Vec<usize>]) -> Self {
        // Greedy minimum degree on the symmetrised graph.
        let mut adj = vec![vec![false; n]; n];
        for (i, row) in pattern.iter().enumerate() {
            for &j in row {
                if i != j {
                    adj[i][j] = true;
                    adj[j][i] = true;
                }
            }
        }
        let mut alive = vec![true; n];
        let mut perm = Vec::with_capacity(n);
        let mut degree: Vec<usize> = adj.iter().map(|r| r.iter().filter(|&&b| b).count()).collect();
        for _ in 0..n {
            let v = (0..n)
                .filter(|&i| alive[i])
                .min_by_key(|&i| (degree[i], i))
                .expect("a node is left");
            alive[v] = false;
            perm.push(v);
            let nbrs: Vec<usize> = (0..n).filter(|&j| alive[j] && adj[v][j]).collect();
            for &a in &nbrs {
                adj[a][v] = false;
                degree[a] -= 1;
                for &b in &nbrs {
                    if a != b && !adj[a][b] {
                        adj[a][b] = true;
                        degree[a] += 1;
                    }
                }
            }
        }
        let mut inv = vec![0; n];
        for (new, &old) in perm.iter().enumerate() {
            inv[old] = new;
        }
        // Symbolic elimination in the new numbering.
        let mut pat = vec![vec![false; n]; n];
        for (i, row) in pattern.iter().enumerate() {
            for &j in row {
                pat[inv[i]][inv[j]] = true;
            }
            pat[inv[i]][inv[i]] = true;
        }
        let mut l_rows = Vec::with_capacity(n);
        let mut u_cols = Vec::with_capacity(n);
        for k in 0..n {
            let rows: Vec<usize> = ((k + 1)..n).filter(|&i| pat[i][k]).collect();
            let cols: Vec<usize> = ((k + 1)..n).filter(|&j| pat[k][j]).collect();
            for &i in &rows {
                for &j in &cols {
                    pat[i][j] = true;
                }
            }
            l_rows.push(rows);
            u_cols.push(cols);
        }
        SymbolicLu {
            n,
            perm,
            inv,
            l_rows,
            u_cols,
        }
    }

    pub fn size(&self) -> usize {
        self.n
    }

    /// Multiply-adds per numeric factorisation.
    pub fn flops(&self) -> usize {
        self.l_rows
            .iter()
            .zip(&self.u_cols)
            .map(|(r, c)| r.len() * (c.len() + 1))
            .sum()
    }
}

/// A numeric factorisation `P A P^T = L U` on a [`SymbolicLu`] pattern.
#[derive(Debug, Clone)]
pub struct SparseLu {
    sym: Arc<SymbolicLu>,
    /// Dense `n * n` storage in the new numbering; only pattern entries are touched.
    lu: Vec<f64>,
}

impl SparseLu {
    /// Where entry `(row, col)` (old numbering) lives in the factor's storage: lets a caller
    /// precompute the scatter positions of a fixed pattern once.
    pub fn position(sym: &SymbolicLu, row: usize, col: usize) -> usize {
        sym.inv[row] * sym.n + sym.inv[col]
    }

    /// Factor `A` written by `assemble` straight into the zeroed storage at the entries'
    /// [`SparseLu::position`]s.
    pub fn factor_assembled(sym: Arc<SymbolicLu>, assemble: impl FnOnce(&mut [f64])) -> Self {
        let n = sym.n;
        let mut a = vec![0.0; n * n];
        assemble(&mut a);
        for k in 0..n {
            let inv_pivot = 1.0 / a[k * n + k];
            let cols = &sym.u_cols[k];
            for &i in &sym.l_rows[k] {
                debug_assert!(i > k);
                let f = a[i * n + k] * inv_pivot;
                a[i * n + k] = f;
                if f != 0.0 {
                    for &j in cols {
                        // SAFETY: i, j, k < n (pattern indices), so both offsets are < n * n.
                        unsafe {
                            let u = *a.get_unchecked(k * n + j);
                            *a.get_unchecked_mut(i * n + j) -= f * u;
                        }
                    }
                }
            }
        }
        SparseLu { sym, lu: a }
    }

    /// Solve `A x = b` in place (old numbering).
    pub fn solve_in_place(&self, b: &mut [f64]) {
        let (n, s, a) = (self.sym.n, &*self.sym, &self.lu);
        let mut y: Vec<f64> = s.perm.iter().map(|&old| b[old]).collect();
        for k in 0..n {
            let yk = y[k];
            if yk != 0.0 {
                for &i in &s.l_rows[k] {
                    y[i] -= a[i * n + k] * yk;
                }
            }
        }
        for k in (0..n).rev() {
            let mut v = y[k];
            for &j in &s.u_cols[k] {
                v -= a[k * n + j] * y[j];
            }
            y[k] = v / a[k * n + k];
        }
        for (new, &old) in s.perm.iter().enumerate() {
            b[old] = y[new];
        }
    }

    /// Solve `A^T x = b` in place (old numbering).
    pub fn solve_transpose_in_place(&self, b: &mut [f64]) {
        let (n, s, a) = (self.sym.n, &*self.sym, &self.lu);
        let mut z: Vec<f64> = s.perm.iter().map(|&old| b[old]).collect();
        for k in 0..n {
            z[k] /= a[k * n + k];
            let zk = z[k];
            if zk != 0.0 {
                for &j in &s.u_cols[k] {
                    z[j] -= a[k * n + j] * zk;
                }
            }
        }
        for k in (0..n).rev() {
            let mut v = z[k];
            for &i in &s.l_rows[k] {
                v -= a[i * n + k] * z[i];
            }
            z[k] = v;
        }
        for (new, &old) in s.perm.iter().enumerate() {
            b[old] = z[new];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::linalg::DenseLu;

    #[test]
    fn sparse_lu_agrees_with_dense_lu_on_a_random_discounted_system() {
        let n = 40;
        let mut state = 5u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64) / ((1u64 << 53) as f64)
        };
        let mut rows: Vec<Vec<(usize, f64)>> = Vec::new();
        for _ in 0..n {
            let k = 1 + (next() * 4.0) as usize;
            let mut r: Vec<(usize, f64)> = (0..k)
                .map(|_| (((next() * n as f64) as usize).min(n - 1), next()))
                .collect();
            let z: f64 = r.iter().map(|e| e.1).sum();
            r.iter_mut().for_each(|e| e.1 *= 0.95 / z);
            rows.push(r);
        }
        let pattern: Vec<Vec<usize>> = rows.iter().map(|r| r.iter().map(|e| e.0).collect()).collect();
        let sym = Arc::new(SymbolicLu::analyse(n, &pattern));
        assert!(sym.flops() < n * n * n / 3);
        let lu = SparseLu::factor_assembled(sym.clone(), |a| {
            for i in 0..n {
                a[SparseLu::position(&sym, i, i)] += 1.0;
                for &(j, p) in &rows[i] {
                    a[SparseLu::position(&sym, i, j)] -= p;
                }
            }
        });
        let mut dense = vec![0.0; n * n];
        for i in 0..n {
            dense[i * n + i] += 1.0;
            for &(j, p) in &rows[i] {
                dense[i * n + j] -= p;
            }
        }
        let d = DenseLu::factor(dense, n);
        let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).sin()).collect();
        for transpose in [false, true] {
            let (mut x1, mut x2) = (b.clone(), b.clone());
            if transpose {
                lu.solve_transpose_in_place(&mut x1);
                d.solve_transpose_in_place(&mut x2);
            } else {
                lu.solve_in_place(&mut x1);
                d.solve_in_place(&mut x2);
            }
            let err = x1.iter().zip(&x2).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(err < 1e-12, "transpose={transpose}: {err}");
        }
    }
}
