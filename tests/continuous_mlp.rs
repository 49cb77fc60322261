//! The fused MLP's gradients against candle's autograd on the same weights and against central
//! finite differences; AdamW's first step against its closed form.

#![allow(clippy::needless_range_loop)]

use bopah::rl::adam::Adam;
use bopah::rl::continuous::mlp::{predict_pieces, squared_error_gradient, Mlp, MlpTape, PREDICT_PIECE};
use candle_core::{Device, Tensor, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

fn data(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let z: f64 = StandardNormal.sample(rng);
            z as f32
        })
        .collect()
}

/// Loss, parameter gradient and input gradient with candle's autograd.
fn candle_reference(net: &Mlp, x: &[f32], y: &[f32], batch: usize) -> (f32, Vec<f32>, Vec<f32>) {
    let dev = Device::Cpu;
    let xin = Var::from_vec(x.to_vec(), (batch, net.sizes[0]), &dev).unwrap();
    let mut h = xin.as_tensor().clone();
    let mut vars = Vec::new();
    let mut off = 0;
    for (l, w) in net.sizes.windows(2).enumerate() {
        let wv = Var::from_vec(net.params[off..off + w[0] * w[1]].to_vec(), (w[0], w[1]), &dev).unwrap();
        off += w[0] * w[1];
        let bv = Var::from_vec(net.params[off..off + w[1]].to_vec(), (1, w[1]), &dev).unwrap();
        off += w[1];
        h = h.matmul(wv.as_tensor()).unwrap().broadcast_add(bv.as_tensor()).unwrap();
        if l + 2 < net.sizes.len() {
            h = h.relu().unwrap();
        }
        vars.push(wv);
        vars.push(bv);
    }
    let yt = Tensor::from_vec(y.to_vec(), (batch, *net.sizes.last().unwrap()), &dev).unwrap();
    let loss = (h - yt).unwrap().sqr().unwrap().mean_all().unwrap();
    let grads = loss.backward().unwrap();
    let mut g = Vec::new();
    for v in &vars {
        g.extend(grads.get(v).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap());
    }
    let gx = grads
        .get(&xin)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    (loss.to_scalar::<f32>().unwrap(), g, gx)
}

#[test]
fn fused_mlp_gradients_match_candle_autograd_and_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let batch = 7;
    let net = Mlp::new(&[3, 6, 5, 2], &mut rng);
    let x = data(batch * 3, &mut rng);
    let y = data(batch * 2, &mut rng);
    let (mut tape, mut d_out, mut grad) = (MlpTape::default(), Vec::new(), vec![0.0; net.params.len()]);
    let loss = squared_error_gradient(&net, &x, &y, batch, &mut tape, &mut d_out, &mut grad);
    net.backward(&mut tape, &d_out, &mut grad, true);
    let (want_loss, want_grad, want_gx) = candle_reference(&net, &x, &y, batch);
    assert!((loss - want_loss).abs() < 1e-5 * (1.0 + want_loss.abs()));
    for (i, (g, w)) in grad.iter().zip(&want_grad).enumerate() {
        assert!((g - w).abs() < 1e-5 * (1.0 + w.abs()), "param {i}: {g} vs candle {w}");
    }
    for (i, (g, w)) in tape.input_grad.iter().zip(&want_gx).enumerate() {
        assert!((g - w).abs() < 1e-5 * (1.0 + w.abs()), "input {i}: {g} vs candle {w}");
    }
    // Central differences in f32 (step 1e-3; ReLU kinks are rare at this size and seed).
    let mut probe = net.clone();
    let mut worst: f32 = 0.0;
    for i in 0..net.params.len() {
        let mut at = |delta: f32| {
            probe.params[i] = net.params[i] + delta;
            let (mut t, mut d, mut g) = (MlpTape::default(), Vec::new(), vec![0.0; net.params.len()]);
            squared_error_gradient(&probe, &x, &y, batch, &mut t, &mut d, &mut g)
        };
        let fd = (at(1e-3) - at(-1e-3)) / 2e-3;
        probe.params[i] = net.params[i];
        worst = worst.max((fd - grad[i]).abs() / (1.0 + grad[i].abs()));
    }
    assert!(worst < 1e-3, "worst relative finite-difference error {worst}");
}

#[test]
fn the_input_gradient_alone_equals_the_full_backwards_bit_for_bit_and_candles() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let batch = 9;
    let net = Mlp::new(&[4, 8, 8, 3], &mut rng);
    let x = data(batch * 4, &mut rng);
    let y = data(batch * 3, &mut rng);
    let (mut tape, mut d_out, mut grad) = (MlpTape::default(), Vec::new(), vec![0.0; net.params.len()]);
    squared_error_gradient(&net, &x, &y, batch, &mut tape, &mut d_out, &mut grad);
    net.backward(&mut tape, &d_out, &mut grad, true);
    let full = tape.input_grad.clone();
    let mut alone = MlpTape::default();
    net.forward(&x, batch, &mut alone);
    net.input_gradient(&mut alone, &d_out);
    assert_eq!(alone.input_grad, full, "bit for bit");
    let (_, _, want_gx) = candle_reference(&net, &x, &y, batch);
    for (i, (g, w)) in alone.input_grad.iter().zip(&want_gx).enumerate() {
        assert!((g - w).abs() < 1e-5 * (1.0 + w.abs()), "input {i}: {g} vs candle {w}");
    }
}

#[test]
fn adamw_first_step_is_the_sign_step_plus_decay() {
    let mut opt = Adam::new(3, 0.1f32).with_weight_decay(1e-4);
    let mut p = vec![1.0f32, -2.0, 0.5];
    let g = [0.3f32, -4.0, 1e-3];
    opt.descend(&mut p, &g);
    // m_hat = g and v_hat = g^2 after one step, so the update is g / (|g| + eps) + wd * p.
    let want = [
        1.0 - 0.1 * (0.3 / (0.3 + 1e-8) + 1e-4 * 1.0),
        -2.0 - 0.1 * (-1.0 + 1e-4 * -2.0),
        0.5 - 0.1 * (1e-3 / (1e-3 + 1e-8) + 1e-4 * 0.5),
    ];
    for (a, b) in p.iter().zip(want) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
}

#[test]
fn regression_steps_drive_the_loss_down() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let batch = 32;
    let mut net = Mlp::new(&[4, 16, 16, 1], &mut rng);
    let x = data(batch * 4, &mut rng);
    let y: Vec<f32> = x.chunks(4).map(|r| r[0] * r[1] - r[2]).collect();
    let mut opt = Adam::new(net.params.len(), 1e-2f32).with_weight_decay(1e-4);
    let (mut tape, mut d, mut g) = (MlpTape::default(), Vec::new(), vec![0.0; net.params.len()]);
    let first = squared_error_gradient(&net, &x, &y, batch, &mut tape, &mut d, &mut g);
    let mut last = first;
    for _ in 0..300 {
        last = squared_error_gradient(&net, &x, &y, batch, &mut tape, &mut d, &mut g);
        opt.descend(&mut net.params, &g);
    }
    assert!(last < 0.05 * first, "loss {first} -> {last}");
}

#[test]
fn the_gradient_penalty_and_its_gradient_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let batch = 6;
    let mut net = Mlp::new(&[4, 7, 5, 1], &mut rng);
    // Larger weights so that some input gradients exceed the threshold and some do not.
    for p in &mut net.params {
        *p *= 3.0;
    }
    let x = data(batch * 4, &mut rng);
    let (coef, threshold) = (0.02f32, 1.5f32);
    let mut tape = MlpTape::default();
    let mut grad = vec![0.0; net.params.len()];
    let p = net.gradient_penalty(&x, batch, coef, threshold, &mut tape, &mut grad);
    // The penalty itself, from candle's input gradients.
    let mut want = 0.0f32;
    for b in 0..batch {
        let row = &x[b * 4..(b + 1) * 4];
        let (_, _, gx) = candle_reference(&net, row, &[0.0], 1);
        // candle_reference's loss is (f - 0)^2, so its input gradient is 2 f grad f: divide out.
        let mut t = MlpTape::default();
        let f = net.forward(row, 1, &mut t)[0];
        let norm = gx.iter().map(|g| (g / (2.0 * f)).powi(2)).sum::<f32>().sqrt();
        want += coef * (norm - threshold).max(0.0).powi(2) / batch as f32;
    }
    assert!(p > 0.0 && (p - want).abs() < 1e-4 * (1.0 + want), "{p} vs {want}");
    let mut probe = net.clone();
    let mut worst: f32 = 0.0;
    for i in 0..net.params.len() {
        let mut at = |d: f32| {
            probe.params[i] = net.params[i] + d;
            let mut g = vec![0.0; net.params.len()];
            probe.gradient_penalty(&x, batch, coef, threshold, &mut MlpTape::default(), &mut g)
        };
        // Step 5e-3: the penalty is about 1, so an f32 difference is quantised at ~2e-5.
        let fd = (at(5e-3) - at(-5e-3)) / 1e-2;
        probe.params[i] = net.params[i];
        worst = worst.max((fd - grad[i]).abs() / (5e-3 + grad[i].abs()));
    }
    assert!(worst < 2e-2, "worst relative finite-difference error {worst}");
}

#[test]
fn the_penalty_after_a_loss_pass_equals_the_penalty_on_a_fresh_pass_and_skips_exactly_when_zero() {
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let batch = 6;
    let mut net = Mlp::new(&[4, 7, 5, 2], &mut rng);
    for p in &mut net.params {
        *p *= 3.0;
    }
    let x = data(batch * 4, &mut rng);
    let y = data(batch * 2, &mut rng);
    for threshold in [1.5f32, 1e6] {
        let mut fresh = vec![0.0; net.params.len()];
        let p_fresh = net.gradient_penalty(&x, batch, 0.02, threshold, &mut MlpTape::default(), &mut fresh);
        // The loss's forward and backward first, as a training step runs them.
        let (mut tape, mut d, mut g) = (MlpTape::default(), Vec::new(), vec![0.0; net.params.len()]);
        squared_error_gradient(&net, &x, &y, batch, &mut tape, &mut d, &mut g);
        let mut reused = vec![7.0; net.params.len()];
        match net.gradient_penalty_after_forward(0.02, threshold, &mut tape, &mut reused) {
            Some(p) => {
                assert!(threshold < 10.0, "a penalty past a threshold no norm reaches");
                assert_eq!(p.to_bits(), p_fresh.to_bits());
                assert!(reused.iter().zip(&fresh).all(|(a, b)| a.to_bits() == b.to_bits()));
                assert!(fresh.iter().any(|g| *g != 0.0));
            }
            None => {
                assert!(threshold > 10.0, "skipped although some norm exceeds {threshold}");
                assert_eq!(p_fresh, 0.0);
                assert!(fresh.iter().all(|g| *g == 0.0), "the penalty's gradient is exactly 0");
                assert!(reused.iter().all(|g| *g == 7.0), "grad left untouched");
            }
        }
    }
}

#[test]
fn a_prediction_in_pieces_is_the_whole_batchs_forward_pass_bit_for_bit() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    // The shapes the hypergradient and the baselines predict with: a reward head (one output),
    // the KL critic (458 wide, 21 outputs), a policy head and the VAE's 750-wide decoder (an
    // inner dimension of two blocks).
    for sizes in [
        &[14, 100, 100, 1][..],
        &[4, 458, 458, 21],
        &[11, 100, 100, 6],
        &[4, 750, 750, 1],
    ] {
        let net = Mlp::new(sizes, &mut rng);
        for batch in [1, 13, 256, 257, 1024, 1025, 1300, 2049, 4000] {
            let x = data(batch * sizes[0], &mut rng);
            let whole = net.forward(&x, batch, &mut MlpTape::default()).to_vec();
            let pieces = net.predict(&x, batch);
            assert_eq!(pieces.len(), whole.len(), "{sizes:?} at {batch} rows");
            let differ = pieces
                .iter()
                .zip(&whole)
                .filter(|(a, b)| a.to_bits() != b.to_bits())
                .count();
            assert_eq!(differ, 0, "{sizes:?} at {batch} rows: {differ} outputs differ");
        }
    }
}

#[test]
fn a_batch_is_split_into_the_fewest_near_equal_pieces_that_cover_it_once() {
    for batch in [0, 1, 700, PREDICT_PIECE, PREDICT_PIECE + 1, 3000, 5 * PREDICT_PIECE + 3] {
        let pieces: Vec<(usize, usize)> = predict_pieces(batch).collect();
        assert_eq!(pieces.len(), batch.div_ceil(PREDICT_PIECE).max(1), "pieces of {batch}");
        let mut next = 0;
        for &(start, rows) in &pieces {
            assert_eq!(start, next, "pieces of {batch} are contiguous");
            assert!(rows <= PREDICT_PIECE, "{rows} rows in a piece of {batch}");
            if pieces.len() > 1 {
                assert!(rows >= PREDICT_PIECE / 2, "{rows} rows in a piece of {batch}");
            }
            next += rows;
        }
        assert_eq!(next, batch, "pieces of {batch} cover it");
    }
}

#[test]
fn a_backward_pass_on_some_rows_is_the_whole_batchs_with_the_others_zero_bit_for_bit() {
    // The bootstrap's undrawn rows (output gradient exactly 0) are left out of a critic head's
    // backward pass: the kept rows' tape must give the whole batch's gradient, every bit, at the
    // shapes the critics have (the KL critic's 458-wide, 21-output heads among them).
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for sizes in [vec![4, 458, 458, 21], vec![4, 100, 100, 1], vec![14, 458, 458, 21]] {
        let net = Mlp::new(&sizes, &mut rng);
        let batch = 64;
        let x = data(batch * sizes[0], &mut rng);
        let out_dim = *sizes.last().unwrap();
        let mut d_out = data(batch * out_dim, &mut rng);
        // About e^-1 of the rows undrawn, as a multinomial(64, 1/64) count leaves them.
        let kept: Vec<usize> = (0..batch).filter(|b| (b * 37 + sizes[0]) % 8 >= 3).collect();
        for b in (0..batch).filter(|b| !kept.contains(b)) {
            d_out[b * out_dim..(b + 1) * out_dim].fill(0.0);
        }
        let mut whole = MlpTape::default();
        net.forward(&x, batch, &mut whole);
        let mut want = vec![0.0f32; net.params.len()];
        net.backward(&mut whole, &d_out, &mut want, false);

        let mut fresh = MlpTape::default();
        net.forward(&x, batch, &mut fresh);
        let mut some = MlpTape::default();
        fresh.keep_rows(&kept, &mut some);
        let d_kept: Vec<f32> = kept
            .iter()
            .flat_map(|&b| d_out[b * out_dim..(b + 1) * out_dim].to_vec())
            .collect();
        let mut got = vec![1.0f32; net.params.len()];
        net.backward(&mut some, &d_kept, &mut got, false);
        let differing = want
            .iter()
            .zip(&got)
            .filter(|(a, b)| a.to_bits() != b.to_bits())
            .count();
        assert_eq!(
            differing,
            0,
            "{sizes:?}: {differing} of {} gradients differ",
            want.len()
        );
        assert!(want.iter().any(|g| *g != 0.0));
        // The whole tape still holds its forward pass: a later pass over it sees every row.
        let mut again = vec![0.0f32; net.params.len()];
        net.backward(&mut fresh, &d_out, &mut again, false);
        assert_eq!(again, want);
    }
}
