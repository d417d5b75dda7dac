//! `sacmrl bench ...`: benchmarks that print figures (medians of repeated runs).

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use clap::Subcommand;
use rand::{Rng, SeedableRng};
use sacmrl_sim::{BatchEnv, EnvConfig, FixedScenario, N_ACTIONS};
use sacmrl_train::BuildLearner as _;
use sacmrl_train::trainer::SharedScheduler;
use serde::Serialize;

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Simulator throughput on one thread: a full step (dynamics, collisions, observations,
    /// rewards, automatic resets) of a batch of episodes with random policy actions.
    Sim {
        /// Episodes stepped per call.
        #[arg(long, default_value_t = 64)]
        envs: usize,
        /// Policy vessels per episode (a ring crossing at the centre with three islands).
        #[arg(long, default_value_t = 3)]
        vessels: usize,
        /// Total measuring time, split over `--repeats` runs.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Learner throughput: agent-step samples per second for one update (all epochs) at the
    /// configured sizes, on a batch collected with the initial policy.
    ///
    /// Each repeat learns from data of the learner's current version (on-policy), unless
    /// `--lag` stamps it that many versions old: then the V-trace re-evaluation runs too.
    Learner {
        #[arg(long, default_value = "configs/train.toml")]
        config: std::path::PathBuf,
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// How many versions the batch's behaviour policy lags the learner.
        #[arg(long, default_value_t = 0)]
        lag: u64,
        /// Override `learner.device` (cpu, cuda, auto).
        #[arg(long)]
        device: Option<String>,
        /// Override `learner.torch_threads` (0: automatic).
        #[arg(long)]
        threads: Option<usize>,
        #[arg(long)]
        json: bool,
    },
    /// Trajectory transports on the same chunk stream: shared memory (iceoryx2) vs gRPC on
    /// loopback; MB/s, chunks/s, latency and the receiver's cost per chunk.
    Transport {
        #[arg(long, default_value = "configs/train.toml")]
        config: std::path::PathBuf,
        /// Distinct meta-rollouts in the stream.
        #[arg(long, default_value_t = 64)]
        meta_rollouts: usize,
        /// Times the stream is sent.
        #[arg(long, default_value_t = 10)]
        repeats: usize,
        #[arg(long)]
        json: bool,
    },
    /// The local cluster end to end: vessel-steps/s consumed by the learner with W workers.
    Cluster {
        #[arg(long, default_value = "configs/train.toml")]
        config: std::path::PathBuf,
        #[arg(long, default_value_t = 1)]
        workers: usize,
        /// shm or grpc.
        #[arg(long, default_value = "shm")]
        transport: String,
        #[arg(long, default_value_t = 10.0)]
        warmup_s: f64,
        #[arg(long, default_value_t = 30.0)]
        seconds: f64,
        #[arg(long)]
        json: bool,
    },
    /// Rollout throughput with pure-Rust inference: vessel-steps per second of one worker
    /// (batched environments + policy forward + trajectory recording), one thread.
    Rollout {
        #[arg(long, default_value = "configs/train.toml")]
        config: std::path::PathBuf,
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        #[arg(long)]
        json: bool,
    },
}

pub(crate) fn worker_for(
    config: &sacmrl_config::TrainConfig,
) -> Result<(
    sacmrl_rollout::RolloutWorker,
    SharedScheduler,
    sacmrl_learner::learner::Learner,
)> {
    let scheduler = config.build_scheduler()?;
    let max_vessels = scheduler.max_vessels();
    let mut supplier = SharedScheduler(std::sync::Arc::new(std::sync::Mutex::new(scheduler)));
    let learner = config.build_learner()?;
    let worker = sacmrl_rollout::RolloutWorker::new(
        config.worker.clone(),
        config.env.clone(),
        max_vessels,
        &learner.weights()?,
        config.seed,
        &mut supplier,
    )?;
    Ok((worker, supplier, learner))
}

#[derive(Debug, Serialize)]
struct SimBench {
    vessel_steps_per_sec: f64,
    runs_vessel_steps_per_sec: Vec<f64>,
    ns_per_vessel_step: f64,
    envs: usize,
    vessels: usize,
    obs_dim: usize,
    threads: usize,
    episodes_finished: u64,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Transport {
            config,
            meta_rollouts,
            repeats,
            json,
        } => crate::bench_net::transport(&config, meta_rollouts, repeats, json),
        BenchCommand::Cluster {
            config,
            workers,
            transport,
            warmup_s,
            seconds,
            json,
        } => crate::bench_net::cluster(&config, workers, &transport, warmup_s, seconds, json),
        BenchCommand::Learner {
            config,
            repeats,
            lag,
            device,
            threads,
            json,
        } => bench_learner(&config, repeats, lag, device, threads, json),
        BenchCommand::Rollout {
            config,
            seconds,
            json,
        } => bench_rollout(&config, seconds, json),
        BenchCommand::Sim {
            envs,
            vessels,
            seconds,
            repeats,
            json,
        } => bench_sim(envs, vessels, seconds, repeats, json),
    }
}

/// `bench learner`: the median update time over `repeats` updates of one batch.
fn bench_learner(
    config: &Path,
    repeats: usize,
    lag: u64,
    device: Option<String>,
    threads: Option<usize>,
    json: bool,
) -> Result<()> {
    let mut config = sacmrl_config::TrainConfig::load(config)?;
    if let Some(device) = device {
        config.learner.device = serde_json::from_value(serde_json::Value::String(device))
            .map_err(|e| anyhow::anyhow!("--device: {e} (cpu, cuda or auto)"))?;
    }
    if let Some(threads) = threads {
        config.learner.torch_threads = threads;
    }
    let (mut worker, mut supplier, mut learner) = worker_for(&config)?;
    let n = config.learner.meta_rollouts_per_update;
    let mut batch = Vec::new();
    while batch.len() < n {
        batch.extend(worker.step(&mut supplier)?);
    }
    batch.truncate(n);
    let samples: u64 = batch.iter().map(|m| m.agent_steps).sum();
    let mut secs = Vec::new();
    let mut phases = Vec::new();
    for _ in 0..repeats.max(1) {
        let version = learner.policy_version().saturating_sub(lag);
        for chunk in batch.iter_mut().flat_map(|m| &mut m.chunks) {
            chunk.policy_version = version;
        }
        let start = Instant::now();
        let stats = learner.update(&batch, 0.5)?;
        secs.push(start.elapsed().as_secs_f64());
        phases.push(stats.seconds);
    }
    // The phases of the update whose time is the median.
    phases.sort_by(|a, b| a.total.total_cmp(&b.total));
    let median_phases = phases[phases.len() / 2];
    let median_s = median(&mut secs);
    let report = serde_json::json!({
        "learner_samples_per_sec": samples as f64 / median_s,
        "update_seconds_median": median_s,
        "samples_per_update": samples,
        "meta_rollouts_per_update": n,
        "epochs": config.learner.epochs,
        "minibatch_chunks": config.learner.minibatch_chunks,
        "chunk_steps": config.worker.chunk_steps,
        "device": format!("{:?}", learner.device()),
        "torch_threads": sacmrl_learner::learner::torch_threads(),
        "lag": lag,
        "phase_seconds": median_phases,
    });
    if json {
        println!("{report}");
    } else {
        println!(
            "learner: {:.0} samples/s ({samples} agent steps, {:.2} s per update, median of {})",
            samples as f64 / median_s,
            median_s,
            secs.len()
        );
        let p = median_phases;
        println!(
            "  phases (s): prepare {:.3}, batch {:.3}, forward {:.3}, backward {:.3}, optimizer {:.3}",
            p.prepare, p.batch, p.forward, p.backward, p.optimizer
        );
    }
    Ok(())
}

/// `bench rollout`: one worker's vessel- and agent-steps per second for `seconds`.
fn bench_rollout(config: &Path, seconds: f64, json: bool) -> Result<()> {
    let config = sacmrl_config::TrainConfig::load(config)?;
    let (mut worker, mut supplier, _) = worker_for(&config)?;
    for _ in 0..20 {
        worker.step(&mut supplier)?;
    }
    let start = Instant::now();
    let (mut vessel_steps, mut agent_steps, mut metas) = (0u64, 0u64, 0u64);
    while start.elapsed().as_secs_f64() < seconds {
        for m in worker.step(&mut supplier)? {
            vessel_steps += m.vessel_steps;
            agent_steps += m.agent_steps;
            metas += 1;
        }
    }
    let t = start.elapsed().as_secs_f64();
    let report = serde_json::json!({
        "vessel_steps_per_sec": vessel_steps as f64 / t,
        "agent_steps_per_sec": agent_steps as f64 / t,
        "meta_rollouts": metas,
        "n_envs": config.worker.n_envs,
        "threads": 1,
    });
    if json {
        println!("{report}");
    } else {
        println!(
            "rollout: {:.0} vessel-steps/s, {:.0} agent-steps/s (one worker, {} envs)",
            vessel_steps as f64 / t,
            agent_steps as f64 / t,
            config.worker.n_envs
        );
    }
    Ok(())
}

/// `bench sim`: the simulator's vessel-steps per second on one thread, median of `repeats` runs.
fn bench_sim(envs: usize, vessels: usize, seconds: f64, repeats: usize, json: bool) -> Result<()> {
    let scenario = Arc::new(sacmrl_sim::fixtures::ring_crossing(vessels, 3000.0));
    let config = EnvConfig::default();
    let mut env = BatchEnv::new(config, envs, vessels, scenario.clone())?;
    let mut source = FixedScenario(scenario);
    let mut out = env.new_output();
    // Pre-drawn random actions so that the RNG is not part of the measurement.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let table: Vec<u8> = (0..envs * vessels * 1024)
        .map(|_| rng.random_range(0..N_ACTIONS as u8))
        .collect();
    let per_step = envs * vessels;
    let mut cursor = 0usize;
    let mut finished = 0u64;
    let mut step_once = |env: &mut BatchEnv, out: &mut sacmrl_sim::StepOutput| -> Result<()> {
        let actions = &table[cursor * per_step..(cursor + 1) * per_step];
        cursor = (cursor + 1) % 1024;
        env.step(actions, out, Some(&mut source))?;
        finished += out.finished.len() as u64;
        Ok(())
    };
    // Warm-up.
    for _ in 0..200 {
        step_once(&mut env, &mut out)?;
    }
    let repeats = repeats.max(1);
    let per_run = seconds / repeats as f64;
    let mut rates = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let start = Instant::now();
        let mut steps = 0u64;
        while start.elapsed().as_secs_f64() < per_run {
            for _ in 0..50 {
                step_once(&mut env, &mut out)?;
            }
            steps += 50;
        }
        rates.push((steps * per_step as u64) as f64 / start.elapsed().as_secs_f64());
    }
    let runs = rates.clone();
    let med = median(&mut rates);
    let report = SimBench {
        vessel_steps_per_sec: med,
        runs_vessel_steps_per_sec: runs,
        ns_per_vessel_step: 1e9 / med,
        envs,
        vessels,
        obs_dim: env.obs_dim(),
        threads: 1,
        episodes_finished: finished,
    };
    if json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "sim: {:.2} M vessel-steps/s median of {} runs ({:.1} ns per vessel-step; {} envs × {} vessels, obs_dim {})",
            med / 1e6,
            repeats,
            report.ns_per_vessel_step,
            envs,
            vessels,
            report.obs_dim
        );
    }
    Ok(())
}
