//! bopah: offline reinforcement learning with BOPAH (Lee et al., ICML 2020).
//!
//! A short tour:
//! * The algorithm crate `bopah-rl` (re-exported here as [`rl`], [`data`] and [`training`]) holds
//!   the algorithms, the data formats they read and what one job computes, with no I/O; it
//!   depends on no tokio, sqlx, axum or tracing.
//! * [`bench`] (cargo feature `bench`) drives the paper's experiments (Figures 1–3) and the speed
//!   benchmarks; only it links plotters, resvg and candle.
//! * [`store`] (SQLite through sqlx, plus payload files), [`jobs`] (the queue and its workers)
//!   and [`api`] (axum routes, the one error type, OpenAPI) make the HTTP service that
//!   [`app`] starts with a [`config::ServeConfig`].
//! * [`cli`] is the command line; [`vocabulary`] the enums (status, kind, algorithm, error
//!   code) that the API, the database and the command line spell the same way.

// Index loops mirror the paper's sums over states and actions; iterator rewrites read worse.
#![allow(clippy::needless_range_loop)]

pub mod api;
pub mod app;
pub mod auth;
#[cfg(feature = "bench")]
pub mod bench;
pub mod cli;
pub mod config;
pub mod http_client;
pub mod jobs;
pub mod store;
pub mod vocabulary;

pub use bopah_rl::{data, rl, training};
