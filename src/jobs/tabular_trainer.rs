//! The tabular engine behind the [`Trainer`] seam: [`run_tabular_job`] on the dataset, then the
//! policy file (`bopah.tabular-policy`) and the job's result.

use std::ops::ControlFlow;
use std::path::Path;

use super::result::JobResult;
use super::trainer::{Origin, PolicyShape, StoredPolicy, TrainError, TrainProgress, Trained, Trainer};
use crate::data::dataset::TabularDataset;
use crate::data::params::TabularJobSpec;
use crate::data::policy_file::{PolicyFile, POLICY_FORMAT};
use crate::training::tabular::{run_tabular_job, TabularReport};
use crate::vocabulary::DatasetKind;

/// A tabular job: the dataset and its validated spec.
pub struct TabularTrainer {
    pub dataset: TabularDataset,
    pub spec: TabularJobSpec,
}

impl Trainer for TabularTrainer {
    /// Tabular jobs run in seconds and take no checkpoints.
    fn train(
        self: Box<Self>,
        seed: u64,
        progress: &mut dyn FnMut(TrainProgress) -> ControlFlow<()>,
        _checkpoint: &Path,
        _stopping: &dyn Fn() -> bool,
    ) -> Result<Box<dyn Trained>, TrainError> {
        let mut report = |p: crate::rl::tabular::bopah::Progress| {
            progress(TrainProgress {
                step: p.iteration as u64,
                total: p.max_iterations as u64,
                message: format!(
                    "iteration {}/{}: validation return {:.6}, mean alpha {:.6}",
                    p.iteration, p.max_iterations, p.point.validation_return, p.point.alpha_mean
                ),
                eta_seconds: None,
            })
        };
        let report = run_tabular_job(&self.dataset, &self.spec, seed, &mut report).map_err(|_| TrainError::Canceled)?;
        Ok(Box::new(report))
    }
}

impl Trained for TabularReport {
    fn stored(&self, origin: &Origin) -> Result<StoredPolicy, serde_json::Error> {
        let file = PolicyFile {
            format: POLICY_FORMAT.into(),
            version: 1,
            provenance: origin.provenance.clone(),
            states: self.states,
            actions: self.actions,
            gamma: self.gamma,
            initial_state: self.initial_state,
            probabilities: self.policy.chunks(self.actions).map(<[f64]>::to_vec).collect(),
            alpha: self.alpha.as_ref().map(|(_, v)| v.clone()),
        };
        let p = &origin.provenance;
        let result = JobResult::new(&p.job_id, origin.algorithm, &p.id, self, origin.seconds);
        Ok(StoredPolicy {
            file: serde_json::to_vec_pretty(&file)?,
            result_json: serde_json::to_string(&result)?,
            shape: PolicyShape {
                kind: DatasetKind::Tabular,
                states: self.states as i64,
                actions: self.actions as i64,
                dims: None,
            },
        })
    }
}
