//! State features for `alpha_xi(s) = xi . phi(s)` (paper eq. 13): normalised radial basis
//! functions at centres chosen by a base-2 cover tree over the observations, plus a "remainder"
//! feature for states far from every centre (the authors' code).
//!
//! Centres: the distinct nodes of a base-2 cover tree taken breadth-first, i.e. level by level
//! from the root: level `i` adds the points (in data order) farther than `2^i` from every centre
//! so far, so each level is a `2^i`-separated net of the data nested in the next, until there
//! are `k` centres. Bandwidth `h = sqrt(median_{i != j} ||c_i - c_j||^2 / 2) / 2` and kernel
//! `exp(-||x - c||^2 / (2 h^2))`: the reference code divides by `2 h` (a variance of `h`),
//! which we read as a slip for `h^2` and do not copy. Features:
//! `phi(s) = normalise([max(1 - sum_k k(s, c_k), 0), k(s, c_1), ..., k(s, c_K)])`, which sum to 1.

/// Centres and bandwidth.
#[derive(Debug, Clone, PartialEq)]
pub struct RbfFeatures {
    pub dim: usize,
    /// `k x dim`, row-major.
    pub centres: Vec<f64>,
    pub bandwidth: f64,
}

fn squared_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Up to `k` distinct centres from `points` (`n x dim`, row-major), cover-tree order.
pub fn cover_tree_centres(points: &[f64], dim: usize, k: usize) -> Vec<f64> {
    let n = points.len() / dim;
    if n == 0 || k == 0 {
        return Vec::new();
    }
    let row = |i: usize| &points[i * dim..(i + 1) * dim];
    let mut chosen = vec![0usize];
    let top = (0..n)
        .map(|i| squared_distance(row(0), row(i)))
        .fold(0.0f64, f64::max)
        .sqrt();
    if top == 0.0 {
        return row(0).to_vec();
    }
    // The root's level: the smallest 2^i covering every point.
    let mut radius = 2f64.powi(top.log2().ceil() as i32);
    let mut nearest: Vec<f64> = (0..n).map(|i| squared_distance(row(0), row(i)).sqrt()).collect();
    while chosen.len() < k && radius > 1e-12 * top {
        radius /= 2.0;
        for i in 0..n {
            if chosen.len() >= k {
                break;
            }
            if nearest[i] > radius {
                chosen.push(i);
                for j in 0..n {
                    nearest[j] = nearest[j].min(squared_distance(row(i), row(j)).sqrt());
                }
            }
        }
    }
    chosen.iter().flat_map(|&i| row(i).to_vec()).collect()
}

impl RbfFeatures {
    /// Centres by [`cover_tree_centres`] and the median-distance bandwidth.
    pub fn fit(points: &[f64], dim: usize, k: usize) -> RbfFeatures {
        let centres = cover_tree_centres(points, dim, k);
        let m = centres.len() / dim;
        let mut d2: Vec<f64> = Vec::new();
        for i in 0..m {
            for j in 0..m {
                if i != j {
                    d2.push(squared_distance(
                        &centres[i * dim..(i + 1) * dim],
                        &centres[j * dim..(j + 1) * dim],
                    ));
                }
            }
        }
        d2.sort_by(f64::total_cmp);
        let median = if d2.is_empty() {
            1.0
        } else if d2.len() % 2 == 1 {
            d2[d2.len() / 2]
        } else {
            0.5 * (d2[d2.len() / 2 - 1] + d2[d2.len() / 2])
        };
        RbfFeatures {
            dim,
            centres,
            bandwidth: (median / 2.0).sqrt() / 2.0,
        }
    }

    /// Number of features: the remainder plus one per centre.
    pub fn len(&self) -> usize {
        1 + self.centres.len() / self.dim
    }

    pub fn is_empty(&self) -> bool {
        false
    }

    /// `phi(s)`.
    pub fn features(&self, s: &[f64]) -> Vec<f64> {
        let h2 = self.bandwidth * self.bandwidth;
        let mut phi = Vec::with_capacity(self.len());
        phi.push(0.0);
        for c in self.centres.chunks(self.dim) {
            phi.push((-squared_distance(s, c) / (2.0 * h2)).exp());
        }
        let kernel_sum: f64 = phi[1..].iter().sum();
        phi[0] = (1.0 - kernel_sum).max(0.0);
        let total: f64 = phi.iter().sum();
        for p in &mut phi {
            *p /= total;
        }
        phi
    }
}
