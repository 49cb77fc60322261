//! Data in and out of the algorithms: the tabular problem file (the fixture's JSON format) and
//! uploaded logged transitions (JSON lines, CSV), with validation that names the offending field.

pub mod dataset;
pub mod problem;

pub use problem::{ProblemError, TabularProblemFile};
