//! The critic-step benchmark (`bopah bench critic-step`): one regression step of an
//! `in-hidden-hidden-1` ReLU MLP (squared error, AdamW 3e-4) on a fixed batch, the work of
//! `bench/peers/jax_critic_step.py`, timed for the fused MLP of [`crate::rl::continuous`]
//! and for the same network written plainly with candle-nn (autograd + its AdamW), side by side.

use std::time::Instant;

use anyhow::Result;
use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{Optimizer, VarBuilder, VarMap};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::rl::adam::Adam;
use crate::rl::continuous::mlp::{squared_error_gradient, Mlp, MlpTape};
use crate::rl::continuous::standard_normal;

/// Steps per second of each implementation.
#[derive(Debug, Clone, Serialize)]
pub struct CriticStepReport {
    pub in_dim: usize,
    pub hidden: usize,
    pub batch: usize,
    pub steps: usize,
    pub fused_steps_per_second: f64,
    pub candle_steps_per_second: f64,
    pub fused_vs_candle: f64,
    /// Loss after the timed steps (both start from the same data; a sanity check that they train).
    pub fused_final_loss: f32,
    pub candle_final_loss: f32,
}

fn normal(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| standard_normal(rng)).collect()
}

/// Median of `repeats` timings of `steps` steps, in steps/s.
fn median_rate(repeats: usize, steps: usize, mut run: impl FnMut(usize) -> Result<()>) -> Result<f64> {
    run(10)?;
    let mut rates = Vec::new();
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        run(steps)?;
        rates.push(steps as f64 / t.elapsed().as_secs_f64());
    }
    rates.sort_by(f64::total_cmp);
    Ok(rates[rates.len() / 2])
}

pub fn run(
    in_dim: usize,
    hidden: usize,
    batch: usize,
    steps: usize,
    repeats: usize,
    seed: u64,
) -> Result<CriticStepReport> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let x = normal(batch * in_dim, &mut rng);
    let y = normal(batch, &mut rng);

    let mut net = Mlp::new(&[in_dim, hidden, hidden, 1], &mut rng);
    let mut opt = Adam::new(net.params.len(), 3e-4).with_weight_decay(1e-4);
    let (mut tape, mut d_out, mut grad) = (MlpTape::default(), Vec::new(), vec![0.0; net.params.len()]);
    let mut fused_loss = 0.0;
    let fused = median_rate(repeats, steps, |n| {
        for _ in 0..n {
            fused_loss = squared_error_gradient(&net, &x, &y, batch, &mut tape, &mut d_out, &mut grad);
            opt.descend(&mut net.params, &grad);
        }
        Ok(())
    })?;

    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let l1 = candle_nn::linear(in_dim, hidden, vb.pp("l1"))?;
    let l2 = candle_nn::linear(hidden, hidden, vb.pp("l2"))?;
    let l3 = candle_nn::linear(hidden, 1, vb.pp("l3"))?;
    let params = candle_nn::ParamsAdamW {
        lr: 3e-4,
        weight_decay: 1e-4,
        ..Default::default()
    };
    let mut copt = candle_nn::AdamW::new(varmap.all_vars(), params)?;
    let xt = Tensor::from_vec(x.clone(), (batch, in_dim), &dev)?;
    let yt = Tensor::from_vec(y.clone(), (batch, 1), &dev)?;
    let mut candle_loss = 0.0;
    let candle = median_rate(repeats, steps, |n| {
        for _ in 0..n {
            let h = l1.forward(&xt)?.relu()?;
            let h = l2.forward(&h)?.relu()?;
            let loss = (l3.forward(&h)? - &yt)?.sqr()?.mean_all()?;
            copt.backward_step(&loss)?;
            candle_loss = loss.to_scalar::<f32>()?;
        }
        Ok(())
    })?;
    Ok(CriticStepReport {
        in_dim,
        hidden,
        batch,
        steps,
        fused_steps_per_second: fused,
        candle_steps_per_second: candle,
        fused_vs_candle: fused / candle,
        fused_final_loss: fused_loss,
        candle_final_loss: candle_loss,
    })
}
