//! What an episode is made of and leaves behind: the committed pieces, the outcome, the
//! record the summary reads, the episode and its fallbacks.

use super::*;

/// One committed plan, in world coordinates: flown from `t_start_s` to `t_end_s` (world time),
/// the UAV at `trajectory.position(t − t_start_s)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Piece {
    pub t_start_s: f64,
    pub t_end_s: f64,
    pub trajectory: Trajectory,
}

/// How an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Success,
    Collision,
    Timeout,
    Failure,
    /// Away from the goal, the UAV stayed within `[loop] stuck_radius_m` of one point for
    /// `stuck_after_s`.
    Stuck,
}

impl Outcome {
    pub fn name(&self) -> &'static str {
        match self {
            Outcome::Success => "success",
            Outcome::Collision => "collision",
            Outcome::Timeout => "timeout",
            Outcome::Failure => "failure",
            Outcome::Stuck => "stuck",
        }
    }
}

/// Everything the summary needs about one episode (also written beside its flight file, so
/// that a resumed run keeps it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeRecord {
    pub index: usize,
    pub seed: u64,
    pub families: Vec<String>,
    pub outcome: Outcome,
    /// Why a failure failed.
    pub reason: Option<String>,
    /// Success: when the goal was reached; collision: the first instant inside; else the end.
    pub flight_time_s: f64,
    pub collision: bool,
    /// Deepest penetration into a true box (0 without a collision) (m).
    pub max_penetration_m: f64,
    /// Smallest exact distance to a true box over the flight (m; `f64::MAX` when nothing was
    /// flown, since JSON has no infinity).
    pub min_clearance_m: f64,
    pub path_length_m: f64,
    /// ∫‖jerk‖² dt over the flight (m²/s⁵), exact.
    pub jerk_integral: f64,
    /// Largest |value| / limit per WORLD axis (velocity, acceleration, jerk) and of the yaw
    /// rate over the flight, exact ([`crate::limit_use`]).
    pub limit_use: LimitUsage,
    /// Fraction of the flight with the nearest obstacle's centre inside the camera cone.
    pub fov_fraction: f64,
    /// Replanning instants at which a query was due (not counting those at the goal).
    pub replans: usize,
    /// Planner calls.
    pub queries: usize,
    /// Instants whose new plan was not committed, and why (short keys).
    pub fallbacks: usize,
    pub fallback_reasons: BTreeMap<String, usize>,
    /// Replans committed to a detour local goal (routing around a blocked straight one).
    #[serde(default)]
    pub detours: usize,
    /// Where the queries' planning time went, summed over the episode (ms per stage).
    #[serde(default)]
    pub planning_stages_ms: PlanningStages,
    /// Fallbacks whose kept plan was not clear of the judged obstacles from the switch time to
    /// the prediction horizon (its hover after `t_f` included).
    #[serde(default)]
    pub kept_plan_blocked: usize,
    /// Queries that took longer than Δ.
    pub queries_past_period: usize,
    /// Queries whose observation left the student's training envelope, and how often each
    /// observation field did (`goal`, `velocity`, …).
    pub out_of_envelope_queries: usize,
    pub out_of_envelope_fields: BTreeMap<String, usize>,
    /// Wall time of every planner call (ms).
    pub planning_ms: Vec<f64>,
}

/// An episode: its world, the flown pieces and its record.
#[derive(Clone, Debug)]
pub struct Episode {
    pub world: World,
    pub pieces: Vec<Piece>,
    pub record: EpisodeRecord,
    /// The agent-frame scenarios the planner was asked, in order (kept only when the loop
    /// config asks for it: `record_queries`).
    pub queries: Vec<Scenario>,
    /// `tracked`: what was measured and estimated at each replanning instant, in order (empty
    /// for the other predictions).
    pub tracking: Vec<TrackInstant>,
    /// Every fallback, in order.
    pub fallbacks: Vec<Fallback>,
}

/// One replanning instant whose plan was not committed: the drone kept its plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fallback {
    /// The replanning instant (world time, s).
    pub t: f64,
    /// Why (`infeasible`, `collides_with_prediction`, `late`, …).
    pub reason: String,
    /// Whether the kept plan, from the switch time to the prediction horizon (its hover after
    /// `t_f` included), is clear of the judged obstacles (the exact test).
    pub kept_plan_clear: bool,
}
