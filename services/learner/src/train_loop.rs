//! The training thread: owns the tch learner and runs the one update driver of the project
//! (`sacmrl_train::driver::drive`, shared with `sacmrl train --in-process`) over this
//! service's roles: the ingest queue as its meta-rollout source, the snapshot publisher (gRPC
//! watchers and shared memory) as its weights sink, the scheduler's `GetState` for the CEM
//! round of each `training.csv` row, and the status and metrics as its progress sink.
//! Checkpoints, figures and resume rules are the driver's (`sacmrl_train::checkpoint`).

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use tokio::sync::mpsc;

use sacmrl_config::TrainConfig;
use sacmrl_infer::PolicyWeights;
use sacmrl_proto::v1;
use sacmrl_rollout::MetaRollout;
use sacmrl_scheduler::SchedulerState;
use sacmrl_train::TrainError;
use sacmrl_train::checkpoint::{Manifest, Resume};
use sacmrl_train::driver::{
    DriverIo, MetaRolloutSource, Progress, ProgressSink, SchedulerLink, WeightsSink, drive,
};

use crate::state::{Ingested, Shared, Snapshot, TrainProgress};

pub use sacmrl_train::checkpoint::Restored;

/// Builds the learner; resumes from `out_dir`'s checkpoint when there is one (the config must
/// equal the checkpoint's apart from `run.updates` and `run.workers`).
pub fn restore(config: &TrainConfig, out_dir: &Path) -> anyhow::Result<Restored> {
    Ok(sacmrl_train::checkpoint::restore(
        config,
        out_dir,
        Resume::IfPresent,
    )?)
}

/// The ingest queue, until it closes or the learner is stopping.
struct Ingest<'a> {
    shared: &'a Shared,
    rx: mpsc::Receiver<Ingested>,
    handle: tokio::runtime::Handle,
}

impl MetaRolloutSource for Ingest<'_> {
    fn next_rollouts(&mut self) -> Result<Option<Vec<MetaRollout>>, TrainError> {
        loop {
            if self.shared.stopping.load(Ordering::Relaxed) {
                return Ok(None);
            }
            let got = self.handle.block_on(async {
                tokio::time::timeout(Duration::from_millis(200), self.rx.recv()).await
            });
            match got {
                Err(_) => continue,
                Ok(None) => return Ok(None),
                Ok(Some(ing)) => return Ok(Some(vec![ing.rollout])),
            }
        }
    }
}

/// Each new version: a snapshot for `on_publish` (shared memory) and for gRPC watchers,
/// `GetPolicy` and `Act`.
struct Publisher<'a, F> {
    shared: &'a Shared,
    on_publish: F,
}

impl<F: FnMut(&Snapshot)> WeightsSink for Publisher<'_, F> {
    fn publish(&mut self, weights: PolicyWeights, updates: u64) -> Result<(), TrainError> {
        let snap = Arc::new(
            Snapshot::new(&weights, updates).map_err(|e| TrainError::Publish(format!("{e:#}")))?,
        );
        (self.on_publish)(&snap);
        self.shared.publish(snap);
        Ok(())
    }
}

/// The scheduler service, asked for its CEM round after each update; it keeps its own state
/// (its state file), so checkpoints here hold none.
struct RemoteScheduler<'a> {
    shared: &'a Shared,
    handle: tokio::runtime::Handle,
    /// The last round the scheduler reported (kept while it does not answer).
    round: u64,
    warned: bool,
}

impl SchedulerLink for RemoteScheduler<'_> {
    fn cem_round(&mut self) -> u64 {
        let mut client = self.shared.scheduler.clone();
        let got = self.handle.block_on(async {
            tokio::time::timeout(
                Duration::from_secs(1),
                client.get_state(v1::GetStateRequest {}),
            )
            .await
        });
        match got {
            Ok(Ok(reply)) => {
                self.round = reply.into_inner().round;
                self.warned = false;
            }
            Ok(Err(status)) if !self.warned => {
                self.warned = true;
                tracing::warn!(
                    "asking the scheduler for its CEM round: {}; training.csv repeats round {}",
                    status.message(),
                    self.round
                );
            }
            Err(_) if !self.warned => {
                self.warned = true;
                tracing::warn!(
                    "the scheduler did not say its CEM round within 1 s; training.csv repeats \
                     round {}",
                    self.round
                );
            }
            _ => {}
        }
        self.round
    }

    fn state(&mut self) -> Option<SchedulerState> {
        None
    }
}

/// The learner's status (`GetStatus`) and metrics, kept per update.
struct Status<'a> {
    shared: &'a Shared,
}

/// Test hook: the training thread panics after this many updates of the run, so that fault
/// tests can see what a failed training thread does to the process (health, exit code).
pub const PANIC_AFTER_UPDATES_ENV: &str = "SACMRL_TEST_PANIC_AFTER_UPDATES";

impl ProgressSink for Status<'_> {
    fn on_update(&mut self, p: &Progress) {
        if std::env::var(PANIC_AFTER_UPDATES_ENV)
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
            .is_some_and(|n| p.update >= n)
        {
            panic!(
                "test hook {PANIC_AFTER_UPDATES_ENV}: panicking after update {}",
                p.update
            );
        }
        record_update_metrics(&self.shared.metrics, &p.stats, p.update_seconds);
        *self.shared.progress.lock().expect("progress lock") = TrainProgress {
            updates: p.update,
            updates_total: p.updates_total,
            // Set once the final checkpoint and figures are written (see `run`).
            finished: false,
            mean_return: p.stats.mean_return,
            quantile: p.stats.quantile,
            cvar: p.stats.cvar,
            stale_dropped: p.stale_dropped,
            update_seconds: p.total_update_seconds,
            wait_seconds: p.total_wait_seconds,
        };
    }

    fn on_stale(&mut self, _dropped: u64) {
        self.shared.metrics.stale_dropped.inc();
    }

    fn on_non_finite(&mut self, _in_a_row: u32) {
        self.shared.metrics.non_finite_updates.inc();
    }

    fn on_checkpoint_failed(&mut self, _error: &TrainError) {
        self.shared.metrics.checkpoint_failures.inc();
    }

    fn on_checkpoint(&mut self, dir: &Path, manifest: &Manifest) {
        tracing::info!(
            update = manifest.counters.updates,
            version = manifest.policy_version,
            cem_round = manifest.cem_round,
            "checkpoint written to {}",
            dir.display()
        );
    }
}

/// Runs updates until `config.run.updates` are done or the learner is stopping (then what is
/// not yet checkpointed is).
pub fn run(
    config: &TrainConfig,
    out_dir: &Path,
    restored: Restored,
    shared: Arc<Shared>,
    rx: mpsc::Receiver<Ingested>,
    handle: tokio::runtime::Handle,
    on_publish: impl FnMut(&Snapshot),
) -> anyhow::Result<()> {
    let Restored {
        mut learner,
        manifest,
        ..
    } = restored;
    let round = manifest.cem_round;
    let driven = drive(
        config,
        out_dir,
        &mut learner,
        manifest,
        DriverIo {
            source: &mut Ingest {
                shared: &shared,
                rx,
                handle: handle.clone(),
            },
            weights: &mut Publisher {
                shared: &shared,
                on_publish,
            },
            scheduler: &mut RemoteScheduler {
                shared: &shared,
                handle,
                round,
                warned: false,
            },
            progress: &mut Status { shared: &shared },
        },
    )?;
    let updates = driven.manifest.counters.updates;
    if driven.finished {
        shared.progress.lock().expect("progress lock").finished = true;
        tracing::info!(updates, "training finished");
    } else {
        tracing::info!(
            updates,
            "training stopped; the checkpoint holds every update"
        );
    }
    Ok(())
}

/// The metrics of one update: its losses and return statistics as gauges, the counters.
fn record_update_metrics(
    m: &sacmrl_metrics::LearnerMetrics,
    stats: &sacmrl_learner::learner::UpdateStats,
    seconds: f64,
) {
    m.updates.inc();
    m.update_seconds.inc_by(seconds.max(0.0));
    for (kind, v) in [
        ("policy", stats.policy_loss),
        ("value", stats.value_loss),
        ("entropy", stats.entropy),
        ("sgmra", stats.sgmra_loss),
        ("gate", stats.gate_loss),
    ] {
        m.loss.with_label_values(&[kind]).set(v);
    }
    m.return_quantile.set(stats.quantile);
    m.return_cvar.set(stats.cvar);
    m.return_mean.set(stats.mean_return);
    m.cvar_alpha.set(stats.alpha);
    m.update_policy_lag.set(stats.policy_lag_mean);
    m.update_lagged_ratio.set(stats.lagged_share);
    m.importance_weight_mean.set(stats.is_weight_mean);
    m.importance_weight_max.set(stats.is_weight_max);
    m.importance_weight_truncated_ratio
        .set(stats.is_weight_truncated_share);
}
