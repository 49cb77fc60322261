//! Which recipe BOPAH follows where the paper and the authors' code differ, for the tabular
//! algorithm (§5) and for AC-BOPAH (§6) alike: `reference`, the authors' code (the default),
//! or `paper`, the paper as printed. What each changes is in the docs of
//! [`crate::rl::tabular::bopah`] and of the continuous job parameters.

/// The recipe.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize, clap::ValueEnum, utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Profile {
    /// The authors' code.
    Reference,
    /// The paper as printed.
    Paper,
}

impl std::str::FromStr for Profile {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "reference" => Ok(Profile::Reference),
            "paper" => Ok(Profile::Paper),
            other => Err(format!("unknown profile '{other}' (expected reference or paper)")),
        }
    }
}
