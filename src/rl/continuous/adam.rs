//! Adam with decoupled weight decay (AdamW; Loshchilov and Hutter), on a flat parameter vector,
//! with optax's defaults (`b1 = 0.9`, `b2 = 0.999`, `eps = 1e-8`, weight decay `1e-4`).

/// Optimiser state and hyperparameters.
#[derive(Debug, Clone)]
pub struct AdamW {
    pub learning_rate: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    pub weight_decay: f32,
    pub step: u64,
    pub m: Vec<f32>,
    pub v: Vec<f32>,
}

impl AdamW {
    pub fn new(parameters: usize, learning_rate: f32) -> AdamW {
        AdamW {
            learning_rate,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-4,
            step: 0,
            m: vec![0.0; parameters],
            v: vec![0.0; parameters],
        }
    }

    /// Plain Adam (no weight decay), what every network of SAC, KLAC and AC-BOPAH uses.
    pub fn adam(parameters: usize, learning_rate: f32) -> AdamW {
        AdamW {
            weight_decay: 0.0,
            ..AdamW::new(parameters, learning_rate)
        }
    }

    /// One update of `params` from `grad` (bias-corrected moments, then decay).
    pub fn update(&mut self, params: &mut [f32], grad: &[f32]) {
        self.step += 1;
        let t = self.step as i32;
        let c1 = 1.0 / (1.0 - self.beta1.powi(t));
        let c2 = 1.0 / (1.0 - self.beta2.powi(t));
        let (b1, b2, lr, eps, wd) = (self.beta1, self.beta2, self.learning_rate, self.eps, self.weight_decay);
        for (((p, g), m), v) in params.iter_mut().zip(grad).zip(&mut self.m).zip(&mut self.v) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            let update = (*m * c1) / ((*v * c2).sqrt() + eps);
            *p -= lr * (update + wd * *p);
        }
    }
}
