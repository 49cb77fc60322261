//! The HTTP service end to end, against an in-process server on port 0 (and, for the kill
//! test, the real binary as a child process).

mod bad_input;
mod cluster;
mod continuous;
mod continuous_jobs;
mod conventions;
mod documented;
mod full_path;
mod helpers;
mod hostile;
mod lifecycle;
mod onnx;
mod openapi;
#[path = "../support/postgres.rs"]
mod postgres;
mod restart;
mod tenants;
