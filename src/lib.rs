//! bopah: offline reinforcement learning with BOPAH (Lee et al., ICML 2020).
//!
//! A short tour:
//! * [`rl`] holds the algorithms, with no I/O: [`rl::tabular`] (exact model-based BOPAH and its
//!   baselines), [`rl::envs`] (random MDPs), [`rl::metrics`].
//! * [`data`] parses and validates problem files and trajectory data.
//! * [`bench`] drives the paper's experiments (Figures 1 and 3) and the speed benchmarks.
//! * [`store`] (SQLite through sqlx, plus payload files), [`jobs`] (the queue and its workers)
//!   and [`api`] (axum routes, the one error type, OpenAPI) make the HTTP service that
//!   [`app`] starts with a [`config::ServeConfig`].
//! * [`cli`] is the command line; [`vocabulary`] the enums (status, kind, algorithm, error
//!   code) that the API, the database and the command line spell the same way.

// Index loops mirror the paper's sums over states and actions; iterator rewrites read worse.
#![allow(clippy::needless_range_loop)]

pub mod api;
pub mod app;
pub mod bench;
pub mod cli;
pub mod config;
pub mod data;
pub mod jobs;
pub mod rl;
pub mod store;
pub mod vocabulary;
