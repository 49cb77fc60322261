//! The policy file of a continuous-control job (`GET /v1/policies/{id}/download`): one
//! self-describing JSON document with the actor network (layer sizes and flat parameters, the
//! layout of [`crate::rl::continuous::mlp::Mlp`]), the observation standardisation and action
//! scale it expects, where it came from, and for AC-BOPAH the learned alpha: `xi`, the RBF
//! centres and bandwidth, and `alpha(s)` at every distinct state of the dataset; a candidate
//! ranking for BCQ and BEAR (their first Q head, BCQ's perturbation network) and for KLAC and
//! AC-BOPAH (the reward critic's Q heads).

use serde::{Deserialize, Serialize};

use super::policy_file::Provenance;
use crate::rl::continuous::mlp::Mlp;
use crate::rl::continuous::policy::{CandidateRanking, ContinuousPolicy, PolicyHead, RankingRule, Standardiser};

/// The `format` field of a continuous policy file.
pub const CONTINUOUS_POLICY_FORMAT: &str = "bopah.continuous-policy";

/// The actor network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ActorNetwork {
    /// `tanh-gaussian`: sizes `[observation_dim, hidden..., 2 * action_dim]`, outputs the
    /// pre-tanh means, then the raw log standard deviations (clamped to [-20, 2]).
    /// `vae-decoder` (VAE-BC): sizes `[observation_dim + latent_dim, hidden..., action_dim]`,
    /// input `[s, z]`, output the pre-tanh action. ReLU hidden layers either way.
    #[serde(default = "tanh_gaussian")]
    pub head: String,
    /// `vae-decoder` only.
    #[serde(default)]
    pub latent_dim: Option<usize>,
    pub sizes: Vec<usize>,
    /// Per layer: `W` (`in x out`, row-major), then `b`.
    pub params: Vec<f32>,
}

/// A ReLU MLP in the layout of the actor's `sizes` and `params`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct NetworkFile {
    pub sizes: Vec<usize>,
    pub params: Vec<f32>,
}

/// How a policy ranks candidate actions: draw `candidates` actions from the actor (BCQ: the VAE
/// decoder with clipped latents, each then moved to `clip(a + phi tanh(f(s, a)), -1, 1)` by
/// `perturbation`), return the one `critic` (and `more_critics`, by the mean) values highest.
/// `rule` says whether that is how the policy samples (`policy` for BCQ and BEAR) or the
/// `best-of-n` yardstick beside sampling from pi (`best-of-n` for KLAC and AC-BOPAH, ranked by
/// the mean of the reward critic's Q heads).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct RankingFile {
    /// `Q(s, a)`: sizes `[observation_dim + action_dim, hidden..., 1]`, input
    /// `[standardised s, a / max_action]`.
    pub critic: NetworkFile,
    /// Further Q heads of the same input; candidates are ranked by the mean of all.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub more_critics: Vec<NetworkFile>,
    /// `policy` (the default) or `best-of-n`.
    #[serde(default = "policy_rule")]
    pub rule: String,
    pub candidates: usize,
    /// BCQ's `f`: sizes `[observation_dim + action_dim, hidden..., action_dim]`.
    pub perturbation: Option<NetworkFile>,
    /// BCQ's `Phi`, in units of `max_action`.
    pub phi: Option<f32>,
}

impl NetworkFile {
    fn of(net: &Mlp) -> NetworkFile {
        NetworkFile {
            sizes: net.sizes.clone(),
            params: net.params.clone(),
        }
    }

    /// The network, if it has `inputs` inputs, `outputs` outputs and the parameters its sizes
    /// need.
    fn network(&self, inputs: usize, outputs: usize) -> Option<Mlp> {
        let s = &self.sizes;
        let expected: usize = s.windows(2).map(|w| w[0] * w[1] + w[1]).sum();
        (s.len() >= 2 && s[0] == inputs && s[s.len() - 1] == outputs && self.params.len() == expected).then(|| Mlp {
            sizes: s.clone(),
            params: self.params.clone(),
        })
    }
}

fn policy_rule() -> String {
    "policy".into()
}

impl RankingFile {
    pub fn of(ranking: &CandidateRanking) -> RankingFile {
        RankingFile {
            critic: NetworkFile::of(&ranking.critic),
            more_critics: ranking.more_critics.iter().map(NetworkFile::of).collect(),
            rule: match ranking.rule {
                RankingRule::PolicyOwn => policy_rule(),
                RankingRule::BestOfN => "best-of-n".into(),
            },
            candidates: ranking.candidates,
            perturbation: ranking.perturbation.as_ref().map(|(n, _)| NetworkFile::of(n)),
            phi: ranking.perturbation.as_ref().map(|(_, phi)| *phi),
        }
    }

    fn ranking(&self, od: usize, ad: usize) -> Option<CandidateRanking> {
        let perturbation = match (&self.perturbation, self.phi) {
            (None, None) => None,
            (Some(n), Some(phi)) if phi.is_finite() => Some((n.network(od + ad, ad)?, phi)),
            _ => return None,
        };
        if self.candidates == 0 {
            return None;
        }
        let rule = match self.rule.as_str() {
            "policy" => RankingRule::PolicyOwn,
            "best-of-n" => RankingRule::BestOfN,
            _ => return None,
        };
        Some(CandidateRanking {
            critic: self.critic.network(od + ad, 1)?,
            more_critics: self
                .more_critics
                .iter()
                .map(|c| c.network(od + ad, 1))
                .collect::<Option<_>>()?,
            candidates: self.candidates,
            perturbation,
            rule,
        })
    }
}

/// `alpha(s)` at the dataset's states.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct AlphaAtStates {
    /// Distinct observations (raw units), in dataset order.
    pub observations: Vec<Vec<f32>>,
    pub alpha: Vec<f64>,
}

/// The learned alpha of an AC-BOPAH or KLAC policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct LearnedAlphaFile {
    /// `rbf` (eq. 13 over the centres plus the remainder feature) or `global`.
    pub parameterisation: String,
    pub xi: Vec<f64>,
    /// RBF centres in standardised observation units (`rbf` only).
    pub centres: Vec<Vec<f64>>,
    pub bandwidth: Option<f64>,
    pub at_states: AlphaAtStates,
}

/// A continuous policy file (version 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ContinuousPolicyFile {
    /// Always `bopah.continuous-policy`.
    pub format: String,
    pub version: u32,
    #[serde(flatten)]
    pub provenance: Provenance,
    pub observation_dim: usize,
    pub action_dim: usize,
    /// Actions are `max_action * tanh(u)`.
    pub max_action: f32,
    pub observation_mean: Vec<f32>,
    pub observation_std: Vec<f32>,
    pub actor: ActorNetwork,
    pub alpha: Option<LearnedAlphaFile>,
    /// BCQ, BEAR (their acting rule), KLAC and AC-BOPAH (the best-of-n yardstick).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ranking: Option<RankingFile>,
}

fn tanh_gaussian() -> String {
    "tanh-gaussian".into()
}

impl ActorNetwork {
    /// The file form of a policy's network.
    pub fn of(policy: &ContinuousPolicy) -> ActorNetwork {
        let (head, latent_dim) = match policy.head {
            PolicyHead::TanhGaussian => ("tanh-gaussian", None),
            PolicyHead::VaeDecoder { latent_dim } => ("vae-decoder", Some(latent_dim)),
        };
        ActorNetwork {
            head: head.into(),
            latent_dim,
            sizes: policy.actor.sizes.clone(),
            params: policy.actor.params.clone(),
        }
    }
}

impl ContinuousPolicyFile {
    /// The servable policy; `None` if the shapes disagree.
    pub fn policy(&self) -> Option<ContinuousPolicy> {
        let sizes = &self.actor.sizes;
        let expected: usize = sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum();
        let (head, inputs, outputs) = match (self.actor.head.as_str(), self.actor.latent_dim) {
            ("tanh-gaussian", _) => (PolicyHead::TanhGaussian, self.observation_dim, 2 * self.action_dim),
            ("vae-decoder", Some(l)) => (
                PolicyHead::VaeDecoder { latent_dim: l },
                self.observation_dim + l,
                self.action_dim,
            ),
            _ => return None,
        };
        let ok = self.format == CONTINUOUS_POLICY_FORMAT
            && sizes.len() >= 2
            && sizes[0] == inputs
            && sizes[sizes.len() - 1] == outputs
            && self.actor.params.len() == expected
            && self.observation_mean.len() == self.observation_dim
            && self.observation_std.len() == self.observation_dim;
        let ranking = match &self.ranking {
            None => None,
            Some(r) => Some(r.ranking(self.observation_dim, self.action_dim)?),
        };
        ok.then(|| ContinuousPolicy {
            actor: Mlp {
                sizes: sizes.clone(),
                params: self.actor.params.clone(),
            },
            head,
            observations: Standardiser {
                mean: self.observation_mean.clone(),
                std: self.observation_std.clone(),
            },
            max_action: self.max_action,
            ranking,
        })
    }
}
