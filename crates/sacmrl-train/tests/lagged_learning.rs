//! Off-policy correction: the embedded default task (one policy vessel crossing a keep-course
//! target on a collision course) learned from meta-rollouts that a policy 2–3 versions behind
//! the learner collected, as a slow worker in a cluster delivers them. With V-trace targets and
//! PPO clipped against the behaviour policy (`learner.off_policy = "vtrace"`, the default) the
//! lagged run must learn the task at least as well as on-policy training at the same budget.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::{Arc, Mutex};

use sacmrl_config::TrainConfig;
use sacmrl_infer::PolicyWeights;
use sacmrl_rollout::{MetaRollout, RolloutWorker};
use sacmrl_train::trainer::SharedScheduler;
use sacmrl_train::{BuildLearner as _, EvalController, evaluate, generate_maps};

fn repo_root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .and_then(Path::parent)
        .expect("crates/<name> lives two levels down")
}

/// Trains `config` in lockstep for its budget; before collecting for update `u` the worker
/// is given the weights `lag(u)` versions older than the learner's (as many as exist).
/// Returns the final weights and the mean lag the learner saw.
fn train_lagged(config: &TrainConfig, lag: impl Fn(u64) -> u64) -> (PolicyWeights, f64) {
    let scheduler = Arc::new(Mutex::new(config.build_scheduler().unwrap()));
    let max_vessels = scheduler.lock().unwrap().max_vessels();
    let mut supplier = SharedScheduler(scheduler.clone());
    let mut learner = config.build_learner().unwrap();
    let mut history: VecDeque<PolicyWeights> = VecDeque::from([learner.weights().unwrap()]);
    let mut worker = RolloutWorker::new(
        config.worker.clone(),
        config.env.clone(),
        max_vessels,
        &history[0],
        config.seed,
        &mut supplier,
    )
    .unwrap();
    let n = config.learner.meta_rollouts_per_update;
    let updates = config.run.updates;
    let mut pending: VecDeque<MetaRollout> = VecDeque::new();
    let mut lag_sum = 0.0;
    for u in 0..updates {
        let behind = (lag(u) as usize).min(history.len() - 1);
        worker
            .set_policy(&history[history.len() - 1 - behind])
            .unwrap();
        while pending.len() < n {
            for m in worker.step(&mut supplier).unwrap() {
                // The drivers' hard limit (`max_policy_lag`) applies here too.
                if !learner.is_stale(&m) {
                    pending.push_back(m);
                }
            }
        }
        let batch: Vec<MetaRollout> = pending.drain(..n).collect();
        {
            let mut scheduler = scheduler.lock().unwrap();
            for m in &batch {
                scheduler.report(m.task_id, m.meta_return).unwrap();
            }
        }
        let stats = learner.update(&batch, u as f64 / updates as f64).unwrap();
        lag_sum += stats.policy_lag_mean;
        history.push_back(learner.weights().unwrap());
        if history.len() > 8 {
            history.pop_front();
        }
    }
    (learner.weights().unwrap(), lag_sum / updates as f64)
}

fn success(config: &TrainConfig, weights: PolicyWeights) -> f64 {
    let maps = generate_maps(
        &config.task.generator,
        &config.task.fixed_z,
        100,
        config.eval.seed,
        &config.env,
    )
    .unwrap();
    let policy = EvalController::Policy {
        weights: Box::new(weights),
        comm_range_m: config.worker.comm_range_m,
        selection: config.eval.action_selection,
    };
    let (report, _) = evaluate(&config.env, &maps, &policy, config.eval.seed).unwrap();
    eprintln!("{report:?}");
    report.success_rate
}

#[test]
fn vtrace_learns_from_data_two_to_three_versions_stale() {
    let config = TrainConfig::load(&repo_root().join("configs/train.toml")).unwrap();
    let (on_policy, on_lag) = train_lagged(&config, |_| 0);
    // The worker runs weights 1–2 versions behind; a meta-rollout that spans an update is a
    // version older still at its start, so the learner sees a lag of 2–3 (its oldest chunk).
    let (lagged, lagged_lag) = train_lagged(&config, |u| 1 + u % 2);
    let (on_policy, lagged) = (success(&config, on_policy), success(&config, lagged));
    eprintln!(
        "on-policy: success {on_policy} (mean lag {on_lag:.2}); lagged: success {lagged} (mean lag {lagged_lag:.2})"
    );
    // Lockstep collection: only meta-rollouts that span an update lag (by one version).
    assert!(on_lag <= 1.0, "the on-policy run saw lag {on_lag}");
    assert!(
        (2.0..=3.5).contains(&lagged_lag),
        "the lagged run must learn from data 2–3 versions old (mean lag {lagged_lag})"
    );
    assert!(lagged >= 0.9, "lagged V-trace success {lagged} < 0.9");
    // "As well": within the noise of 100 maps (a binomial standard error of about 3 points).
    assert!(
        lagged >= on_policy - 0.05,
        "lagged V-trace {lagged} is worse than on-policy {on_policy}"
    );
}
