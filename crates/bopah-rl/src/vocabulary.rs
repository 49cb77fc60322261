//! The words the algorithms' data formats and the service share: a dataset's kind and an
//! algorithm's name, each an enum whose spelling is written once, in [`word!`]. That one
//! spelling is what serde writes and reads, what the OpenAPI document lists (`utoipa::ToSchema`)
//! and what the command line takes and `--help` shows (`clap::ValueEnum`). The service declares
//! its own words (a job's status, the error codes) with the same macro, adding `sqlx::Type` so
//! that the database stores the same spelling; it stores these two through their `as_str` and
//! `TryFrom<String>`, since this crate knows no SQL.

/// A string that is none of an enum's spellings.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} '{given}' (expected one of {choices})")]
pub struct UnknownWord {
    pub what: &'static str,
    pub given: String,
    pub choices: String,
}

/// Declare a vocabulary enum: `Variant = "spelling"` for each variant. Start with `sqlx;` to
/// implement `sqlx::{Type, Encode, Decode}` as well, for every database whose text type carries
/// it (SQLite, PostgreSQL and sqlx's `Any`; resolved in the crate that invokes the macro).
#[macro_export]
macro_rules! word {
    (sqlx; $(#[$m:meta])* $what:literal, pub enum $name:ident { $($(#[$vm:meta])* $variant:ident = $text:literal),+ $(,)? }) => {
        $crate::word! {
            @emit
            $(#[$m])* $what, pub enum $name { $($(#[$vm])* $variant = $text),+ }
        }

        impl<DB: sqlx::Database> sqlx::Type<DB> for $name
        where
            String: sqlx::Type<DB>,
        {
            fn type_info() -> <DB as sqlx::Database>::TypeInfo {
                <String as sqlx::Type<DB>>::type_info()
            }
            fn compatible(ty: &<DB as sqlx::Database>::TypeInfo) -> bool {
                <String as sqlx::Type<DB>>::compatible(ty)
            }
        }

        impl<'q, DB: sqlx::Database> sqlx::Encode<'q, DB> for $name
        where
            &'q str: sqlx::Encode<'q, DB>,
        {
            fn encode_by_ref(
                &self,
                buf: &mut <DB as sqlx::Database>::ArgumentBuffer<'q>,
            ) -> Result<sqlx::encode::IsNull, sqlx::error::BoxDynError> {
                <&'q str as sqlx::Encode<'q, DB>>::encode(self.as_str(), buf)
            }
        }

        impl<'r, DB: sqlx::Database> sqlx::Decode<'r, DB> for $name
        where
            String: sqlx::Decode<'r, DB>,
        {
            fn decode(value: <DB as sqlx::Database>::ValueRef<'r>) -> Result<Self, sqlx::error::BoxDynError> {
                let text = <String as sqlx::Decode<'r, DB>>::decode(value)?;
                Ok(text.parse::<$name>()?)
            }
        }
    };
    ($(#[$m:meta])* $what:literal, pub enum $name:ident { $($(#[$vm:meta])* $variant:ident = $text:literal),+ $(,)? }) => {
        $crate::word! {
            @emit
            $(#[$m])* $what, pub enum $name { $($(#[$vm])* $variant = $text),+ }
        }
    };
    (@emit $(#[$m:meta])* $what:literal, pub enum $name:ident { $($(#[$vm:meta])* $variant:ident = $text:literal),+ }) => {
        $(#[$m])*
        #[derive(
            Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord,
            serde::Serialize, serde::Deserialize, utoipa::ToSchema, clap::ValueEnum,
        )]
        pub enum $name {
            $($(#[$vm])* #[serde(rename = $text)] #[value(name = $text)] #[schema(rename = $text)] $variant),+
        }

        impl $name {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The one spelling.
            pub fn as_str(self) -> &'static str {
                match self {
                    $($name::$variant => $text),+
                }
            }

            /// The spellings, comma-separated (for error messages).
            pub fn choices() -> String {
                Self::ALL.iter().map(|w| w.as_str()).collect::<Vec<_>>().join(", ")
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl std::str::FromStr for $name {
            type Err = $crate::vocabulary::UnknownWord;
            fn from_str(s: &str) -> Result<Self, $crate::vocabulary::UnknownWord> {
                Self::ALL.iter().copied().find(|w| w.as_str() == s).ok_or_else(|| $crate::vocabulary::UnknownWord {
                    what: $what,
                    given: s.to_string(),
                    choices: Self::choices(),
                })
            }
        }

        impl TryFrom<String> for $name {
            type Error = $crate::vocabulary::UnknownWord;
            fn try_from(s: String) -> Result<Self, $crate::vocabulary::UnknownWord> {
                s.parse()
            }
        }
    };
}

crate::word! {
    /// What a dataset holds, and so which algorithms take it and what a policy trained on it is.
    "dataset kind",
    pub enum DatasetKind {
        /// Integer states and actions (model-based BOPAH and the SPIBB benchmark's baselines).
        Tabular = "tabular",
        /// Real-valued observation and action vectors (AC-BOPAH and its baselines).
        Continuous = "continuous",
    }
}

crate::word! {
    /// Every algorithm a job can run, as the API and the command line name it.
    "algorithm",
    pub enum Algorithm {
        /// Model-based BOPAH (§5).
        Bopah = "bopah",
        /// The MLE model's optimal policy.
        BasicRl = "basic-rl",
        /// Reward-adjusted MDP.
        Ramdp = "ramdp",
        /// Robust MDP over an L1 ball of models.
        RobustMdp = "robust-mdp",
        /// SPIBB (Pi_b-SPIBB).
        Spibb = "spibb",
        /// Pi_<=b-SPIBB.
        SpibbLeq = "spibb-leq",
        /// AC-BOPAH with state-dependent alpha (§6).
        AcBopah = "ac-bopah",
        /// AC-BOPAH with one alpha.
        AcBopahSingle = "ac-bopah-single",
        /// KL-regularised actor-critic at a fixed alpha.
        Klac = "klac",
        /// Behaviour cloning.
        Bc = "bc",
        /// VAE behaviour cloning.
        VaeBc = "vae-bc",
        /// Batch-constrained Q-learning.
        Bcq = "bcq",
        /// BEAR-QL.
        Bear = "bear",
    }
}

impl Algorithm {
    /// The kind of dataset it trains on.
    pub fn kind(self) -> DatasetKind {
        use Algorithm::*;
        match self {
            Bopah | BasicRl | Ramdp | RobustMdp | Spibb | SpibbLeq => DatasetKind::Tabular,
            AcBopah | AcBopahSingle | Klac | Bc | VaeBc | Bcq | Bear => DatasetKind::Continuous,
        }
    }

    /// The algorithms of one kind.
    pub fn of_kind(kind: DatasetKind) -> impl Iterator<Item = Algorithm> {
        Self::ALL.iter().copied().filter(move |a| a.kind() == kind)
    }

    /// The spellings of one kind's algorithms, comma-separated.
    pub fn choices_of(kind: DatasetKind) -> String {
        Self::of_kind(kind).map(|a| a.as_str()).collect::<Vec<_>>().join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::ValueEnum;

    #[test]
    fn serde_and_clap_share_one_spelling() {
        for a in Algorithm::ALL {
            assert_eq!(serde_json::to_value(a).unwrap(), a.as_str());
            assert_eq!(serde_json::from_value::<Algorithm>(a.as_str().into()).unwrap(), *a);
            assert_eq!(a.to_possible_value().unwrap().get_name(), a.as_str());
            assert_eq!(a.as_str().parse::<Algorithm>().unwrap(), *a);
            assert_eq!(Algorithm::try_from(a.as_str().to_string()).unwrap(), *a);
        }
        assert_eq!(Algorithm::ALL.len(), 13);
        assert_eq!(Algorithm::of_kind(DatasetKind::Tabular).count(), 6);
        let e = "ppo".parse::<Algorithm>().unwrap_err();
        assert!(e.to_string().contains("bopah, basic-rl"), "{e}");
        for k in DatasetKind::ALL {
            assert_eq!(serde_json::to_value(k).unwrap(), k.as_str());
        }
    }
}
