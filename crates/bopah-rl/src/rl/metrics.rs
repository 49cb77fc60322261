//! Metrics of §7.1: normalised performance `(rho(pi) - rho(mu)) / (rho(pi*) - rho(mu))`, the mean
//! with its standard error, and the x%-CVaR (mean of the worst x% of runs).

/// `(rho(pi) - rho(mu)) / (rho(pi*) - rho(mu))`, in `(-inf, 1]`.
pub fn normalised_performance(value: f64, behaviour: f64, optimal: f64) -> f64 {
    let gap = optimal - behaviour;
    if gap.abs() < 1e-15 {
        0.0
    } else {
        (value - behaviour) / gap
    }
}

/// Mean, standard error of the mean, 1%-CVaR and 10%-CVaR of a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    pub count: usize,
    pub mean: f64,
    pub standard_error: f64,
    pub cvar_1: f64,
    pub cvar_10: f64,
}

/// Mean of the worst `ceil(fraction * n)` values (at least one).
pub fn cvar(values: &[f64], fraction: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let k = ((fraction * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[..k].iter().sum::<f64>() / k as f64
}

pub fn summarise(values: &[f64]) -> Summary {
    let n = values.len();
    let mean = values.iter().sum::<f64>() / n.max(1) as f64;
    let var = if n > 1 {
        values.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64
    } else {
        0.0
    };
    Summary {
        count: n,
        mean,
        standard_error: (var / n.max(1) as f64).sqrt(),
        cvar_1: cvar(values, 0.01),
        cvar_10: cvar(values, 0.10),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cvar_is_the_mean_of_the_worst_tail() {
        let v: Vec<f64> = (1..=20).map(f64::from).collect();
        assert_eq!(cvar(&v, 0.10), 1.5);
        assert_eq!(cvar(&v, 0.01), 1.0);
        let s = summarise(&v);
        assert!((s.mean - 10.5).abs() < 1e-12);
        // sample sd of 1..20 is sqrt(35); se = sqrt(35 / 20).
        assert!((s.standard_error - (35.0f64 / 20.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn normalised_performance_is_zero_at_behaviour_and_one_at_optimum() {
        assert_eq!(normalised_performance(0.3, 0.3, 0.5), 0.0);
        assert_eq!(normalised_performance(0.5, 0.3, 0.5), 1.0);
        assert!(normalised_performance(0.1, 0.3, 0.5) < 0.0);
    }
}
