//! Checkpoints: after every epoch the bundle, the optimizer's momentum, the run's state and its
//! curves (CSV and PNG) are written atomically into the run's folder, and a run resumes from
//! them.

use super::{io_err, optimizer, plot, EpochRecord, TrainConfig, TrainError, Trainer};
use crate::files::write_atomic;
use crate::models::ModelBundle;
use burn::optim::ModuleOptimizer;
use burn::prelude::*;
use burn::tensor::Bytes;
use serde::{Deserialize, Serialize};
use std::io::Write;

/// Epochs done, the curves so far and the config they were made with (`state.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(super) struct TrainState {
    pub(super) epochs_done: usize,
    pub(super) history: Vec<EpochRecord>,
    pub(super) config: TrainConfig,
}

impl Trainer<'_> {
    /// Writes the run's files after an epoch.
    pub(super) fn checkpoint(
        &self,
        bundle: &ModelBundle,
        optim: &ModuleOptimizer,
        state: &TrainState,
    ) -> Result<(), TrainError> {
        bundle.save(&self.file("checkpoint.bpk"))?;
        let bytes = optim
            .into_bytes()
            .map_err(|e| io_err(&self.file("optimizer.bpk"), format!("{e:?}")))?;
        let path = self.file("optimizer.bpk");
        write_atomic(&path, |w| w.write_all(&bytes)).map_err(|e| io_err(&path, e))?;
        let path = self.file("state.json");
        let json = serde_json::to_vec_pretty(state).map_err(|e| io_err(&path, e))?;
        write_atomic(&path, |w| w.write_all(&json)).map_err(|e| io_err(&path, e))?;
        let path = self.file("curves.csv");
        write_atomic(&path, |w| {
            writeln!(
                w,
                "epoch,learning_rate,train_loss,train_accuracy,val_loss,val_accuracy,seconds"
            )?;
            for r in &state.history {
                let opt = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.6}"));
                writeln!(
                    w,
                    "{},{},{:.6},{:.4},{},{},{:.1}",
                    r.epoch,
                    r.learning_rate,
                    r.train_loss,
                    r.train_accuracy,
                    opt(r.val_loss),
                    opt(r.val_accuracy),
                    r.seconds
                )?;
            }
            Ok(())
        })
        .map_err(|e| io_err(&path, e))?;
        let path = self.file("curves.png");
        match plot::plot_curves(&state.history, &path) {
            Ok(true) => {}
            Ok(false) => tracing::debug!("no font found: {} not drawn", path.display()),
            Err(e) => tracing::warn!("{}: {e}", path.display()),
        }
        Ok(())
    }

    /// The bundle, optimizer and state of the folder's last checkpoint.
    pub(super) fn resume_from(
        &self,
        device: &Device,
    ) -> Result<(ModelBundle, ModuleOptimizer, TrainState), TrainError> {
        let path = self.file("state.json");
        let err = |reason: String| TrainError::Resume {
            path: self.out.clone(),
            reason,
        };
        let text = std::fs::read_to_string(&path).map_err(|e| err(format!("state.json: {e}")))?;
        let state: TrainState =
            serde_json::from_str(&text).map_err(|e| err(format!("state.json: {e}")))?;
        if state.config != self.config {
            return Err(err(
                "the checkpoint was made with another training config".into()
            ));
        }
        let bundle = ModelBundle::load(
            &self.file("checkpoint.bpk"),
            Some(self.config.model.kind()),
            device,
        )?;
        let bytes = std::fs::read(self.file("optimizer.bpk"))
            .map_err(|e| err(format!("optimizer.bpk: {e}")))?;
        let optim = optimizer(&self.config)
            .from_bytes(Bytes::from_bytes_vec(bytes))
            .map_err(|e| err(format!("optimizer.bpk: {e:?}")))?;
        Ok((bundle, optim, state))
    }
}
