//! The training thread: owns the tch learner, takes batches from the ingest queue, updates,
//! publishes each new policy version (gRPC watchers and shared memory) and checkpoints.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use tokio::sync::mpsc;

use sacmrl_learner::learner::Learner;
use sacmrl_rollout::MetaRollout;
use sacmrl_train::trainer::{
    Counters, Progress, batch_progress, checkpoint_dir, csv_row, load_learner_checkpoint,
    open_training_csv, write_checkpoint_with,
};
use sacmrl_train::{BuildLearner as _, TrainConfig};

use crate::state::{Ingested, Shared, Snapshot, TrainProgress};

/// The learner and counters of a fresh or resumed run.
pub struct Restored {
    pub learner: Learner,
    pub counters: Counters,
    pub resumed_from: Option<PathBuf>,
}

impl std::fmt::Debug for Restored {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Restored")
            .field("counters", &self.counters)
            .field("resumed_from", &self.resumed_from)
            .finish()
    }
}

/// Builds the learner; resumes from `out_dir`'s checkpoint when there is one.
pub fn restore(config: &TrainConfig, out_dir: &Path) -> anyhow::Result<Restored> {
    let mut learner = config.build_learner()?;
    let dir = checkpoint_dir(out_dir);
    if !dir.join("learner.ot").exists() {
        return Ok(Restored {
            learner,
            counters: Counters {
                seed: config.seed,
                ..Counters::default()
            },
            resumed_from: None,
        });
    }
    let saved = sacmrl_train::trainer::checkpoint_config(&dir)?;
    let (mut a, mut b) = (saved, config.clone());
    a.run.updates = 0;
    b.run.updates = 0;
    a.run.workers = 0;
    b.run.workers = 0;
    anyhow::ensure!(
        a == b,
        "the checkpoint in {} was written with a different config",
        dir.display()
    );
    let counters = load_learner_checkpoint(&dir, &mut learner)?;
    Ok(Restored {
        learner,
        counters,
        resumed_from: Some(dir),
    })
}

/// Runs updates until `config.run.updates` are done or the learner is stopping.
pub fn run(
    config: &TrainConfig,
    out_dir: &Path,
    restored: Restored,
    shared: Arc<Shared>,
    mut rx: mpsc::Receiver<Ingested>,
    handle: tokio::runtime::Handle,
    mut on_publish: impl FnMut(&Snapshot),
) -> anyhow::Result<()> {
    let Restored {
        mut learner,
        mut counters,
        ..
    } = restored;
    let mut csv = open_training_csv(out_dir)?;
    let total = config.run.updates;
    let n_batch = config.learner.meta_rollouts_per_update;
    let started = Instant::now();
    let start_steps = counters.vessel_steps;
    let mut pending: Vec<MetaRollout> = Vec::new();
    let (mut update_seconds, mut wait_seconds) = (0.0, 0.0);
    while counters.updates < total {
        let wait_started = Instant::now();
        while pending.len() < n_batch {
            if shared.stopping.load(Ordering::Relaxed) {
                return Ok(());
            }
            let got = handle.block_on(async {
                tokio::time::timeout(Duration::from_millis(200), rx.recv()).await
            });
            match got {
                Err(_) => continue,
                Ok(None) => return Ok(()),
                Ok(Some(ing)) => {
                    counters.vessel_steps += ing.rollout.vessel_steps;
                    if learner.is_stale(&ing.rollout) {
                        counters.stale_dropped += 1;
                        shared.metrics.stale_dropped.inc();
                    } else {
                        pending.push(ing.rollout);
                    }
                }
            }
        }
        wait_seconds += wait_started.elapsed().as_secs_f64();
        let update_started = Instant::now();
        let batch: Vec<MetaRollout> = pending.drain(..n_batch).collect();
        let stats = learner.update(&batch, counters.updates as f64 / total as f64)?;
        counters.updates += 1;
        let (episodes, collision_rate, success_rate) = batch_progress(&batch);
        counters.episodes += episodes;
        counters.agent_steps += batch.iter().map(|m| m.agent_steps).sum::<u64>();
        let weights = learner.weights()?;
        let snap = Arc::new(Snapshot::new(&weights, counters.updates)?);
        on_publish(&snap);
        shared.publish(snap);
        let this_update_seconds = update_started.elapsed().as_secs_f64();
        update_seconds += this_update_seconds;
        record_update_metrics(&shared.metrics, &stats, this_update_seconds);
        let elapsed = started.elapsed().as_secs_f64().max(1e-9);
        let progress = Progress {
            update: counters.updates,
            updates_total: total,
            policy_version: learner.policy_version(),
            episodes: counters.episodes,
            agent_steps: counters.agent_steps,
            vessel_steps: counters.vessel_steps,
            mean_return: stats.mean_return,
            collision_rate,
            success_rate,
            vessel_steps_per_sec: (counters.vessel_steps - start_steps) as f64 / elapsed,
            stale_dropped: counters.stale_dropped,
            cem_round: 0,
            stats: stats.clone(),
        };
        csv.write_all(csv_row(&progress).as_bytes())?;
        {
            let mut p = shared.progress.lock().expect("progress lock");
            *p = TrainProgress {
                updates: counters.updates,
                updates_total: total,
                finished: counters.updates >= total,
                mean_return: stats.mean_return,
                quantile: stats.quantile,
                cvar: stats.cvar,
                stale_dropped: counters.stale_dropped,
                update_seconds,
                wait_seconds,
            };
        }
        tracing::debug!(
            update = counters.updates,
            version = learner.policy_version(),
            "update done"
        );
        if counters
            .updates
            .is_multiple_of(config.run.checkpoint_every_updates)
            || counters.updates == total
        {
            write_checkpoint_with(out_dir, config, &learner, None, &counters)?;
            tracing::info!(
                update = counters.updates,
                version = learner.policy_version(),
                "checkpoint written"
            );
        }
    }
    let mut p = shared.progress.lock().expect("progress lock");
    p.finished = true;
    tracing::info!(updates = counters.updates, "training finished");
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
}
