//! The scheduler role: it hosts the task distribution D_φ (TSHR, `sacmrl-tshr`) over the free
//! dimensions of a scenario generator's z, turns draws into tasks (id, z, scenario, importance
//! weight), keeps the leases of the tasks in flight and takes their outcomes keyed by task id.
//!
//! Design decisions:
//! - Synchronous and clock-free: deadlines are passed in as `u64` milliseconds by the caller,
//!   so the in-process trainer, the gRPC service and tests drive it alike.
//! - Dimensions of z can be fixed by name (`fixed_z`): TSHR then runs over the free dimensions
//!   only, so importance weights stay exact (a fixed dimension has no proposal to correct for).
//! - A task's scenario seed is derived from the run seed and the task id, so a task is the same
//!   scenario wherever and whenever it runs (a re-issued lease replays the same scenario).
//! - A lease belongs to the worker id that took it ([`Scheduler::lease_next_for`],
//!   [`Scheduler::owner`]); the service refuses reports and abandons from anyone else. An
//!   empty owner (the in-process trainer, state files written before owners existed) is
//!   nobody's: anyone may report it.
//! - Lease bookkeeping is O(log n): leases by task id, an index ordered by (deadline, task id)
//!   for the next expired lease, and a count per owner. [`LeaseLimits`] caps the leases
//!   outstanding in total and per owner ([`SchedulerError::LeaseLimit`]).
//!
//! Non-goals: transport, persistence files (the state is serde; services write it), metrics.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use sacmrl_sim::generators::{self, ScenarioGenerator};
use sacmrl_sim::{EnvConfig, Scenario, SimError};
use sacmrl_tshr::{ReportOutcome, TaskId, TshrConfig, TshrError, TshrSampler, TshrState};

/// Errors of the scheduler role.
#[derive(Debug, thiserror::Error)]
pub enum SchedulerError {
    /// The generator: an unknown name, or a z it cannot turn into a valid scenario.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The TSHR sampler: its config, a non-finite score, a report it does not know.
    #[error(transparent)]
    Tshr(#[from] TshrError),
    /// A `[task]` or `[sampler]` setting the scheduler cannot use (`episodes_per_task`, a
    /// `fixed_z` name or value, the sampler's dimensions or table).
    #[error("task config field `{field}`: {message}")]
    Config { field: String, message: String },
    /// A report or abandon for a task without a lease.
    #[error("task {task_id} is not leased (unknown, already reported or forgotten)")]
    NotLeased { task_id: u64 },
    /// A lease cap ([`LeaseLimits`]) would be exceeded; nothing was leased.
    #[error("{0}")]
    LeaseLimit(String),
    /// A saved state that contradicts itself (refused by [`Scheduler::restore`]).
    #[error("the saved scheduler state contradicts itself: {0}")]
    InvalidState(String),
}

/// Where tasks come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    /// A generator of `sacmrl_sim::generators` (`water-area-a`, `high-risk`, `long-range`,
    /// `mixed`).
    pub generator: String,
    /// K: episodes per meta-rollout on the same task (the recurrent state carries across them).
    /// Default 2.
    #[serde(default = "default_episodes_per_task")]
    pub episodes_per_task: u32,
    /// Dimensions of z held fixed, by name (see `sacmrl scenario generators`), values in \[0,1\].
    #[serde(default)]
    pub fixed_z: BTreeMap<String, f64>,
    /// The controller of the generator's scripted vessels that steer (`goal-seeking`, the
    /// default, or `vo`; `keep-course` also for `high-risk`): see
    /// `sacmrl_sim::generators::configured`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scripted_controller: Option<sacmrl_sim::Controller>,
}

impl TaskConfig {
    /// The configured generator.
    pub fn generator(&self) -> Result<Box<dyn ScenarioGenerator>, SimError> {
        generators::configured(&self.generator, self.scripted_controller)
    }
}

fn default_episodes_per_task() -> u32 {
    2
}

/// A task handed to a worker: what to run and how to weight it.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskSpec {
    pub task_id: u64,
    /// The full z (fixed dimensions included).
    pub z: Vec<f64>,
    /// p_φ0(z) / q(z) of the free dimensions, fixed when the task was drawn.
    pub importance_weight: f64,
    pub from_nominal: bool,
    /// The CEM round the task was drawn in.
    pub round: u64,
    pub scenario: Arc<Scenario>,
    /// K of the meta-rollout.
    pub episodes: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Lease {
    task_id: u64,
    deadline_ms: u64,
    /// The worker id that holds the lease; empty: nobody's (see the module docs).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    worker: String,
}

/// Caps on outstanding leases (expired ones included until they are re-issued or reported).
/// The service sets them from its command line (defaults and reasons in
/// `sacmrl_proto::limits`); [`Scheduler::new`] starts unlimited.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LeaseLimits {
    /// Most leases outstanding at once.
    pub max_outstanding: usize,
    /// Most leases one worker id holds at once.
    pub max_per_worker: usize,
}

impl LeaseLimits {
    /// No caps.
    pub const UNLIMITED: Self = Self {
        max_outstanding: usize::MAX,
        max_per_worker: usize::MAX,
    };
}

/// The leases, indexed three ways: by task id, by (deadline, task id), and counted per owner.
#[derive(Debug, Default)]
struct LeaseBook {
    by_id: BTreeMap<u64, Lease>,
    by_deadline: BTreeSet<(u64, u64)>,
    per_worker: HashMap<String, usize>,
}

impl LeaseBook {
    fn len(&self) -> usize {
        self.by_id.len()
    }

    fn get(&self, id: u64) -> Option<&Lease> {
        self.by_id.get(&id)
    }

    fn held_by(&self, worker: &str) -> usize {
        self.per_worker.get(worker).copied().unwrap_or(0)
    }

    /// Inserts or replaces the lease of `l.task_id`; returns whether it replaced one.
    fn insert(&mut self, l: Lease) -> bool {
        let replaced = self.remove(l.task_id).is_some();
        self.by_deadline.insert((l.deadline_ms, l.task_id));
        *self.per_worker.entry(l.worker.clone()).or_insert(0) += 1;
        self.by_id.insert(l.task_id, l);
        replaced
    }

    fn remove(&mut self, id: u64) -> Option<Lease> {
        let l = self.by_id.remove(&id)?;
        self.by_deadline.remove(&(l.deadline_ms, id));
        if let Some(n) = self.per_worker.get_mut(&l.worker) {
            *n -= 1;
            if *n == 0 {
                self.per_worker.remove(&l.worker);
            }
        }
        Some(l)
    }

    /// The lease with the earliest deadline at or before `now_ms` (ties: lowest task id).
    fn first_expired(&self, now_ms: u64) -> Option<&Lease> {
        let &(deadline, id) = self.by_deadline.first()?;
        (deadline <= now_ms).then(|| &self.by_id[&id])
    }
}

/// Serialisable state of the scheduler (the sampler and the leases).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SchedulerState {
    pub sampler: TshrState,
    leases: Vec<Lease>,
    pub completed: u64,
    pub expired: u64,
    #[serde(default)]
    pub issued: u64,
    #[serde(default)]
    pub abandoned: u64,
}

/// Counters for status and metrics.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SchedulerStats {
    pub round: u64,
    pub phi: Vec<f64>,
    pub free_dims: Vec<String>,
    pub outstanding: usize,
    pub issued: u64,
    pub completed: u64,
    pub expired: u64,
    pub abandoned: u64,
}

/// The scheduler role.
pub struct Scheduler {
    config: TaskConfig,
    env: EnvConfig,
    generator: Box<dyn ScenarioGenerator>,
    /// For each z dimension: `Some(v)` when fixed.
    fixed: Vec<Option<f64>>,
    sampler: TshrSampler,
    seed: u64,
    leases: LeaseBook,
    limits: LeaseLimits,
    issued: u64,
    completed: u64,
    expired: u64,
    abandoned: u64,
}

impl std::fmt::Debug for Scheduler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scheduler")
            .field("generator", &self.generator.name())
            .field("round", &self.sampler.round())
            .field("leases", &self.leases.len())
            .finish()
    }
}

impl Scheduler {
    /// `sampler` is the `[sampler]` table of a training config without `dims` (filled in here
    /// from the generator's free dimensions).
    pub fn new(
        config: TaskConfig,
        sampler: &toml::Table,
        env: EnvConfig,
        seed: u64,
    ) -> Result<Self, SchedulerError> {
        let generator = config.generator()?;
        if config.episodes_per_task == 0 {
            return Err(SchedulerError::Config {
                field: "episodes_per_task".into(),
                message: "must be ≥ 1".into(),
            });
        }
        let dims = generator.dims();
        let mut fixed = vec![None; dims.len()];
        for (name, &value) in &config.fixed_z {
            let Some(i) = dims.iter().position(|d| d.name == name) else {
                return Err(SchedulerError::Config {
                    field: format!("fixed_z.{name}"),
                    message: format!(
                        "generator `{}` has no dimension `{name}` (dimensions: {})",
                        config.generator,
                        dims.iter().map(|d| d.name).collect::<Vec<_>>().join(", ")
                    ),
                });
            };
            if !(0.0..=1.0).contains(&value) {
                return Err(SchedulerError::Config {
                    field: format!("fixed_z.{name}"),
                    message: format!("{value} is outside [0, 1]"),
                });
            }
            fixed[i] = Some(value);
        }
        let free = fixed.iter().filter(|f| f.is_none()).count().max(1);
        let mut table = sampler.clone();
        if table.contains_key("dims") {
            return Err(SchedulerError::Config {
                field: "sampler.dims".into(),
                message: "is set from the generator's free dimensions; remove it".into(),
            });
        }
        table.insert("dims".into(), toml::Value::Integer(free as i64));
        let tshr_config: TshrConfig =
            table
                .try_into()
                .map_err(|e: toml::de::Error| SchedulerError::Config {
                    field: "sampler".into(),
                    message: e.to_string(),
                })?;
        let sampler = TshrSampler::new(tshr_config, seed)?;
        Ok(Self {
            config,
            env,
            generator,
            fixed,
            sampler,
            seed,
            leases: LeaseBook::default(),
            limits: LeaseLimits::UNLIMITED,
            issued: 0,
            completed: 0,
            expired: 0,
            abandoned: 0,
        })
    }

    pub fn generator(&self) -> &dyn ScenarioGenerator {
        self.generator.as_ref()
    }

    /// The most vessels any task can have (for sizing worker batches).
    pub fn max_vessels(&self) -> usize {
        self.generator.max_vessels()
    }

    fn full_z(&self, free_z: &[f64]) -> Vec<f64> {
        let mut it = free_z.iter();
        self.fixed
            .iter()
            .map(|f| f.unwrap_or_else(|| *it.next().unwrap_or(&0.5)))
            .collect()
    }

    fn spec(&self, task: &sacmrl_tshr::Task) -> Result<TaskSpec, SchedulerError> {
        let z = self.full_z(&task.z);
        let scenario = self.generator.generate(
            &z,
            sacmrl_sim::seed::mix_seed(self.seed, task.id.0),
            &self.env,
        )?;
        Ok(TaskSpec {
            task_id: task.id.0,
            z,
            importance_weight: task.importance_weight,
            from_nominal: task.from_nominal,
            round: task.round,
            scenario: Arc::new(scenario),
            episodes: self.config.episodes_per_task,
        })
    }

    /// Sets the caps on outstanding leases (checked by [`Scheduler::lease_next_for`]).
    pub fn set_lease_limits(&mut self, limits: LeaseLimits) {
        self.limits = limits;
    }

    /// Draws a new task and leases it until `deadline_ms`, to nobody (no caps checked).
    pub fn lease(&mut self, deadline_ms: u64) -> Result<TaskSpec, SchedulerError> {
        self.draw_for("", deadline_ms)
    }

    fn draw_for(&mut self, worker: &str, deadline_ms: u64) -> Result<TaskSpec, SchedulerError> {
        let task = self.sampler.draw_task();
        let spec = self.spec(&task)?;
        self.leases.insert(Lease {
            task_id: task.id.0,
            deadline_ms,
            worker: worker.to_string(),
        });
        self.issued += 1;
        Ok(spec)
    }

    /// [`Scheduler::lease_next_for`] for nobody.
    pub fn lease_next(
        &mut self,
        now_ms: u64,
        deadline_ms: u64,
    ) -> Result<TaskSpec, SchedulerError> {
        self.lease_next_for("", now_ms, deadline_ms)
    }

    /// The next task for `worker` at `now_ms`: a lease whose deadline passed (re-issued: same
    /// task id, scenario and weight; counted as expired; now `worker`'s) if there is one, else
    /// a new draw. Either way leased until `deadline_ms`. O(log n).
    ///
    /// Refused with [`SchedulerError::LeaseLimit`] (nothing changes) when `worker` already
    /// holds `max_per_worker` leases (unless the re-issued lease was its own already), or when
    /// a new draw would make more than `max_outstanding`.
    pub fn lease_next_for(
        &mut self,
        worker: &str,
        now_ms: u64,
        deadline_ms: u64,
    ) -> Result<TaskSpec, SchedulerError> {
        let expired = self
            .leases
            .first_expired(now_ms)
            .map(|l| (l.task_id, l.worker == worker));
        let per_worker_full = self.leases.held_by(worker) >= self.limits.max_per_worker;
        let Some((id, own)) = expired else {
            if self.leases.len() >= self.limits.max_outstanding {
                return Err(SchedulerError::LeaseLimit(format!(
                    "{} leases are outstanding, the scheduler's limit (--max-leases): report or \
                     abandon leases, or try again when some expire",
                    self.leases.len()
                )));
            }
            if per_worker_full {
                return Err(self.per_worker_error(worker));
            }
            return self.draw_for(worker, deadline_ms);
        };
        if per_worker_full && !own {
            return Err(self.per_worker_error(worker));
        }
        let task = self
            .sampler
            .outstanding_task(TaskId(id))
            .ok_or(SchedulerError::NotLeased { task_id: id })?;
        let spec = self.spec(&task)?;
        self.leases.insert(Lease {
            task_id: id,
            deadline_ms,
            worker: worker.to_string(),
        });
        self.expired += 1;
        Ok(spec)
    }

    fn per_worker_error(&self, worker: &str) -> SchedulerError {
        SchedulerError::LeaseLimit(format!(
            "this worker holds {} leases, the limit per worker (--max-leases-per-worker): \
             report or abandon some first",
            self.leases.held_by(worker)
        ))
    }

    /// Gives a lease back before its deadline: the task is re-issued by the next
    /// [`Scheduler::lease_next`]. Returns whether the task was leased.
    pub fn abandon(&mut self, task_id: u64) -> bool {
        match self.leases.get(task_id).cloned() {
            Some(l) => {
                self.leases.insert(Lease {
                    deadline_ms: 0,
                    ..l
                });
                self.abandoned += 1;
                true
            }
            None => false,
        }
    }

    /// The worker id holding the lease of `task_id` (`Some("")`: nobody's), or `None` when
    /// it is not leased.
    pub fn owner(&self, task_id: u64) -> Option<&str> {
        self.leases.get(task_id).map(|l| l.worker.as_str())
    }

    /// The full z and the importance weight of a leased task (what a worker's push and report
    /// must repeat), or `None` when it is not leased.
    pub fn lease_params(&self, task_id: u64) -> Option<(Vec<f64>, f64)> {
        self.leases.get(task_id)?;
        let task = self.sampler.outstanding_task(TaskId(task_id))?;
        Some((self.full_z(&task.z), task.importance_weight))
    }

    /// Leases `worker` holds now.
    pub fn leases_held_by(&self, worker: &str) -> usize {
        self.leases.held_by(worker)
    }

    /// Whether `task_id` is leased now (issued and not yet reported).
    pub fn is_leased(&self, task_id: u64) -> bool {
        self.leases.get(task_id).is_some()
    }

    /// Takes the outcome (meta-rollout return) of a leased task, once.
    pub fn report(&mut self, task_id: u64, score: f64) -> Result<ReportOutcome, SchedulerError> {
        if !self.is_leased(task_id) {
            return Err(SchedulerError::NotLeased { task_id });
        }
        let outcome = self.sampler.report(TaskId(task_id), score)?;
        self.leases.remove(task_id);
        self.completed += 1;
        Ok(outcome)
    }

    /// Leases whose deadline passed at `now_ms`: they are re-issued (same task id, same
    /// scenario, same weight) with the new deadline, and returned for the caller to hand out.
    pub fn reissue_expired(
        &mut self,
        now_ms: u64,
        new_deadline_ms: u64,
    ) -> Result<Vec<TaskSpec>, SchedulerError> {
        let expired: Vec<(u64, String)> = self
            .leases
            .by_deadline
            .range(..=(now_ms, u64::MAX))
            .map(|&(_, id)| (id, self.leases.by_id[&id].worker.clone()))
            .collect();
        let mut specs = Vec::with_capacity(expired.len());
        for (id, worker) in expired {
            let task = self
                .sampler
                .outstanding_task(TaskId(id))
                .ok_or(SchedulerError::NotLeased { task_id: id })?;
            specs.push(self.spec(&task)?);
            self.leases.insert(Lease {
                task_id: id,
                deadline_ms: new_deadline_ms,
                worker,
            });
            self.expired += 1;
        }
        Ok(specs)
    }

    pub fn stats(&self) -> SchedulerStats {
        let dims = self.generator.dims();
        SchedulerStats {
            round: self.sampler.round(),
            phi: self.sampler.phi().to_vec(),
            free_dims: dims
                .iter()
                .zip(&self.fixed)
                .filter(|(_, f)| f.is_none())
                .map(|(d, _)| d.name.to_string())
                .collect(),
            outstanding: self.leases.len(),
            issued: self.issued,
            completed: self.completed,
            expired: self.expired,
            abandoned: self.abandoned,
        }
    }

    pub fn state(&self) -> SchedulerState {
        SchedulerState {
            sampler: self.sampler.state(),
            leases: self.leases.by_id.values().cloned().collect(),
            completed: self.completed,
            expired: self.expired,
            issued: self.issued,
            abandoned: self.abandoned,
        }
    }

    /// Continues from a saved state (same task config and seed as the run that saved it).
    /// A state that contradicts itself is refused whole ([`SchedulerError::InvalidState`]):
    /// a lease must name a task the sampler has outstanding (not one already scored or never
    /// drawn), once.
    pub fn restore(&mut self, state: SchedulerState) -> Result<(), SchedulerError> {
        let sampler = TshrSampler::from_state(state.sampler)?;
        let mut leases = LeaseBook::default();
        for l in state.leases {
            let id = l.task_id;
            if sampler.outstanding_task(TaskId(id)).is_none() {
                return Err(SchedulerError::InvalidState(format!(
                    "a lease names task {id}, which the sampler does not have outstanding \
                     (already scored, or never drawn)"
                )));
            }
            if leases.insert(l) {
                return Err(SchedulerError::InvalidState(format!(
                    "task {id} is leased twice"
                )));
            }
        }
        self.sampler = sampler;
        self.leases = leases;
        self.completed = state.completed;
        self.expired = state.expired;
        self.issued = state.issued;
        self.abandoned = state.abandoned;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scheduler(mode: &str, fixed: &[(&str, f64)]) -> Scheduler {
        let config = TaskConfig {
            generator: "water-area-a".into(),
            episodes_per_task: 2,
            fixed_z: fixed.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
            scripted_controller: None,
        };
        let sampler: toml::Table =
            toml::from_str(&format!("mode = \"{mode}\"\nbatch_size = 8")).unwrap();
        Scheduler::new(config, &sampler, EnvConfig::default(), 3).unwrap()
    }

    #[test]
    fn a_state_that_contradicts_itself_is_refused_whole() {
        let mut s = scheduler("cem", &[]);
        let a = s.lease(100).unwrap();
        let b = s.lease(100).unwrap();
        s.report(b.task_id, -3.0).unwrap();
        let good = s.state();
        // The state as saved restores.
        let mut fresh = scheduler("cem", &[]);
        fresh.restore(good.clone()).unwrap();
        assert!(fresh.is_leased(a.task_id) && !fresh.is_leased(b.task_id));
        // A lease naming the already-scored task, one never drawn, one twice.
        for (bad_id, what) in [
            (b.task_id, "does not have outstanding"),
            (a.task_id + 1000, "does not have outstanding"),
            (a.task_id, "leased twice"),
        ] {
            let mut bad = good.clone();
            let lease = bad.leases[0].clone();
            bad.leases.push(Lease {
                task_id: bad_id,
                ..lease
            });
            let mut fresh = scheduler("cem", &[]);
            let err = fresh.restore(bad).unwrap_err().to_string();
            assert!(
                err.contains("contradicts itself") && err.contains(what),
                "{bad_id}: {err}"
            );
            // Refused whole: nothing of it was taken.
            assert!(!fresh.is_leased(a.task_id));
        }
    }

    #[test]
    fn leases_are_reported_once_and_keyed_by_id() {
        let mut s = scheduler("cem", &[]);
        let a = s.lease(100).unwrap();
        let b = s.lease(100).unwrap();
        assert_ne!(a.task_id, b.task_id);
        s.report(b.task_id, -3.0).unwrap();
        assert!(matches!(
            s.report(b.task_id, -3.0),
            Err(SchedulerError::NotLeased { .. })
        ));
        assert!(matches!(
            s.report(999, 1.0),
            Err(SchedulerError::NotLeased { .. })
        ));
        s.report(a.task_id, 1.0).unwrap();
        assert_eq!(s.stats().completed, 2);
    }

    #[test]
    fn fixed_dimensions_are_held_and_excluded_from_the_sampler() {
        let dims = generators::by_name("water-area-a").unwrap().dims().to_vec();
        let name = dims[0].name;
        let mut s = scheduler("cem", &[(name, 0.25)]);
        for _ in 0..5 {
            let t = s.lease(0).unwrap();
            assert_eq!(t.z[0], 0.25);
            assert_eq!(t.z.len(), dims.len());
        }
        assert_eq!(s.stats().phi.len(), dims.len() - 1);
        let config = TaskConfig {
            generator: "water-area-a".into(),
            episodes_per_task: 1,
            fixed_z: [("nope".to_string(), 0.1)].into(),
            scripted_controller: None,
        };
        let err = Scheduler::new(config, &toml::Table::new(), EnvConfig::default(), 1)
            .unwrap_err()
            .to_string();
        assert!(err.contains("fixed_z.nope"), "{err}");
    }

    #[test]
    fn expired_leases_are_reissued_with_the_same_scenario() {
        let mut s = scheduler("uniform", &[]);
        let a = s.lease(10).unwrap();
        let _b = s.lease(1000).unwrap();
        let again = s.reissue_expired(50, 500).unwrap();
        assert_eq!(again.len(), 1);
        assert_eq!(again[0].task_id, a.task_id);
        assert_eq!(again[0].scenario, a.scenario);
        assert_eq!(again[0].importance_weight, a.importance_weight);
        assert_eq!(s.stats().expired, 1);
        s.report(a.task_id, 0.0).unwrap();
    }

    #[test]
    fn lease_next_hands_out_expired_and_abandoned_leases_first() {
        let mut s = scheduler("uniform", &[]);
        let a = s.lease_next(0, 100).unwrap();
        let b = s.lease_next(0, 1000).unwrap();
        assert_ne!(a.task_id, b.task_id);
        // At 50 nothing has expired: a new draw.
        let c = s.lease_next(50, 1000).unwrap();
        assert!(c.task_id != a.task_id && c.task_id != b.task_id);
        // At 200 `a` has expired: it comes back with the same scenario.
        let again = s.lease_next(200, 1000).unwrap();
        assert_eq!(again.task_id, a.task_id);
        assert_eq!(again.scenario, a.scenario);
        assert_eq!(s.stats().expired, 1);
        // An abandoned lease is re-issued at once.
        assert!(s.abandon(b.task_id));
        assert!(!s.abandon(999_999));
        let b2 = s.lease_next(200, 1000).unwrap();
        assert_eq!(b2.task_id, b.task_id);
        assert_eq!(s.stats().abandoned, 1);
        assert!(s.is_leased(b.task_id));
        s.report(b.task_id, 1.0).unwrap();
        assert!(!s.is_leased(b.task_id));
        assert!(
            s.report(b.task_id, 1.0).is_err(),
            "a second report is refused"
        );
    }

    #[test]
    fn leases_have_owners_and_caps_per_worker_and_in_total() {
        let mut s = scheduler("uniform", &[]);
        s.set_lease_limits(LeaseLimits {
            max_outstanding: 5,
            max_per_worker: 2,
        });
        let a1 = s.lease_next_for("a", 0, 100).unwrap();
        let _a2 = s.lease_next_for("a", 0, 100).unwrap();
        assert_eq!(s.owner(a1.task_id), Some("a"));
        assert_eq!(s.owner(999), None);
        let err = s.lease_next_for("a", 0, 100).unwrap_err();
        assert!(matches!(err, SchedulerError::LeaseLimit(_)), "{err}");
        assert!(err.to_string().contains("per worker"), "{err}");
        assert_eq!(s.stats().outstanding, 2, "a refused lease changes nothing");
        s.lease_next_for("b", 0, 100).unwrap();
        s.lease_next_for("b", 0, 100).unwrap();
        s.lease_next_for("c", 0, 100).unwrap();
        let err = s.lease_next_for("d", 0, 100).unwrap_err();
        assert!(err.to_string().contains("outstanding"), "{err}");
        assert_eq!(s.stats().issued, 5);
        // At 200 every lease has expired: re-issue needs no room in the total, and a worker
        // at its own cap may take back one of its own leases, but not somebody else's.
        let d = s.lease_next_for("d", 200, 1000).unwrap();
        assert_eq!(
            d.task_id, a1.task_id,
            "the earliest deadline, lowest id first"
        );
        assert_eq!(s.owner(a1.task_id), Some("d"));
        assert_eq!((s.leases_held_by("a"), s.leases_held_by("d")), (1, 1));
        s.report(d.task_id, 1.0).unwrap();
        assert_eq!(s.leases_held_by("d"), 0);
        // The state keeps owners.
        let mut restored = scheduler("uniform", &[]);
        restored.restore(s.state()).unwrap();
        assert_eq!(restored.leases_held_by("b"), 2);
        let (z, w) = s.lease_params(_a2.task_id).unwrap();
        assert_eq!((z, w), (_a2.z.clone(), _a2.importance_weight));
    }

    #[test]
    fn the_next_expired_lease_is_found_without_a_scan() {
        // Many live leases and one expired: lease_next takes the expired one from the
        // deadline index (it scanned every lease before).
        let mut s = scheduler("uniform", &[]);
        let first = s.lease_next_for("w", 0, 10).unwrap();
        for _ in 0..5_000 {
            s.lease_next_for("w", 0, 1_000_000).unwrap();
        }
        let again = s.lease_next_for("v", 50, 1_000_000).unwrap();
        assert_eq!(again.task_id, first.task_id);
        for _ in 0..1000 {
            let t = s.lease_next_for("v", 50, 1_000_000).unwrap();
            s.abandon(t.task_id);
            s.lease_next_for("v", 50, 1_000_000).unwrap();
        }
        assert_eq!(s.stats().outstanding, 5_001 + 1000);
        assert_eq!(s.leases_held_by("v"), 1000 + 1);
    }

    #[test]
    fn state_round_trip_continues_identically() {
        let mut s = scheduler("cem", &[]);
        for i in 0..12 {
            let t = s.lease(0).unwrap();
            s.report(t.task_id, -(i as f64)).unwrap();
        }
        let state = s.state();
        let mut restored = scheduler("cem", &[]);
        restored.restore(state).unwrap();
        let (x, y) = (s.lease(0).unwrap(), restored.lease(0).unwrap());
        assert_eq!(x, y);
        assert_eq!(s.stats().round, restored.stats().round);
        assert_eq!(s.stats().issued, restored.stats().issued);
    }
}
