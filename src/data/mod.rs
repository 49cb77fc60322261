//! Data in and out of the algorithms: the tabular problem file (the fixture's JSON format),
//! uploaded logged transitions (JSON lines, CSV) and their summary statistics, job parameters,
//! and the policy file, each with validation that names the offending field.

pub mod dataset;
pub mod npz;
pub mod params;
pub mod policy_file;
pub mod problem;
pub mod summary;

pub use problem::{ProblemError, TabularProblemFile};
