//! Is alpha lower where the data are dense? (paper §7.1, Fig. 2: "alpha(s) is small in the
//! region where the data is dense".) For a learned alpha(s) and the dataset's states: each
//! query state's density is read from the distance to its k-th nearest data state in the
//! standardised observation space (the space the RBF features live in; nearer is denser), and
//! alpha is compared with it by Spearman's rank correlation (negative: lower alpha where denser)
//! and by its mean over the densest and the sparsest quarter of the query states.

use serde::Serialize;

/// Neighbours the density is read from.
pub const NEIGHBOURS: usize = 10;

/// One run's reading.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AlphaDensity {
    /// Spearman's rho between alpha(s) and the density at the query states.
    pub spearman: f64,
    /// Mean alpha over the densest quarter of the query states, and over the sparsest.
    pub dense_alpha: f64,
    pub sparse_alpha: f64,
    pub query_states: usize,
    pub reference_states: usize,
}

/// Spearman's rank correlation of `x` and `y` (ties get their mean rank): Pearson's
/// correlation of the ranks. 0 when either is constant.
pub fn spearman(x: &[f64], y: &[f64]) -> f64 {
    assert_eq!(x.len(), y.len(), "paired samples");
    pearson(&ranks(x), &ranks(y))
}

/// Ranks from 1, ties sharing their mean rank.
fn ranks(v: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..v.len()).collect();
    order.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut r = vec![0.0; v.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && v[order[j + 1]] == v[order[i]] {
            j += 1;
        }
        let mean_rank = (i + j) as f64 / 2.0 + 1.0;
        for &k in &order[i..=j] {
            r[k] = mean_rank;
        }
        i = j + 1;
    }
    r
}

fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    if sxx == 0.0 || syy == 0.0 {
        0.0
    } else {
        sxy / (sxx * syy).sqrt()
    }
}

/// Every `len / n`-th row of `rows` (`dim` wide), at most `n` of them.
fn spread(rows: &[f32], dim: usize, n: usize) -> Vec<&[f32]> {
    let all = rows.len() / dim;
    let stride = all.div_ceil(n.max(1)).max(1);
    rows.chunks(dim).step_by(stride).collect()
}

/// The distance from `q` to its `k`-th nearest row of `reference` (itself excluded when it is
/// one of them: a zero distance is skipped once).
fn kth_distance(q: &[f32], reference: &[&[f32]], k: usize) -> f64 {
    let mut d: Vec<f64> = reference
        .iter()
        .map(|r| r.iter().zip(q).map(|(a, b)| f64::from(a - b).powi(2)).sum::<f64>())
        .collect();
    if let Some(i) = d.iter().position(|&x| x == 0.0) {
        d.swap_remove(i);
    }
    let k = k.min(d.len()).max(1) - 1;
    d.select_nth_unstable_by(k, f64::total_cmp);
    d[k].sqrt()
}

/// alpha against density for `states` (standardised, `dim` wide): `alpha` gives alpha(s) at a
/// standardised state; up to `queries` query states and `references` reference states are
/// spread evenly over the rows.
pub fn alpha_against_density(
    states: &[f32],
    dim: usize,
    alpha: impl Fn(&[f32]) -> f64,
    queries: usize,
    references: usize,
) -> AlphaDensity {
    let reference = spread(states, dim, references);
    let query = spread(states, dim, queries);
    let alphas: Vec<f64> = query.iter().map(|q| alpha(q)).collect();
    // Nearer k-th neighbour, denser: the density's ranks are those of minus the distance.
    let density: Vec<f64> = query.iter().map(|q| -kth_distance(q, &reference, NEIGHBOURS)).collect();
    let mut by_density: Vec<usize> = (0..query.len()).collect();
    by_density.sort_by(|&a, &b| density[b].total_cmp(&density[a]));
    let quarter = (query.len() / 4).max(1);
    let mean_alpha = |idx: &[usize]| idx.iter().map(|&i| alphas[i]).sum::<f64>() / idx.len() as f64;
    AlphaDensity {
        spearman: spearman(&alphas, &density),
        dense_alpha: mean_alpha(&by_density[..quarter]),
        sparse_alpha: mean_alpha(&by_density[by_density.len() - quarter..]),
        query_states: query.len(),
        reference_states: reference.len(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_is_one_for_any_increasing_map_and_matches_the_textbook_example() {
        let x: Vec<f64> = (0..20).map(f64::from).collect();
        let y: Vec<f64> = x.iter().map(|v| v.powi(3) - 4.0).collect();
        assert!((spearman(&x, &y) - 1.0).abs() < 1e-12);
        let z: Vec<f64> = x.iter().map(|v| (-v).exp()).collect();
        assert!((spearman(&x, &z) + 1.0).abs() < 1e-12);
        // No ties: rho = 1 - 6 sum d^2 / (n (n^2 - 1)); ranks of b are 2, 1, 4, 3, 5.
        let (a, b) = ([1.0, 2.0, 3.0, 4.0, 5.0], [20.0, 10.0, 40.0, 30.0, 50.0]);
        let want = 1.0 - 6.0 * 4.0 / (5.0 * 24.0);
        assert!((spearman(&a, &b) - want).abs() < 1e-12);
        // Ties share their mean rank.
        assert_eq!(ranks(&[3.0, 1.0, 3.0, 2.0]), vec![3.5, 1.0, 3.5, 2.0]);
    }

    #[test]
    fn an_alpha_that_grows_with_the_distance_from_a_dense_cluster_reads_as_lower_where_dense() {
        // A tight cluster at the origin and a thin ring far out, in 2-D.
        let mut states = Vec::new();
        for i in 0..400 {
            let t = f64::from(i) * 0.7;
            let r = 0.1 * (f64::from(i % 20) / 20.0);
            states.extend([(r * t.cos()) as f32, (r * t.sin()) as f32]);
        }
        for i in 0..100 {
            let t = f64::from(i) * std::f64::consts::TAU / 100.0;
            let r = 3.0 + f64::from(i % 7);
            states.extend([(r * t.cos()) as f32, (r * t.sin()) as f32]);
        }
        let radius = |s: &[f32]| f64::from(s[0].hypot(s[1]));
        let low_where_dense = alpha_against_density(&states, 2, |s| 1.0 + radius(s), 500, 500);
        assert!(low_where_dense.spearman < -0.5, "{low_where_dense:?}");
        assert!(low_where_dense.dense_alpha < low_where_dense.sparse_alpha);
        let high_where_dense = alpha_against_density(&states, 2, |s| 1.0 / (1.0 + radius(s)), 500, 500);
        assert!(high_where_dense.spearman > 0.5, "{high_where_dense:?}");
        let flat = alpha_against_density(&states, 2, |_| 2.0, 500, 500);
        assert_eq!(flat.spearman, 0.0);
        assert_eq!((flat.dense_alpha, flat.sparse_alpha), (2.0, 2.0));
    }

    #[test]
    fn the_kth_distance_skips_the_query_itself_once() {
        let rows: Vec<f32> = vec![0.0, 1.0, 3.0, 6.0];
        let reference = spread(&rows, 1, 10);
        assert_eq!(kth_distance(&[0.0], &reference, 1), 1.0);
        assert_eq!(kth_distance(&[0.0], &reference, 2), 3.0);
        assert_eq!(kth_distance(&[2.0], &reference, 1), 1.0);
    }
}
