//! The algorithms. Pure functions and types: no HTTP, SQL, threads or file I/O in here.

pub mod adam;
pub mod continuous;
pub mod envs;
pub mod fold_map;
pub mod linalg;
pub mod metrics;
pub mod off_policy;
pub mod profile;
pub mod sparse_lu;
pub mod tabular;
