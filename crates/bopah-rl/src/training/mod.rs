//! What one training job computes, as pure functions of a dataset, its parameters and a seed:
//! [`tabular::run_tabular_job`] (the model per fold, the algorithm, the result's numbers) and
//! [`continuous::run_continuous_job`] (the split, the standardisation, the training loop with
//! its evaluations and checkpoints), and [`cautions::cautions`] (what a finished run warns
//! about). No I/O and no threads: the service's workers call them on a blocking thread, and the
//! benchmarks call them directly.

pub mod cautions;
pub mod continuous;
pub mod remaining_time;
pub mod tabular;
