//! `bopah bench ...` in a binary built without the `bench` feature: the arguments are taken as
//! they come and refused with a usage error that says how to build the benchmarks.

use clap::Args;

use super::CliError;

/// Whatever followed `bench`.
#[derive(Args, Debug)]
pub struct BenchCommand {
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, num_args = 0..)]
    args: Vec<String>,
}

/// Refuse: the benchmarks are not in this binary.
pub fn run(command: BenchCommand) -> Result<Option<serde_json::Value>, CliError> {
    let what = command
        .args
        .first()
        .map_or("bench".to_string(), |c| format!("bench {c}"));
    Err(CliError::Argument {
        field: "bench".into(),
        message: format!(
            "`{what}` needs a binary built with the `bench` feature: \
             cargo run --release --features bench -- bench ..."
        ),
    })
}
