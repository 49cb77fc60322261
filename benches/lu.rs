use std::time::Instant;
fn main() {
    let n = 50;
    let mut state = 1u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64) / ((1u64 << 53) as f64)
    };
    let a: Vec<f64> = (0..n * n)
        .map(|k| if k / n == k % n { 1.0 } else { 0.0 } - 0.95 * next() / n as f64)
        .collect();
    for _ in 0..3 {
        let t = Instant::now();
        let reps = 20000;
        let mut acc = 0.0;
        for _ in 0..reps {
            let lu = bopah::rl::linalg::DenseLu::factor(a.clone(), n);
            let mut b = vec![1.0; n];
            lu.solve_in_place(&mut b);
            acc += b[0];
        }
        println!("factor+solve {:?} ({acc})", t.elapsed() / reps);
    }
}
