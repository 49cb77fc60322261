//! Data in and out of the algorithms: the tabular problem file (the fixture's JSON format),
//! uploaded logged transitions (JSON lines, CSV) and their summary statistics, job parameters,
//! and the policy file, each with validation that names the offending field.

pub mod continuous;
pub mod continuous_params;
pub mod continuous_policy_file;
pub mod dataset;
pub mod episodes;
pub mod json_row;
pub mod limits;
pub mod npz;
pub mod onnx;
pub mod params;
pub mod policy_file;
pub mod problem;
pub mod summary;
pub mod upload;

pub use problem::{ProblemError, TabularProblemFile};

/// "a string", "an array", ... of a JSON value, for error messages.
pub fn json_kind(v: &serde_json::Value) -> &'static str {
    use serde_json::Value;
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}
