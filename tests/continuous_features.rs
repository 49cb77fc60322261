//! alpha(s)'s state features: cover-tree centres are distinct data points and spread out,
//! the bandwidth follows its formula, the features are non-negative and sum to 1.

use bopah::rl::continuous::features::{cover_tree_centres, RbfFeatures};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn points(n: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    (0..n * 3).map(|_| rng.gen_range(-1.0..1.0)).collect()
}

#[test]
fn cover_tree_centres_are_distinct_data_points_and_spread_out() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let data = points(2000, &mut rng);
    let centres = cover_tree_centres(&data, 3, 20);
    assert_eq!(centres.len(), 60);
    let rows: Vec<&[f64]> = centres.chunks(3).collect();
    assert_eq!(rows[0], &data[..3], "the root is the first point");
    for (i, c) in rows.iter().enumerate() {
        assert!(data.chunks(3).any(|p| p == *c), "centre {i} is a data point");
        for d in &rows[..i] {
            assert!(c != d, "centre {i} repeats an earlier one");
        }
    }
    // Spread: the 20 centres of points in a cube are far apart compared with random picks.
    let min_gap = |rows: &[&[f64]]| {
        let mut m = f64::INFINITY;
        for i in 0..rows.len() {
            for j in 0..i {
                let d: f64 = rows[i].iter().zip(rows[j]).map(|(a, b)| (a - b) * (a - b)).sum();
                m = m.min(d.sqrt());
            }
        }
        m
    };
    let first20: Vec<&[f64]> = data.chunks(3).take(20).collect();
    assert!(
        min_gap(&rows) > 2.0 * min_gap(&first20),
        "{} vs {}",
        min_gap(&rows),
        min_gap(&first20)
    );
    // Fewer distinct points than asked: every distinct point once.
    let few = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(cover_tree_centres(&few, 3, 20).len(), 6);
}

#[test]
fn features_are_non_negative_sum_to_one_and_follow_the_bandwidth_formula() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let data = points(1000, &mut rng);
    let f = RbfFeatures::fit(&data, 3, 20);
    assert_eq!(f.len(), 21);
    let rows: Vec<&[f64]> = f.centres.chunks(3).collect();
    let mut d2 = Vec::new();
    for i in 0..rows.len() {
        for j in 0..rows.len() {
            if i != j {
                d2.push(rows[i].iter().zip(rows[j]).map(|(a, b)| (a - b) * (a - b)).sum::<f64>());
            }
        }
    }
    d2.sort_by(f64::total_cmp);
    let median = 0.5 * (d2[d2.len() / 2 - 1] + d2[d2.len() / 2]);
    assert!((f.bandwidth - (median / 2.0).sqrt() / 2.0).abs() < 1e-12);
    for _ in 0..200 {
        let s: Vec<f64> = (0..3).map(|_| rng.gen_range(-1.5..1.5)).collect();
        let phi = f.features(&s);
        assert!(phi.iter().all(|p| *p >= 0.0));
        assert!((phi.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }
    // Far from the data only the remainder feature is left.
    let far = f.features(&[50.0, 50.0, 50.0]);
    assert!((far[0] - 1.0).abs() < 1e-12);
    // At a centre, that centre's kernel is the largest.
    let at = f.features(rows[7]);
    let best = (1..21).max_by(|a, b| at[*a].total_cmp(&at[*b])).unwrap();
    assert_eq!(best, 8);
}
