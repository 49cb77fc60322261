//! Data in and out of the algorithms: the tabular problem file (the fixture's JSON format) with
//! validation that names the offending field.

pub mod problem;

pub use problem::{ProblemError, TabularProblemFile};
