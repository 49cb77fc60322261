//! A continuous-control job's algorithm and parameters as clients send them (`POST /v1/jobs`
//! on a continuous dataset; `bopah bench pendulum` builds the same spec), validated into a
//! [`ContinuousJobSpec`] with the paper's defaults (§7.2 and the authors' code): 10^6 steps, batch
//! 64, hidden 100, Adam 3e-4, gamma 0.99, H_f 500 after a 10^5-step warm-up over all validation
//! trajectories, 10 RBF centres for observations of up to 4 dimensions (the paper's Pendulum)
//! and 20 beyond (its MuJoCo runs), 20% of the trajectories held out for validation, alpha
//! starting at 1 with clips [0.75, 500] (`reference`, the default, as the authors' code) or at
//! 1e2 (`paper`); BCQ with Phi 0.05 and BEAR-QL with the MMD settings of the authors' code, each
//! with two Q heads, 10 candidates and a 750-unit VAE.
//!
//! A parameter the algorithm does not take is an error naming it; numbers are checked for
//! range and finiteness.

use serde_json::{Map, Value};

use super::params::{ParamError, ParamErrorKind};
use crate::rl::continuous::alpha::REFERENCE_DEP_GRADIENT_SCALE;
use crate::rl::continuous::ensemble::Bootstrap;
use crate::rl::continuous::hypergradient::ImportanceWeights;
use crate::rl::envs::pendulum::PendulumVersion;
use crate::vocabulary::{Algorithm, DatasetKind};

/// Where alpha starts and how it is bounded: `paper`, `xi = exp(theta)` from 1e2; `reference`
/// (the authors' code), `xi_k = exp(dep_k + ind)` clipped to [0.75, 500], from 1.
pub use crate::rl::profile::Profile;

/// Which algorithm.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ContinuousAlgorithm {
    /// State-dependent alpha over `centres` RBFs plus the remainder feature; `None`: 10 for
    /// observations of up to 4 dimensions, else 20 ([`default_centres`]).
    AcBopah {
        profile: Profile,
        centres: Option<usize>,
    },
    AcBopahSingle {
        profile: Profile,
    },
    Klac {
        alpha: f64,
    },
    /// Gaussian (tanh) behaviour cloning on all the data.
    Bc,
    /// VAE behaviour cloning on all the data.
    VaeBc,
    /// BCQ on all the data: perturbation bound `phi` (units of `max_action`).
    Bcq {
        phi: f64,
        vae_hidden: usize,
        candidates: usize,
    },
    /// BEAR-QL on all the data.
    Bear {
        vae_hidden: usize,
        candidates: usize,
        mmd_samples: usize,
        mmd_sigma: f64,
        mmd_threshold: f64,
        warm_start: u64,
        lagrange_learning_rate: f64,
    },
}

/// RBF centres when the job does not say: the paper's 10 on Pendulum (3 dimensions), the
/// authors' 20 on MuJoCo.
pub fn default_centres(observation_dim: usize) -> usize {
    if observation_dim <= 4 {
        10
    } else {
        20
    }
}

impl ContinuousAlgorithm {
    /// Trained on every trajectory (no validation split): the cloning and support-constrained
    /// baselines (the authors' code).
    pub fn uses_all_data(&self) -> bool {
        matches!(
            self,
            ContinuousAlgorithm::Bc
                | ContinuousAlgorithm::VaeBc
                | ContinuousAlgorithm::Bcq { .. }
                | ContinuousAlgorithm::Bear { .. }
        )
    }
}

/// A validated continuous job. Its JSON form ([`ContinuousJobSpec::fingerprint`]) is the
/// stable identity a checkpoint is matched on.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ContinuousJobSpec {
    pub algorithm: ContinuousAlgorithm,
    pub steps: u64,
    pub batch_size: usize,
    pub hidden: usize,
    pub kl_hidden: Option<usize>,
    pub heads: usize,
    pub gamma: f64,
    pub learning_rate: f64,
    /// Alpha's starting value; `None`: the profile's (1e2 paper, 1 reference).
    pub alpha_init: Option<f64>,
    pub alpha_learning_rate: f64,
    /// `H_f`.
    pub hypergradient_interval: u64,
    pub hypergradient_warmup: u64,
    pub hypergradient_actions: usize,
    /// Validation trajectories per hypergradient step; `None`: all.
    pub hypergradient_trajectories: Option<usize>,
    /// States per trajectory at which the hypergradient's covariances are estimated; `None`:
    /// all (the authors' estimator).
    pub hypergradient_states: Option<usize>,
    /// `L` of the critics' gradient penalty (threshold `L sqrt(input dim)`). 300 by default,
    /// where it no longer binds on Pendulum's reward critic; the authors' 30 binds there on
    /// almost every sample and turns the critic's ranking of actions around (docs/results.md,
    /// "The gradient penalty"). The benchmarks run at the authors' values.
    pub lipschitz: f64,
    pub validation_fraction: f64,
    /// Known environment for true evaluation returns.
    pub environment: Option<PendulumVersion>,
    pub eval_interval: u64,
    pub eval_episodes: usize,
    /// Actions are divided by this; `None`: the largest |action| in the dataset.
    pub max_action: Option<f64>,
    /// Steps between checkpoints (0: none).
    pub checkpoint_interval: u64,
    /// Threads the job's independent pieces (critic heads, validation trajectories) may run
    /// on; the numbers are the same for every count, so it is not part of the
    /// [`ContinuousJobSpec::fingerprint`] and a checkpoint resumes under another count.
    #[serde(skip_serializing, default = "one_thread")]
    pub threads: usize,
    /// `beta` of AC-BOPAH's conservative valid critic (this project's option, not the paper's;
    /// [`crate::rl::continuous::ac_bopah::AcBopahConfig::valid_conservatism`]); 0, the paper's
    /// valid critic, is left out of the JSON form.
    #[serde(default, skip_serializing_if = "is_default")]
    pub valid_conservatism: f64,
    /// The authors' details of §1 of issue 12, each a parameter so that an ablation can turn
    /// it off; at its default a field is left out of the JSON form, so the fingerprints of
    /// jobs and kept runs made before it existed stay the same.
    #[serde(flatten)]
    pub details: ReferenceDetails,
}

/// The authors' code's details that the paper does not state (the `reference` profile).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReferenceDetails {
    /// KLAC's and AC-BOPAH's critic heads: bootstrap weights fixed per dataset sample (the
    /// authors') or redrawn for every minibatch.
    #[serde(default, skip_serializing_if = "is_default")]
    pub bootstrap: Bootstrap,
    /// Turns off the authors' total loss of AC-BOPAH's vector KL critic (`true` leaves it out;
    /// the job parameter is `kl_total_loss: false`). A negative, so that its default is the
    /// type's and the JSON form leaves it out: kept runs are matched on that form.
    #[serde(default, skip_serializing_if = "is_default")]
    pub no_kl_total_loss: bool,
    /// The factor on the reference profile's per-feature gradient fed to Adam; `None`: the
    /// authors' 0.1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dep_gradient_scale: Option<f64>,
    /// Where the discount enters the importance weights; `None`: the profile's rule.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub importance_weights: Option<ImportanceWeights>,
}

fn is_default<T: Default + PartialEq>(x: &T) -> bool {
    *x == T::default()
}

impl ReferenceDetails {
    /// Whether the vector KL critic takes the authors' total loss.
    pub fn kl_total_loss(&self) -> bool {
        !self.no_kl_total_loss
    }

    pub fn dep_gradient_scale(&self) -> f64 {
        self.dep_gradient_scale.unwrap_or(REFERENCE_DEP_GRADIENT_SCALE)
    }
}

/// The importance-weight rule of a profile: the authors' (the discount inside the clip) for
/// `reference`, the discount outside it for `paper`.
fn profile_rule(profile: Profile) -> ImportanceWeights {
    match profile {
        Profile::Reference => ImportanceWeights::DiscountInsideClip,
        Profile::Paper => ImportanceWeights::DiscountOutsideClip,
    }
}

fn one_thread() -> usize {
    1
}

impl ContinuousJobSpec {
    /// The importance-weight rule of the job: the one it names, else its profile's (the
    /// authors', discount inside the clip, for `reference`; the discount outside it for
    /// `paper`); KLAC's clipped-IS estimate follows the reference.
    pub fn importance_weights(&self) -> ImportanceWeights {
        if let Some(rule) = self.details.importance_weights {
            return rule;
        }
        match self.algorithm {
            ContinuousAlgorithm::AcBopah { profile, .. } | ContinuousAlgorithm::AcBopahSingle { profile } => {
                profile_rule(profile)
            }
            _ => ImportanceWeights::DiscountInsideClip,
        }
    }

    /// A stable serialisation of the resolved spec and the seed: field names and values as
    /// JSON, independent of how `Debug` prints them.
    pub fn fingerprint(&self, seed: u64) -> String {
        let spec = serde_json::to_string(self).expect("a job spec serialises");
        format!("{{\"spec\":{spec},\"seed\":{seed}}}")
    }
}

/// The most threads one job may ask for.
pub const MAX_THREADS: usize = 64;

fn invalid(field: &str, message: impl Into<String>) -> ParamError {
    ParamError {
        field: field.into(),
        message: message.into(),
        kind: ParamErrorKind::InvalidParams,
    }
}

const COMMON: [&str; 13] = [
    "steps",
    "batch_size",
    "hidden",
    "gamma",
    "learning_rate",
    "validation_fraction",
    "environment",
    "eval_interval",
    "eval_episodes",
    "max_action",
    "checkpoint_interval",
    "heads",
    "threads",
];

/// Parameters of AC-BOPAH beyond the common ones (the single-alpha variant takes all but
/// the last two, `centres` and `kl_total_loss`: its KL critic has one output).
const AC_BOPAH: [&str; 16] = [
    "profile",
    "alpha_init",
    "alpha_learning_rate",
    "h_f",
    "hypergradient_warmup",
    "hypergradient_actions",
    "hypergradient_trajectories",
    "hypergradient_states",
    "lipschitz",
    "kl_hidden",
    "bootstrap",
    "dep_gradient_scale",
    "importance_weights",
    "valid_conservatism",
    "centres",
    "kl_total_loss",
];

fn allowed(algorithm: Algorithm) -> &'static [&'static str] {
    match algorithm {
        Algorithm::AcBopah => &AC_BOPAH,
        Algorithm::AcBopahSingle => &AC_BOPAH[..14],
        Algorithm::Klac => &["alpha", "lipschitz", "kl_hidden", "bootstrap"],
        Algorithm::Bcq => &["phi", "vae_hidden", "candidates"],
        Algorithm::Bear => &[
            "vae_hidden",
            "candidates",
            "mmd_samples",
            "mmd_sigma",
            "mmd_threshold",
            "warm_start",
            "lagrange_learning_rate",
        ],
        _ => &[],
    }
}

/// Whether `algorithm` takes the parameter `key`.
pub fn takes_parameter(algorithm: Algorithm, key: &str) -> bool {
    COMMON.contains(&key) || allowed(algorithm).contains(&key)
}

fn number(
    p: &Map<String, Value>,
    field: &str,
    default: f64,
    ok: impl Fn(f64) -> bool,
    range: &str,
) -> Result<f64, ParamError> {
    match p.get(field) {
        None | Some(Value::Null) => Ok(default),
        Some(v) => match v.as_f64() {
            Some(x) if x.is_finite() && ok(x) => Ok(x),
            _ => Err(invalid(field, format!("must be {range}, got {v}"))),
        },
    }
}

fn integer(p: &Map<String, Value>, field: &str, default: u64, lo: u64, hi: u64) -> Result<u64, ParamError> {
    match p.get(field) {
        None | Some(Value::Null) => Ok(default),
        Some(v) => match v.as_u64() {
            Some(x) if (lo..=hi).contains(&x) => Ok(x),
            _ => Err(invalid(field, format!("must be an integer in [{lo}, {hi}], got {v}"))),
        },
    }
}

/// A string naming one variant of `T` (its serde name), or `None` when absent.
fn choice<T: serde::de::DeserializeOwned>(
    p: &Map<String, Value>,
    field: &str,
    choices: &str,
) -> Result<Option<T>, ParamError> {
    match p.get(field) {
        None | Some(Value::Null) => Ok(None),
        Some(v @ Value::String(_)) => serde_json::from_value(v.clone())
            .map(Some)
            .map_err(|_| invalid(field, format!("expected one of {choices}, got {v}"))),
        Some(v) => Err(invalid(field, format!("expected one of {choices}, got {v}"))),
    }
}

/// The authors' details, each at its default unless the params turn it off.
fn reference_details(p: &Map<String, Value>, profile: Profile) -> Result<ReferenceDetails, ParamError> {
    let dep_gradient_scale = p
        .get("dep_gradient_scale")
        .filter(|v| !v.is_null())
        .map(|_| {
            number(
                p,
                "dep_gradient_scale",
                0.1,
                |x| x > 0.0 && x <= 100.0,
                "a number in (0, 100]",
            )
        })
        .transpose()?
        .filter(|&x| x != REFERENCE_DEP_GRADIENT_SCALE);
    if dep_gradient_scale.is_some() && profile != Profile::Reference {
        return Err(invalid(
            "dep_gradient_scale",
            "applies to the reference profile's per-feature gradient; the paper profile has no shared level",
        ));
    }
    let no_kl_total_loss = match p.get("kl_total_loss") {
        None | Some(Value::Null) => false,
        Some(Value::Bool(b)) => !b,
        Some(v) => return Err(invalid("kl_total_loss", format!("expected true or false, got {v}"))),
    };
    Ok(ReferenceDetails {
        bootstrap: choice(p, "bootstrap", "\"per_sample\", \"per_minibatch\"")?.unwrap_or_default(),
        no_kl_total_loss,
        dep_gradient_scale,
        // Named at the profile's own rule, it is the job without it.
        importance_weights: choice(
            p,
            "importance_weights",
            "\"discount_inside_clip\", \"discount_outside_clip\"",
        )?
        .filter(|&rule| rule != profile_rule(profile)),
    })
}

fn profile(p: &Map<String, Value>) -> Result<Profile, ParamError> {
    match p.get("profile") {
        None | Some(Value::Null) => Ok(Profile::Reference),
        Some(Value::String(s)) => s.parse().map_err(|e: String| invalid("profile", e)),
        Some(v) => Err(invalid(
            "profile",
            format!("expected \"paper\" or \"reference\", got {v}"),
        )),
    }
}

/// Validate `algorithm` and `params` for a continuous dataset with `episodes` episodes.
pub fn continuous_job_spec(
    algorithm: Algorithm,
    params: &Value,
    episodes: usize,
) -> Result<ContinuousJobSpec, ParamError> {
    if algorithm.kind() != DatasetKind::Continuous {
        return Err(ParamError {
            field: "algorithm".into(),
            message: format!(
                "'{algorithm}' is a tabular algorithm and the dataset is continuous (continuous algorithms: {})",
                Algorithm::choices_of(DatasetKind::Continuous)
            ),
            kind: ParamErrorKind::UnsupportedKind,
        });
    }
    let empty = Map::new();
    let p = match params {
        Value::Null => &empty,
        Value::Object(m) => m,
        v => return Err(invalid("params", format!("expected an object, got {v}"))),
    };
    if let Some(key) = p
        .keys()
        .find(|k| !COMMON.contains(&k.as_str()) && !allowed(algorithm).contains(&k.as_str()))
    {
        let mut known: Vec<&str> = allowed(algorithm).to_vec();
        known.extend(COMMON);
        return Err(invalid(
            key,
            format!(
                "'{algorithm}' takes no parameter '{key}' (it takes {})",
                known.join(", ")
            ),
        ));
    }
    let learned = matches!(algorithm, Algorithm::AcBopah | Algorithm::AcBopahSingle);
    let profile = profile(p)?;
    let details = reference_details(p, profile)?;
    let alpha_algorithm = match algorithm {
        Algorithm::AcBopah => ContinuousAlgorithm::AcBopah {
            profile,
            centres: p
                .get("centres")
                .filter(|v| !v.is_null())
                .map(|_| integer(p, "centres", 0, 1, 1000).map(|x| x as usize))
                .transpose()?,
        },
        Algorithm::AcBopahSingle => ContinuousAlgorithm::AcBopahSingle { profile },
        Algorithm::Klac => ContinuousAlgorithm::Klac {
            alpha: number(p, "alpha", 1e2, |x| x > 0.0, "a positive number")?,
        },
        Algorithm::VaeBc => ContinuousAlgorithm::VaeBc,
        Algorithm::Bcq => ContinuousAlgorithm::Bcq {
            phi: number(p, "phi", 0.05, |x| x > 0.0 && x <= 2.0, "a number in (0, 2]")?,
            vae_hidden: integer(p, "vae_hidden", 750, 1, 4096)? as usize,
            candidates: integer(p, "candidates", 10, 1, 1000)? as usize,
        },
        Algorithm::Bear => ContinuousAlgorithm::Bear {
            vae_hidden: integer(p, "vae_hidden", 750, 1, 4096)? as usize,
            candidates: integer(p, "candidates", 10, 1, 1000)? as usize,
            mmd_samples: integer(p, "mmd_samples", 5, 1, 100)? as usize,
            mmd_sigma: number(p, "mmd_sigma", 10.0, |x| x > 0.0, "a positive number")?,
            mmd_threshold: number(p, "mmd_threshold", 0.05, |x| x > 0.0, "a positive number")?,
            warm_start: integer(p, "warm_start", 20_000, 0, 100_000_000)?,
            lagrange_learning_rate: number(
                p,
                "lagrange_learning_rate",
                1e-3,
                |x| x > 0.0 && x <= 10.0,
                "in (0, 10]",
            )?,
        },
        Algorithm::Bc => ContinuousAlgorithm::Bc,
        _ => unreachable!("a continuous algorithm, checked above"),
    };
    let validation_fraction = number(
        p,
        "validation_fraction",
        0.2,
        |x| x > 0.0 && x < 1.0,
        "a number in (0, 1)",
    )?;
    if learned || algorithm == Algorithm::Klac {
        let held_out = (episodes as f64 * validation_fraction).round() as usize;
        if held_out == 0 || held_out >= episodes {
            return Err(invalid(
                "validation_fraction",
                format!("{validation_fraction} of {episodes} episodes leaves no train or no validation episode"),
            ));
        }
    }
    let environment = match p.get("environment") {
        None | Some(Value::Null) => None,
        Some(Value::String(s)) => Some(s.parse::<PendulumVersion>().map_err(|e| invalid("environment", e))?),
        Some(v) => return Err(invalid("environment", format!("expected a string, got {v}"))),
    };
    let count_or_all = |field: &str| match p.get(field) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::String(s)) if s == "all" => Ok(None),
        Some(v) => match v.as_u64() {
            Some(x) if x >= 1 => Ok(Some(x as usize)),
            _ => Err(invalid(
                field,
                format!("must be a positive integer or \"all\", got {v}"),
            )),
        },
    };
    let trajectories = count_or_all("hypergradient_trajectories")?;
    let states = count_or_all("hypergradient_states")?;
    // BC, VAE-BC and BCQ train with Adam 1e-3 (BCQ's own setting), the rest with 3e-4.
    let default_lr = if matches!(algorithm, Algorithm::Bc | Algorithm::VaeBc | Algorithm::Bcq) {
        1e-3
    } else {
        3e-4
    };
    // BCQ's VAE has 750-unit layers.
    let default_hidden = if algorithm == Algorithm::VaeBc { 750 } else { 100 };
    Ok(ContinuousJobSpec {
        algorithm: alpha_algorithm,
        steps: integer(p, "steps", 1_000_000, 1, 100_000_000)?,
        batch_size: integer(p, "batch_size", 64, 2, 65_536)? as usize,
        hidden: integer(p, "hidden", default_hidden, 1, 4096)? as usize,
        kl_hidden: p
            .get("kl_hidden")
            .filter(|v| !v.is_null())
            .map(|_| integer(p, "kl_hidden", 0, 1, 8192).map(|x| x as usize))
            .transpose()?,
        // BCQ's and BEAR's two Q heads; AC-BOPAH's and KLAC's five.
        heads: integer(
            p,
            "heads",
            if matches!(algorithm, Algorithm::Bcq | Algorithm::Bear) {
                2
            } else {
                5
            },
            1,
            64,
        )? as usize,
        gamma: number(p, "gamma", 0.99, |x| x > 0.0 && x < 1.0, "a number in (0, 1)")?,
        learning_rate: number(p, "learning_rate", default_lr, |x| x > 0.0 && x <= 1.0, "in (0, 1]")?,
        alpha_init: p
            .get("alpha_init")
            .filter(|v| !v.is_null())
            .map(|_| number(p, "alpha_init", 1.0, |x| x > 0.0, "a positive number"))
            .transpose()?,
        alpha_learning_rate: number(p, "alpha_learning_rate", 1e-2, |x| x > 0.0 && x <= 10.0, "in (0, 10]")?,
        hypergradient_interval: integer(p, "h_f", 500, 1, 10_000_000)?,
        hypergradient_warmup: integer(p, "hypergradient_warmup", 100_000, 0, 100_000_000)?,
        hypergradient_actions: integer(p, "hypergradient_actions", 20, 2, 10_000)? as usize,
        hypergradient_trajectories: trajectories,
        hypergradient_states: states,
        // BC, VAE-BC, BCQ and BEAR have no gradient penalty: their field keeps the former
        // default, never read, so that their fingerprints (and the kept runs matched on them)
        // stay as they were.
        lipschitz: number(
            p,
            "lipschitz",
            if takes_parameter(algorithm, "lipschitz") {
                DEFAULT_LIPSCHITZ
            } else {
                AUTHORS_LIPSCHITZ
            },
            |x| x > 0.0,
            "a positive number",
        )?,
        validation_fraction,
        environment,
        eval_interval: integer(p, "eval_interval", 10_000, 1, 100_000_000)?,
        eval_episodes: integer(p, "eval_episodes", 30, 1, 10_000)? as usize,
        max_action: p
            .get("max_action")
            .filter(|v| !v.is_null())
            .map(|_| number(p, "max_action", 1.0, |x| x > 0.0, "a positive number"))
            .transpose()?,
        checkpoint_interval: integer(p, "checkpoint_interval", 10_000, 0, 100_000_000)?,
        threads: integer(p, "threads", 1, 1, MAX_THREADS as u64)? as usize,
        valid_conservatism: number(
            p,
            "valid_conservatism",
            0.0,
            |x| (0.0..=1e4).contains(&x),
            "a number in [0, 10000]",
        )?,
        details,
    })
}

/// The job default of `lipschitz` ([`ContinuousJobSpec::lipschitz`]).
pub const DEFAULT_LIPSCHITZ: f64 = 300.0;

/// The authors' `lipschitz` (Walker2d aside: 100), the benchmarks' and the default before.
pub const AUTHORS_LIPSCHITZ: f64 = 30.0;

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn a(name: &str) -> Algorithm {
        name.parse().unwrap()
    }

    #[test]
    fn defaults_are_the_papers_with_the_authors_profile() {
        let s = continuous_job_spec(a("ac-bopah"), &Value::Null, 1000).unwrap();
        assert_eq!(
            s.algorithm,
            ContinuousAlgorithm::AcBopah {
                profile: Profile::Reference,
                centres: None
            }
        );
        assert_eq!(
            (default_centres(3), default_centres(4), default_centres(11)),
            (10, 10, 20)
        );
        assert_eq!(s.hypergradient_trajectories, None, "all validation trajectories");
        assert_eq!(s.importance_weights(), ImportanceWeights::DiscountInsideClip);
        let paper = continuous_job_spec(a("ac-bopah"), &json!({"profile": "paper", "centres": 7}), 1000).unwrap();
        assert_eq!(paper.importance_weights(), ImportanceWeights::DiscountOutsideClip);
        assert_eq!(
            paper.algorithm,
            ContinuousAlgorithm::AcBopah {
                profile: Profile::Paper,
                centres: Some(7)
            }
        );
        assert_eq!(
            (s.steps, s.batch_size, s.hidden, s.hypergradient_interval),
            (1_000_000, 64, 100, 500)
        );
        assert_eq!(s.validation_fraction, 0.2);
        assert_eq!(
            continuous_job_spec(a("klac"), &Value::Null, 10).unwrap().algorithm,
            ContinuousAlgorithm::Klac { alpha: 100.0 }
        );
    }

    #[test]
    fn the_fingerprint_is_json_of_the_resolved_spec_and_tells_specs_apart() {
        let first = continuous_job_spec(a("ac-bopah"), &json!({"steps": 10}), 100).unwrap();
        let v: Value = serde_json::from_str(&first.fingerprint(3)).unwrap();
        assert_eq!(v["seed"], 3);
        assert_eq!(v["spec"]["steps"], 10);
        assert_eq!(v["spec"]["algorithm"]["ac_bopah"]["profile"], "reference");
        let b = continuous_job_spec(a("ac-bopah"), &json!({"steps": 10, "centres": 10}), 100).unwrap();
        assert_ne!(
            first.fingerprint(3),
            b.fingerprint(3),
            "default and explicit centres differ"
        );
        assert_ne!(first.fingerprint(3), first.fingerprint(4));
        assert_eq!(first.fingerprint(3), first.clone().fingerprint(3));
    }

    #[test]
    fn bad_parameters_are_named() {
        let cases = [
            ("ac-bopah", json!({"steps": 0}), "steps"),
            ("ac-bopah", json!({"profile": "fast"}), "profile"),
            ("ac-bopah", json!({"alpha": 3}), "alpha"),
            ("klac", json!({"alpha": -1}), "alpha"),
            ("klac", json!({"centres": 3}), "centres"),
            ("bc", json!({"environment": "cartpole"}), "environment"),
            ("ac-bopah", json!({"validation_fraction": 1.0}), "validation_fraction"),
            ("ac-bopah", json!({"gamma": "x"}), "gamma"),
            (
                "ac-bopah-single",
                json!({"hypergradient_trajectories": 0}),
                "hypergradient_trajectories",
            ),
            ("bc", json!([1]), "params"),
        ];
        for (alg, params, field) in cases {
            let e = continuous_job_spec(a(alg), &params, 10).unwrap_err();
            assert_eq!(e.field, field, "{alg} {params}: {e}");
        }
        for (alg, params, field) in [
            ("bcq", json!({"phi": 0}), "phi"),
            ("bcq", json!({"mmd_sigma": 1}), "mmd_sigma"),
            ("bear", json!({"mmd_threshold": -0.1}), "mmd_threshold"),
            ("bear", json!({"phi": 0.1}), "phi"),
        ] {
            assert_eq!(continuous_job_spec(a(alg), &params, 10).unwrap_err().field, field);
        }
        assert_eq!(
            continuous_job_spec(a("bopah"), &Value::Null, 10).unwrap_err().kind,
            ParamErrorKind::UnsupportedKind
        );
        // One episode cannot be split.
        assert_eq!(
            continuous_job_spec(a("ac-bopah"), &Value::Null, 1).unwrap_err().field,
            "validation_fraction"
        );
    }
}
