//! Meta-rollouts on the wire: a header and its chunks out of a [`MetaRollout`], and the
//! learner's gate that checks everything that can be wrong with them on the way back in.

use sacmrl_rollout::{MetaRollout, TrajectoryChunk};
use sacmrl_sim::{Controller, EpisodeSummary, N_ACTIONS, Outcome, VesselOutcome};

use crate::WireError;
use crate::limits::{
    MAX_ABS_HIDDEN, MAX_ABS_OBS, MAX_ABS_RETURN, MAX_ABS_STEP_REWARD, MAX_ABS_VALUE,
    MAX_DURATION_S, MAX_IMPORTANCE_WEIGHT, MAX_NAME_BYTES, MAX_PATH_LENGTH_M,
    META_RETURN_REL_TOLERANCE, MIN_BEHAVIOUR_LOG_PROB, check_name, check_worker_id,
};
use crate::tensor::{f32_tensor, i64_tensor, read_f32, read_i64};
use crate::v1;
use crate::v1::trajectory_message::Kind;

fn u32_of(value: usize, what: &str) -> u32 {
    u32::try_from(value).unwrap_or_else(|_| panic!("{what} {value} does not fit in u32"))
}

fn outcome_to_proto(o: Outcome) -> v1::Outcome {
    match o {
        Outcome::Goal => v1::Outcome::Goal,
        Outcome::VesselCollision => v1::Outcome::VesselCollision,
        Outcome::ObstacleCollision => v1::Outcome::ObstacleCollision,
        Outcome::OutOfArea => v1::Outcome::OutOfArea,
        Outcome::Timeout => v1::Outcome::Timeout,
    }
}

fn outcome_from_proto(value: i32, field: &str) -> Result<Outcome, WireError> {
    match v1::Outcome::try_from(value) {
        Ok(v1::Outcome::Unspecified) => Err(WireError::Missing {
            field: field.to_string(),
        }),
        Ok(v1::Outcome::Goal) => Ok(Outcome::Goal),
        Ok(v1::Outcome::VesselCollision) => Ok(Outcome::VesselCollision),
        Ok(v1::Outcome::ObstacleCollision) => Ok(Outcome::ObstacleCollision),
        Ok(v1::Outcome::OutOfArea) => Ok(Outcome::OutOfArea),
        Ok(v1::Outcome::Timeout) => Ok(Outcome::Timeout),
        Err(_) => Err(WireError::OutOfRange {
            field: field.to_string(),
            message: format!("{value} is not an Outcome"),
        }),
    }
}

fn finite(x: f64, field: &str) -> Result<f64, WireError> {
    if x.is_finite() {
        Ok(x)
    } else {
        Err(WireError::NonFinite {
            field: field.to_string(),
            index: 0,
        })
    }
}

/// Finite and in `low..=high`.
fn finite_within(x: f64, field: &str, low: f64, high: f64) -> Result<f64, WireError> {
    finite(x, field)?;
    if !(low..=high).contains(&x) {
        return Err(WireError::OutOfRange {
            field: field.to_string(),
            message: format!("{x} is outside the plausible range [{low}, {high}]"),
        });
    }
    Ok(x)
}

/// Every element in `low..=high` (the tensor reader already refused NaN and ±inf).
fn check_f32_within(values: &[f32], field: &str, low: f32, high: f32) -> Result<(), WireError> {
    match values.iter().position(|x| !(low..=high).contains(x)) {
        None => Ok(()),
        Some(i) => Err(WireError::OutOfRange {
            field: field.to_string(),
            message: format!(
                "value {} at flat index {i} is outside the plausible range [{low}, {high}]",
                values[i]
            ),
        }),
    }
}

/// One finished episode on the wire. `env_index` (which of a worker's environments ran it) is
/// not sent; `collided_with: None` travels as the empty string.
pub fn episode_to_proto(e: &EpisodeSummary) -> v1::EpisodeOutcome {
    v1::EpisodeOutcome {
        scenario: e.scenario.clone(),
        steps: e.steps,
        duration_s: e.duration_s,
        vessels: e
            .vessels
            .iter()
            .map(|v| v1::VesselOutcome {
                name: v.name.clone(),
                is_agent: v.is_agent,
                controller: v.controller.name().to_string(),
                outcome: outcome_to_proto(v.outcome).into(),
                collided_with: v.collided_with.clone().unwrap_or_default(),
                min_separation_m: v.min_separation_m,
                episode_return: v.episode_return,
                steps: v.steps,
                path_length_m: v.path_length_m,
            })
            .collect(),
    }
}

/// An episode back from the wire, with `env_index` 0 (it is not on the wire). Rejects an
/// episode without vessels, names (scenario, vessel, controller, collided_with) over
/// [`MAX_NAME_BYTES`] or with control characters, an unknown controller name, an UNSPECIFIED or unknown outcome,
/// non-finite returns, durations and path lengths or ones outside their plausible ranges
/// ([`crate::limits`]), and a NaN or negative `min_separation_m` (which is +inf when no other
/// vessel was present, so +inf is accepted).
pub fn episode_from_proto(e: &v1::EpisodeOutcome) -> Result<EpisodeSummary, WireError> {
    if e.vessels.is_empty() {
        return Err(WireError::Missing {
            field: "vessels".into(),
        });
    }
    let duration_s = finite_within(e.duration_s, "duration_s", 0.0, MAX_DURATION_S)?;
    check_name(&e.scenario, "scenario", MAX_NAME_BYTES)?;
    let mut vessels = Vec::with_capacity(e.vessels.len());
    for (j, v) in e.vessels.iter().enumerate() {
        let field = |name: &str| format!("vessels[{j}].{name}");
        check_name(&v.name, &field("name"), MAX_NAME_BYTES)?;
        check_name(&v.controller, &field("controller"), MAX_NAME_BYTES)?;
        check_name(&v.collided_with, &field("collided_with"), MAX_NAME_BYTES)?;
        let controller = Controller::parse(&v.controller).map_err(|err| WireError::OutOfRange {
            field: field("controller"),
            message: err.to_string(),
        })?;
        let outcome = outcome_from_proto(v.outcome, &field("outcome"))?;
        if v.min_separation_m.is_nan() {
            return Err(WireError::NonFinite {
                field: field("min_separation_m"),
                index: 0,
            });
        }
        if v.min_separation_m < 0.0 {
            return Err(WireError::OutOfRange {
                field: field("min_separation_m"),
                message: format!("{} is negative", v.min_separation_m),
            });
        }
        vessels.push(VesselOutcome {
            name: v.name.clone(),
            is_agent: v.is_agent,
            controller,
            outcome,
            collided_with: (!v.collided_with.is_empty()).then(|| v.collided_with.clone()),
            min_separation_m: v.min_separation_m,
            episode_return: finite_within(
                v.episode_return,
                &field("episode_return"),
                -MAX_ABS_RETURN,
                MAX_ABS_RETURN,
            )?,
            steps: v.steps,
            path_length_m: finite_within(
                v.path_length_m,
                &field("path_length_m"),
                0.0,
                MAX_PATH_LENGTH_M,
            )?,
        });
    }
    Ok(EpisodeSummary {
        env_index: 0,
        scenario: e.scenario.clone(),
        steps: e.steps,
        duration_s,
        vessels,
    })
}

/// The header of a meta-rollout's `PushTrajectories` call (`n_chunks` = its chunk count).
pub fn header_of(m: &MetaRollout, worker_id: &str, sent_unix_ns: u64) -> v1::MetaRolloutHeader {
    v1::MetaRolloutHeader {
        task_id: m.task_id,
        importance_weight: m.importance_weight,
        z: m.z.clone(),
        from_nominal: m.from_nominal,
        meta_return: m.meta_return,
        episodes: m.episodes.iter().map(episode_to_proto).collect(),
        agent_steps: m.agent_steps,
        vessel_steps: m.vessel_steps,
        newest_policy_version: m.newest_policy_version,
        n_chunks: u32_of(m.chunks.len(), "chunk count"),
        worker_id: worker_id.to_string(),
        sent_unix_ns,
    }
}

/// A chunk on the wire: its tensors packed with the shapes of the proto's `TrajectoryChunk`.
pub fn chunk_to_proto(c: &TrajectoryChunk) -> v1::TrajectoryChunk {
    let (s, v, o, h) = (c.steps, c.n_vessels, c.obs_dim, c.hidden);
    v1::TrajectoryChunk {
        task_id: c.task_id,
        chunk_index: c.chunk_index,
        policy_version: c.policy_version,
        steps: u32_of(s, "chunk steps"),
        n_vessels: u32_of(v, "n_vessels"),
        obs_dim: u32_of(o, "obs_dim"),
        hidden: u32_of(h, "hidden"),
        h0: Some(f32_tensor(&[v, h], &c.h0)),
        obs: Some(f32_tensor(&[s, v, o], &c.obs)),
        prev_action: Some(i64_tensor(&[s, v], &c.prev_action)),
        prev_reward: Some(f32_tensor(&[s, v], &c.prev_reward)),
        prev_done: Some(f32_tensor(&[s, v], &c.prev_done)),
        comm_mask: Some(f32_tensor(&[s, v, v], &c.comm_mask)),
        active: Some(f32_tensor(&[s, v], &c.active)),
        action: Some(i64_tensor(&[s, v], &c.action)),
        behaviour_log_prob: Some(f32_tensor(&[s, v], &c.behaviour_log_prob)),
        behaviour_value: Some(f32_tensor(&[s, v], &c.behaviour_value)),
        reward: Some(f32_tensor(&[s, v], &c.reward)),
        done: Some(f32_tensor(&[s, v], &c.done)),
    }
}

/// A whole meta-rollout in one message (the shared-memory transport's payload).
pub fn bundle_of(m: &MetaRollout, worker_id: &str, sent_unix_ns: u64) -> v1::MetaRolloutBundle {
    v1::MetaRolloutBundle {
        header: Some(header_of(m, worker_id, sent_unix_ns)),
        chunks: m.chunks.iter().map(chunk_to_proto).collect(),
    }
}

/// The messages of one `PushTrajectories` call: the header first, then the chunks in order.
pub fn messages_of(
    m: &MetaRollout,
    worker_id: &str,
    sent_unix_ns: u64,
) -> Vec<v1::TrajectoryMessage> {
    let mut out = Vec::with_capacity(m.chunks.len() + 1);
    out.push(v1::TrajectoryMessage {
        kind: Some(Kind::Header(header_of(m, worker_id, sent_unix_ns))),
    });
    out.extend(m.chunks.iter().map(|c| v1::TrajectoryMessage {
        kind: Some(Kind::Chunk(chunk_to_proto(c))),
    }));
    out
}

/// What the receiver expects of a meta-rollout: the sizes of its model and environments and
/// its limits (the value ranges are [`crate::limits`]).
#[derive(Debug, Clone)]
pub struct Expect {
    /// Observation length (`EnvConfig::obs_dim`).
    pub obs_dim: usize,
    /// Recurrent state size (`ModelConfig::gru_hidden`).
    pub hidden: usize,
    /// The run's vessel slots per environment (the scheduler's `max_vessels`): every chunk has
    /// exactly this many, since one update batches chunks of one slot count.
    pub n_vessels: usize,
    /// The length of z (the generator's dimensions, fixed ones included).
    pub z_dim: usize,
    /// The most episodes a meta-rollout may have (`task.episodes_per_task`).
    pub max_episodes: usize,
    /// The most chunks a meta-rollout may have.
    pub max_chunks: usize,
    /// The most steps a chunk may have (the workers' `chunk_steps`).
    pub max_chunk_steps: usize,
}

/// A meta-rollout that passed [`meta_rollout_from_proto`], with who sent it and when.
#[derive(Debug)]
pub struct Received {
    /// The rebuilt meta-rollout (episodes have `env_index` 0).
    pub rollout: MetaRollout,
    /// The header's `worker_id`.
    pub worker_id: String,
    /// The header's `sent_unix_ns`.
    pub sent_unix_ns: u64,
}

fn check_mask(values: &[f32], field: &str) -> Result<(), WireError> {
    match values.iter().position(|&x| x != 0.0 && x != 1.0) {
        None => Ok(()),
        Some(i) => Err(WireError::OutOfRange {
            field: field.to_string(),
            message: format!("value {} at flat index {i} is not 0 or 1", values[i]),
        }),
    }
}

fn check_i64_range(values: &[i64], field: &str, low: i64, high: i64) -> Result<(), WireError> {
    match values.iter().position(|x| !(low..high).contains(x)) {
        None => Ok(()),
        Some(i) => Err(WireError::OutOfRange {
            field: field.to_string(),
            message: format!(
                "value {} at flat index {i} is outside {low}..{high}",
                values[i]
            ),
        }),
    }
}

fn chunk_from_proto(
    c: &v1::TrajectoryChunk,
    index: usize,
    header: &v1::MetaRolloutHeader,
    n_vessels: usize,
    expect: &Expect,
) -> Result<TrajectoryChunk, WireError> {
    if c.task_id != header.task_id {
        return Err(WireError::Inconsistent {
            message: format!(
                "task_id {} differs from the header's {}",
                c.task_id, header.task_id
            ),
        });
    }
    if c.chunk_index as usize != index {
        return Err(WireError::Inconsistent {
            message: format!("chunk_index {} at position {index}", c.chunk_index),
        });
    }
    if c.n_vessels as usize != n_vessels {
        return Err(WireError::Inconsistent {
            message: format!(
                "n_vessels {} differs from the run's {n_vessels} vessel slots",
                c.n_vessels
            ),
        });
    }
    if c.obs_dim as usize != expect.obs_dim {
        return Err(WireError::Inconsistent {
            message: format!(
                "obs_dim {} differs from the receiver's {}",
                c.obs_dim, expect.obs_dim
            ),
        });
    }
    if c.hidden as usize != expect.hidden {
        return Err(WireError::Inconsistent {
            message: format!(
                "hidden {} differs from the receiver's {}",
                c.hidden, expect.hidden
            ),
        });
    }
    if c.steps == 0 {
        return Err(WireError::OutOfRange {
            field: "steps".into(),
            message: "0 steps; a chunk has at least 1".into(),
        });
    }
    if c.steps as usize > expect.max_chunk_steps {
        return Err(WireError::TooLarge {
            what: "steps".into(),
            limit: expect.max_chunk_steps as u64,
            got: u64::from(c.steps),
        });
    }
    if c.policy_version > header.newest_policy_version {
        return Err(WireError::Inconsistent {
            message: format!(
                "policy_version {} is newer than the header's newest_policy_version {}",
                c.policy_version, header.newest_policy_version
            ),
        });
    }
    let (s, v, o, h) = (c.steps as usize, n_vessels, expect.obs_dim, expect.hidden);
    let sv = [s, v];
    let h0 = read_f32(c.h0.as_ref(), "h0", &[v, h])?;
    check_f32_within(&h0, "h0", -MAX_ABS_HIDDEN, MAX_ABS_HIDDEN)?;
    let obs = read_f32(c.obs.as_ref(), "obs", &[s, v, o])?;
    check_f32_within(&obs, "obs", -MAX_ABS_OBS, MAX_ABS_OBS)?;
    let prev_action = read_i64(c.prev_action.as_ref(), "prev_action", &sv)?;
    check_i64_range(&prev_action, "prev_action", -1, N_ACTIONS as i64)?;
    let prev_reward = read_f32(c.prev_reward.as_ref(), "prev_reward", &sv)?;
    check_f32_within(
        &prev_reward,
        "prev_reward",
        -MAX_ABS_STEP_REWARD,
        MAX_ABS_STEP_REWARD,
    )?;
    let prev_done = read_f32(c.prev_done.as_ref(), "prev_done", &sv)?;
    check_mask(&prev_done, "prev_done")?;
    let comm_mask = read_f32(c.comm_mask.as_ref(), "comm_mask", &[s, v, v])?;
    check_mask(&comm_mask, "comm_mask")?;
    let active = read_f32(c.active.as_ref(), "active", &sv)?;
    check_mask(&active, "active")?;
    let action = read_i64(c.action.as_ref(), "action", &sv)?;
    // Inactive slots carry 0 from the worker; any valid action index is accepted there.
    check_i64_range(&action, "action", 0, N_ACTIONS as i64)?;
    let behaviour_log_prob = read_f32(c.behaviour_log_prob.as_ref(), "behaviour_log_prob", &sv)?;
    if let Some(i) = behaviour_log_prob.iter().position(|&lp| lp > 0.0) {
        return Err(WireError::OutOfRange {
            field: "behaviour_log_prob".into(),
            message: format!(
                "value {} at flat index {i} is positive (a log-probability is ≤ 0)",
                behaviour_log_prob[i]
            ),
        });
    }
    check_f32_within(
        &behaviour_log_prob,
        "behaviour_log_prob",
        MIN_BEHAVIOUR_LOG_PROB,
        0.0,
    )?;
    let behaviour_value = read_f32(c.behaviour_value.as_ref(), "behaviour_value", &sv)?;
    check_f32_within(
        &behaviour_value,
        "behaviour_value",
        -MAX_ABS_VALUE,
        MAX_ABS_VALUE,
    )?;
    let reward = read_f32(c.reward.as_ref(), "reward", &sv)?;
    check_f32_within(&reward, "reward", -MAX_ABS_STEP_REWARD, MAX_ABS_STEP_REWARD)?;
    let done = read_f32(c.done.as_ref(), "done", &sv)?;
    check_mask(&done, "done")?;
    Ok(TrajectoryChunk {
        task_id: c.task_id,
        chunk_index: c.chunk_index,
        policy_version: c.policy_version,
        steps: s,
        n_vessels: v,
        obs_dim: o,
        hidden: h,
        h0,
        obs,
        prev_action,
        prev_reward,
        prev_done,
        comm_mask,
        active,
        action,
        behaviour_log_prob,
        behaviour_value,
        reward,
        done,
    })
}

/// The learner's gate: rebuilds a [`MetaRollout`] from a pushed header and its chunks, or says
/// what is wrong with them.
///
/// Checked here (everything that does not need the learner's state):
/// - the chunk count: `n_chunks == chunks.len()`, in `1..=max_chunks` (over it is
///   [`WireError::TooLarge`]);
/// - the header: `worker_id` and `z` and `episodes` present, `z` of length `z_dim` and finite
///   in [0, 1], `importance_weight` in (0, [`MAX_IMPORTANCE_WEIGHT`]], `meta_return` within
///   ±[`MAX_ABS_RETURN`] and equal to the sum over episodes of the mean policy-vessel return,
///   at most `max_episodes` episodes, each valid ([`episode_from_proto`]) with at most
///   `n_vessels` vessels; `newest_policy_version` ≥ every chunk's `policy_version`;
///   `agent_steps` equal to the number of active slot-steps, `vessel_steps` equal to the sum
///   of the episodes' vessel steps, and the chunks' steps adding up to the episodes' steps;
/// - every chunk: `task_id` equal to the header's, `chunk_index` equal to its position,
///   `n_vessels` equal to the run's (`expect.n_vessels`), `obs_dim` and `hidden` equal to
///   `expect`, `steps` in `1..=max_chunk_steps`; every tensor present with its dtype and
///   shape, every `f32` finite and within its plausible range ([`crate::limits`]: rewards,
///   behaviour values, `h0`, `obs`); `active`, `comm_mask`, `prev_done` and `done` in {0, 1};
///   `action` in 0..5 and `prev_action` in -1..5; `behaviour_log_prob` in
///   [[`MIN_BEHAVIOUR_LOG_PROB`], 0].
///
/// Not checked (the learner's business): whether the task id is leased and whether the policy
/// versions are too old or from the future.
pub fn meta_rollout_from_proto(
    header: v1::MetaRolloutHeader,
    chunks: Vec<v1::TrajectoryChunk>,
    expect: &Expect,
) -> Result<Received, WireError> {
    // Sizes first, before any work proportional to them.
    let limit = expect.max_chunks as u64;
    for got in [chunks.len() as u64, u64::from(header.n_chunks)] {
        if got > limit {
            return Err(WireError::TooLarge {
                what: "chunks".into(),
                limit,
                got,
            });
        }
    }
    if header.n_chunks == 0 {
        return Err(WireError::OutOfRange {
            field: "n_chunks".into(),
            message: "0 chunks; a meta-rollout has at least 1".into(),
        });
    }
    if header.n_chunks as usize != chunks.len() {
        return Err(WireError::Inconsistent {
            message: format!(
                "header announces n_chunks {} but {} chunks arrived",
                header.n_chunks,
                chunks.len()
            ),
        });
    }

    // The header.
    check_worker_id(&header.worker_id)?;
    if header.z.is_empty() {
        return Err(WireError::Missing { field: "z".into() });
    }
    if header.z.len() != expect.z_dim {
        return Err(WireError::Inconsistent {
            message: format!(
                "z has {} values, the run's generator has {} dimensions",
                header.z.len(),
                expect.z_dim
            ),
        });
    }
    check_z(&header.z, "z")?;
    finite(header.importance_weight, "importance_weight")?;
    if !(header.importance_weight > 0.0 && header.importance_weight <= MAX_IMPORTANCE_WEIGHT) {
        return Err(WireError::OutOfRange {
            field: "importance_weight".into(),
            message: format!(
                "{} is outside the plausible range (0, {MAX_IMPORTANCE_WEIGHT}]",
                header.importance_weight
            ),
        });
    }
    finite_within(
        header.meta_return,
        "meta_return",
        -MAX_ABS_RETURN,
        MAX_ABS_RETURN,
    )?;
    if header.episodes.is_empty() {
        return Err(WireError::Missing {
            field: "episodes".into(),
        });
    }
    if header.episodes.len() > expect.max_episodes {
        return Err(WireError::TooLarge {
            what: "episodes".into(),
            limit: expect.max_episodes as u64,
            got: header.episodes.len() as u64,
        });
    }
    let episodes = header
        .episodes
        .iter()
        .enumerate()
        .map(|(i, e)| episode_from_proto(e).map_err(|err| err.under(&format!("episodes[{i}]"))))
        .collect::<Result<Vec<_>, _>>()?;
    for (i, e) in episodes.iter().enumerate() {
        if e.vessels.len() > expect.n_vessels {
            return Err(WireError::Inconsistent {
                message: format!(
                    "episodes[{i}] has {} vessels, the run has {} vessel slots",
                    e.vessels.len(),
                    expect.n_vessels
                ),
            });
        }
    }
    // meta_return is the sum over episodes of the mean return of their policy vessels (what
    // the worker computes); a header that states another number is refused, so the mean
    // return the learner reports is the episodes'.
    let implied = sacmrl_rollout::meta_return(&episodes);
    let tolerance = META_RETURN_REL_TOLERANCE * implied.abs().max(1.0);
    if (header.meta_return - implied).abs() > tolerance {
        return Err(WireError::Inconsistent {
            message: format!(
                "meta_return {} but the episodes' policy-vessel returns add up to {implied}",
                header.meta_return
            ),
        });
    }

    // The chunks: every one with the run's vessel count (a batch mixes chunks of many
    // meta-rollouts, which must agree on it).
    let n_vessels = expect.n_vessels;
    if chunks[0].n_vessels as usize != n_vessels {
        return Err(WireError::Inconsistent {
            message: format!(
                "chunks[0]: n_vessels {} differs from the run's {n_vessels} vessel slots",
                chunks[0].n_vessels
            ),
        });
    }
    let rebuilt = chunks
        .iter()
        .enumerate()
        .map(|(i, c)| {
            chunk_from_proto(c, i, &header, n_vessels, expect)
                .map_err(|err| err.under(&format!("chunks[{i}]")))
        })
        .collect::<Result<Vec<_>, _>>()?;

    // Totals that the header states and the chunks and episodes imply.
    let active_steps = rebuilt
        .iter()
        .flat_map(|c| &c.active)
        .filter(|&&a| a == 1.0)
        .count() as u64;
    if header.agent_steps != active_steps {
        return Err(WireError::Inconsistent {
            message: format!(
                "header agent_steps {} but the chunks have {active_steps} active slot-steps",
                header.agent_steps
            ),
        });
    }
    let episode_vessel_steps: u64 = episodes
        .iter()
        .flat_map(|e| &e.vessels)
        .map(|v| u64::from(v.steps))
        .sum();
    if header.vessel_steps != episode_vessel_steps {
        return Err(WireError::Inconsistent {
            message: format!(
                "header vessel_steps {} but the episodes' vessels made {episode_vessel_steps} steps",
                header.vessel_steps
            ),
        });
    }
    let chunk_steps: u64 = rebuilt.iter().map(|c| c.steps as u64).sum();
    let episode_steps: u64 = episodes.iter().map(|e| u64::from(e.steps)).sum();
    if chunk_steps != episode_steps {
        return Err(WireError::Inconsistent {
            message: format!(
                "the chunks hold {chunk_steps} steps but the episodes last {episode_steps}"
            ),
        });
    }

    Ok(Received {
        rollout: MetaRollout {
            task_id: header.task_id,
            importance_weight: header.importance_weight,
            z: header.z,
            from_nominal: header.from_nominal,
            meta_return: header.meta_return,
            episodes,
            chunks: rebuilt,
            agent_steps: header.agent_steps,
            vessel_steps: header.vessel_steps,
            newest_policy_version: header.newest_policy_version,
        },
        worker_id: header.worker_id,
        sent_unix_ns: header.sent_unix_ns,
    })
}

/// Every element of z finite and in [0, 1].
pub(crate) fn check_z(z: &[f64], field: &str) -> Result<(), WireError> {
    if let Some(index) = z.iter().position(|x| !x.is_finite()) {
        return Err(WireError::NonFinite {
            field: field.to_string(),
            index,
        });
    }
    if let Some(i) = z.iter().position(|x| !(0.0..=1.0).contains(x)) {
        return Err(WireError::OutOfRange {
            field: field.to_string(),
            message: format!("value {} at index {i} is outside [0, 1]", z[i]),
        });
    }
    Ok(())
}
