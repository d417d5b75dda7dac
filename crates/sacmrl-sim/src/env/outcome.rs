//! How episodes and their vessels ended: what [`BatchEnv`](super::BatchEnv) reports when an
//! episode is over.

use serde::{Deserialize, Serialize};

use crate::scenario::Controller;

/// How a vessel's episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Outcome {
    Goal,
    VesselCollision,
    ObstacleCollision,
    OutOfArea,
    Timeout,
}

impl Outcome {
    pub fn is_collision(self) -> bool {
        matches!(
            self,
            Self::VesselCollision | Self::ObstacleCollision | Self::OutOfArea
        )
    }
}

/// A vessel's status during an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VesselStatus {
    Active,
    Done(Outcome),
}

/// One vessel's result in a finished episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VesselOutcome {
    pub name: String,
    /// The vessel was a `policy` vessel in the scenario (even if a scripted controller drove it).
    pub is_agent: bool,
    pub controller: Controller,
    pub outcome: Outcome,
    /// The other vessel's name or the obstacle's label for collisions.
    pub collided_with: Option<String>,
    /// Smallest separation to any other vessel present, over the episode (within steps too).
    pub min_separation_m: f64,
    pub episode_return: f64,
    pub steps: u32,
    pub path_length_m: f64,
}

/// A finished episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    pub env_index: usize,
    pub scenario: String,
    pub steps: u32,
    pub duration_s: f64,
    pub vessels: Vec<VesselOutcome>,
}

impl EpisodeSummary {
    /// Every policy vessel reached its goal.
    pub fn success(&self) -> bool {
        self.vessels
            .iter()
            .filter(|v| v.is_agent)
            .all(|v| v.outcome == Outcome::Goal)
    }
}
