//! bopah-rl: the algorithms of BOPAH (Lee et al., ICML 2020) and the data formats they read,
//! with no knowledge of HTTP, SQL, async runtimes or logging (this crate depends on no tokio,
//! sqlx, axum or tracing; the compiler keeps it so).
//!
//! * [`rl`]: the algorithms, pure functions and types: [`rl::tabular`] (exact model-based BOPAH,
//!   §5, and the SPIBB benchmark's baselines), [`rl::continuous`] (AC-BOPAH, §6, KLAC and the
//!   continuous baselines), [`rl::envs`] (random MDPs, Pendulum), [`rl::off_policy`],
//!   [`rl::metrics`], [`rl::adam`].
//! * [`data`]: problem files, uploaded logged transitions (JSON lines, CSV, NPZ), their summaries,
//!   job parameters and policy files, each validated with errors that name the offending field.
//! * [`training`]: what one job computes from a dataset and its parameters (the paper's protocol
//!   around the algorithms), with a progress callback that also carries cancellation.
//! * [`vocabulary`]: the words (dataset kind, algorithm) that the service spells the same way.

// Index loops mirror the paper's sums over states and actions; iterator rewrites read worse.
#![allow(clippy::needless_range_loop)]

pub mod data;
pub mod rl;
pub mod training;
pub mod vocabulary;

#[cfg(test)]
mod tests {
    /// The layering holds by construction: this crate's manifest names none of the service's
    /// runtime crates, so no code here can use them.
    #[test]
    fn the_algorithm_crate_depends_on_no_service_runtime() {
        let manifest = include_str!("../Cargo.toml");
        let dependencies = manifest
            .split("[dependencies]")
            .nth(1)
            .expect("a [dependencies] table")
            .split("\n[")
            .next()
            .unwrap();
        let names: Vec<&str> = dependencies
            .lines()
            .filter_map(|l| l.split('=').next().map(str::trim))
            .filter(|n| !n.is_empty() && !n.starts_with('#'))
            .collect();
        assert!(names.contains(&"serde"), "{names:?}");
        for forbidden in [
            "tokio",
            "sqlx",
            "axum",
            "tracing",
            "hyper",
            "tower",
            "plotters",
            "resvg",
            "candle-core",
        ] {
            assert!(!names.contains(&forbidden), "bopah-rl depends on {forbidden}");
        }
    }
}
