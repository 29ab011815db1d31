//! The `cgd` command line: one subcommand per job (scenario, check, expert, generate, train,
//! sample, eval, compare, simulate). Errors are handled once, here: bad input prints one line naming the
//! file and the field and exits with 2; a plan that fails (`check`: a start other than its
//! scenario's, a collision, a violation, a missed goal, a certificate that does not hold) exits
//! with 1.

mod bench;
mod check;
mod commands;
mod expert;
mod sample;
mod shared;
mod simulate;
mod train;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Constraint-guided diffusion policies for UAV trajectory planning.
///
/// A pure-Rust pipeline: an optimisation-based expert makes multimodal demonstrations, two
/// students (a FiLM U-Net DDPM and a Deep-PANTHER MLP) learn them, and a constraint-guided
/// sampler turns the students' samples into collision-free, dynamically feasible plans.
#[derive(Parser, Debug)]
#[command(name = "cgd", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// Which CPU (or other) backend runs the students.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// Burn's pure-Rust flex backend (default).
    Flex,
    /// burn-ndarray (needs the `ndarray` cargo feature).
    Ndarray,
}

/// How a DDPM student samples at inference.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum InferenceScheduler {
    /// Ancestral DDPM sampling.
    Ddpm,
    /// DDIM sampling.
    Ddim,
}

impl From<InferenceScheduler> for cgd_models::SchedulerKind {
    fn from(s: InferenceScheduler) -> Self {
        match s {
            InferenceScheduler::Ddpm => cgd_models::SchedulerKind::Ddpm,
            InferenceScheduler::Ddim => cgd_models::SchedulerKind::Ddim,
        }
    }
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Write one scenario (a planning query) drawn from a distribution, as JSON.
    Scenario {
        /// Scenario distribution: id, ood-goal, ood-tight, id-multi-3, id-multi-5 (3 or 5 obstacles)
        /// or id-forest (the id scene and a forest of 20 more boxes).
        #[arg(long, default_value = "id")]
        dist: String,
        /// Seed of the draw (the same seed always gives the same scenario).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output file; prints to stdout when absent.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Verify a plan from its scenario and trajectory alone (ignoring the metrics the file
    /// claims). Exit 0 when it passes, 1 when it fails, 2 on bad input.
    ///
    /// A plan passes when its trajectory starts in the scenario's start state (position,
    /// velocity, acceleration, yaw and yaw rate at t = 0, each axis within 1e-6 × max(1,
    /// |value|)), never enters a box (decided exactly at every instant), keeps every limit
    /// (control points within 1 + 1e-6 of it, 10 ms samples within 1 + 1 %), ends within
    /// 0.1 m of its goal, and a certificate it carries (verified from its own scenario and
    /// trajectory) holds. These tolerances are fixed (docs/formats.md#plan); no config
    /// changes them. A file holds exactly one JSON value: a second one after it is refused
    /// (exit 2). Also takes a file holding a JSON array of plans (a table's
    /// `plans/ROW.json` from `cgd eval`) and checks every one.
    Check {
        /// The plan file (JSON, see docs/formats.md#plan), or a JSON array of plans. Its `metrics` are
        /// optional: they are recomputed, and compared when present. Leave it out to give the
        /// scenario and the trajectory as two files instead.
        #[arg(required_unless_present_all = ["scenario", "trajectory"], conflicts_with_all = ["scenario", "trajectory"])]
        plan: Option<PathBuf>,
        /// Scenario file of a plan given as two files (with --trajectory).
        #[arg(long, requires = "trajectory")]
        scenario: Option<PathBuf>,
        /// Trajectory file (the `trajectory` object of a plan: t_final, position, yaw) of a
        /// plan given as two files (with --scenario).
        #[arg(long, requires = "scenario")]
        trajectory: Option<PathBuf>,
        /// Print one JSON object per plan (the metrics plus min_clearance_m, max_penetration_m,
        /// first_collision_s and certificate: valid, invalid or absent).
        #[arg(long)]
        json: bool,
    },
    /// Run the optimisation-based expert on one scenario.
    Expert {
        /// The scenario file.
        #[arg(long)]
        scenario: PathBuf,
        /// Write every mode (not only the best) into the plan's `modes` field.
        #[arg(long)]
        all: bool,
        /// Output plan file (replaced together with --plot, or neither; the two must be
        /// different files).
        #[arg(long, default_value = "expert-plan.json")]
        out: PathBuf,
        /// Plot of every mode (top and side views), PNG or SVG by extension.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Expert config (TOML, the `[expert]` table of a data-set config); defaults otherwise.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Generate a data set of expert demonstrations (MCAP), resumable.
    ///
    /// With --shard K/N, only shard K of N: one job of N (e.g. a Slurm array or a Kubernetes
    /// Indexed Job, README "Data sets on many machines"), each into its own resumable file;
    /// `cgd train` takes the shards back as a list or a glob.
    Generate {
        /// Data-set config (TOML), e.g. configs/dataset.toml.
        #[arg(long)]
        config: PathBuf,
        /// Write shard K of N (0 <= K < N): the config's scenarios floor(K*n/N) to
        /// floor((K+1)*n/N) - 1 of n, each with the seed and expert output it has in the
        /// unsharded run, into OUTPUT.shard-K-of-N.mcap beside the config's output (e.g.
        /// datasets/id-train.shard-0-of-4.mcap). Overrides the config's `shard`.
        #[arg(long, value_name = "K/N", allow_hyphen_values = true)]
        shard: Option<String>,
        /// Hide the progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Train a student (DDPM or MLP) from a TOML run config.
    Train {
        /// Run config, e.g. configs/ddpm.toml or configs/mlp.toml. Its `datasets` lists files
        /// or glob patterns, e.g. the shards of one data set as
        /// "datasets/id-train.shard-*-of-4.mcap" (every shard once, or it is refused).
        #[arg(long)]
        config: PathBuf,
        /// Continue the checkpoint in the output folder (a killed run, or more epochs) from its
        /// last complete epoch; refused when its student, data set or configuration differ.
        #[arg(long, conflicts_with = "overwrite")]
        resume: bool,
        /// Replace the checkpoint the output folder holds (without --resume or --overwrite, a
        /// folder that holds a checkpoint is refused and nothing is written). The old one stays,
        /// whole, until the first new epoch is saved: a run stopped before that leaves it.
        #[arg(long)]
        overwrite: bool,
        /// Output (checkpoint) folder instead of the config's `output`.
        #[arg(long, visible_alias = "output")]
        out: Option<PathBuf>,
        /// Train on a data set whose writer was interrupted (truncated or unfinished), using
        /// its whole records; refused otherwise.
        #[arg(long)]
        allow_truncated: bool,
        /// Backend that runs the training.
        #[arg(long, value_enum, default_value = "flex")]
        backend: Backend,
    },
    /// Plan with a student and the constraint-guided sampler (the main job).
    ///
    /// The checkpoint is found in this order: `embedded:NAME` is the shipped checkpoint NAME
    /// compiled into cgd; a path that exists is that checkpoint directory (or its
    /// checkpoint.json); a shipped name (ddpm, mlp, ddpm-flight, mlp-flight, also written
    /// checkpoints/NAME) is ./checkpoints/NAME when that folder exists, else the compiled-in
    /// copy. So `cgd sample` and `cgd sample --checkpoint mlp` plan from any directory.
    Sample {
        /// Checkpoint: a directory (or its checkpoint.json), or a shipped name (ddpm, mlp,
        /// ddpm-flight, mlp-flight; embedded:NAME for the compiled-in copy only).
        #[arg(long, default_value = "ddpm")]
        checkpoint: PathBuf,
        /// Scenario file; otherwise one is drawn with --dist and --seed.
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Distribution of the drawn scenario: id, ood-goal, ood-tight, id-multi-3, id-multi-5 or
        /// id-forest.
        #[arg(long, default_value = "id")]
        dist: String,
        /// Seed of the drawn scenario and of the sampler's noise (default 0; without it, the
        /// noise seed is the config's `seed`).
        #[arg(long)]
        seed: Option<u64>,
        /// Trajectories per query (N), 1 to 1024; the config's `rollouts` (default 8) when absent.
        #[arg(long)]
        rollouts: Option<usize>,
        /// Modules to run, comma-separated: goal,tf,collision,qp,safe (or all, none; an empty
        /// list is refused). `safe` (the safe QP: separating planes from every obstacle, a
        /// certificate) needs `qp`. The config's switches (default all) when absent.
        #[arg(long)]
        modules: Option<String>,
        /// DDPM only: denoising step (paper numbering t = N..1, so at most the N inference
        /// steps) at which the guides start. Default for a DDPM: a guide's `start_step` in the
        /// config, else 1, the last step, which the evaluation found best (EVALUATION.md);
        /// --all-steps guides every step, as the paper.
        #[arg(long, conflicts_with = "all_steps")]
        start_step: Option<usize>,
        /// DDPM only: guide every denoising step (the paper's configuration) instead of the
        /// default start step 1.
        #[arg(long)]
        all_steps: bool,
        /// DDPM only: denoising steps per query instead of the checkpoint's (1 to 1000, at most
        /// its train timesteps).
        #[arg(long)]
        inference_steps: Option<usize>,
        /// DDPM only: sample with this scheduler instead of the checkpoint's.
        #[arg(long, value_enum)]
        scheduler: Option<InferenceScheduler>,
        /// Worker threads for one query's rollouts (the DDPM's denoising, their QP and metrics
        /// run in parallel; the plans are the same),
        /// 1 to 64; the config's `threads` (default 1, what the tables time) when absent.
        #[arg(long)]
        threads: Option<usize>,
        /// Sampler config (TOML): every key it writes is used (rollouts, seed, threads, the
        /// module switches and start steps, every module's parameters); a flag above
        /// overrides its key only when given.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Output plan file. The plan, plot and scene are replaced together or not at all, and
        /// are refused before planning when two of them are the same file (`--out p.mcap`
        /// beside the default `--mcap`) or one is not a writable regular file (a pipe, a
        /// device, a read-only file).
        #[arg(long, default_value = "plan.json")]
        out: PathBuf,
        /// Plot of all rollouts, the chosen one highlighted (PNG or SVG); beside --out with
        /// the extension .png when absent.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// MCAP file Foxglove shows in 3D; beside --out with the extension .mcap when absent.
        #[arg(long)]
        mcap: Option<PathBuf>,
        /// Backend that runs the student.
        #[arg(long, value_enum, default_value = "flex")]
        backend: Backend,
        /// Print the result as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Reproduce one of the paper's tables from an evaluation config.
    ///
    /// Paths in the config are taken from the current directory (`output` too), except that a
    /// row's `checkpoint` naming a shipped checkpoint (checkpoints/ddpm, checkpoints/mlp, …)
    /// that is not there is the copy compiled into cgd: the shipped configs run from the
    /// repository root and from anywhere else (`cgd sample --help` gives the whole order).
    Eval {
        /// Evaluation config, e.g. configs/eval/table1_id.toml.
        #[arg(long)]
        config: PathBuf,
        /// Output folder (Markdown, CSV, JSON of every plan, and best_known.csv when the
        /// config sets `best_known = true`); defaults to the config's.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Hide the progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Run the same scenarios through several checkpoints side by side.
    Compare {
        /// Checkpoints (two or more; one is refused): directories or shipped names, found as
        /// `cgd sample --checkpoint` finds one.
        #[arg(required = true, num_args = 1..)]
        checkpoints: Vec<PathBuf>,
        /// Scenario distribution: id, ood-goal, ood-tight, id-multi-3, id-multi-5 (3 or 5 obstacles)
        /// or id-forest (the id scene and a forest of 20 more boxes).
        #[arg(long, default_value = "id")]
        dist: String,
        /// Modules, comma-separated: goal,tf,collision,qp,safe (or all, none); `safe` needs `qp`.
        #[arg(long, default_value = "all")]
        modules: String,
        /// Number of scenarios (seeds 0..N), 1 to 100000.
        #[arg(long, default_value_t = 100)]
        scenarios: usize,
        /// Trajectories per query, 1 to 1024.
        #[arg(long, default_value_t = 8)]
        rollouts: usize,
        /// Output folder (table, CSV, cost-distribution plot).
        #[arg(long, default_value = "compare")]
        out: PathBuf,
        /// Also plan every scenario with the expert and report how the rollouts sit among
        /// its demonstrations: distance to the nearest one and modes covered (use with
        /// `--modules none` to see what the student learned before any guide).
        #[arg(long)]
        demonstrations: bool,
    },
    /// Fly it: closed-loop replanning around moving obstacles, one episode per drawn world,
    /// for every row of a simulation config (resumable).
    ///
    /// Each episode ends success, collision, timeout, stuck (the UAV stayed within
    /// `[loop] stuck_radius_m` of one point for `stuck_after_s`, away from the goal) or
    /// failure. The forest tiers: configs/sim/forest-{10,50,100,200}.toml (`[world.forest]`).
    ///
    /// Paths in the config are taken from the current directory, and a row's shipped
    /// checkpoint that is not there is the copy compiled into cgd, as for `cgd eval`.
    Simulate {
        /// Simulation config, e.g. configs/sim/single.toml or configs/sim/forest-50.toml.
        #[arg(long)]
        config: PathBuf,
        /// Run only these rows: indices, slugs or labels, comma-separated.
        #[arg(long, value_delimiter = ',')]
        rows: Vec<String>,
        /// Episodes per row instead of the config's (1 to 100000).
        #[arg(long)]
        episodes: Option<usize>,
        /// Seed of episode 0 instead of the config's (episode i uses seed + i).
        #[arg(long)]
        seed: Option<u64>,
        /// Replanning period Δ (s) instead of the config's: in (0, loop.timeout_s], at most
        /// 100000 replanning instants per episode (timeout_s / period).
        #[arg(long)]
        period: Option<f64>,
        /// Obstacle prediction instead of the config's (`tracked` takes its sensor and filter
        /// from the config's `[loop.tracking]`, which must give `sensor_rate_hz`).
        #[arg(long, value_enum)]
        prediction: Option<PredictionArg>,
        /// `tracked`: 1σ of each measured centre's noise per axis (m) instead of the config's
        /// `[loop.tracking] noise_sigma_m`, in [0, 100].
        #[arg(long)]
        noise_sigma: Option<f64>,
        /// Predicted boxes grow by this bound on how fast an obstacle may stray from its
        /// predicted path (m/s per axis, `[loop.growth] speed_m_s`, in [0, 100]).
        #[arg(long)]
        growth_speed: Option<f64>,
        /// ... and by ½ a τ² for this acceleration bound (m/s² per axis,
        /// `[loop.growth] acceleration_m_s2`, in [0, 1000]).
        #[arg(long)]
        growth_acceleration: Option<f64>,
        /// `tracked`: ... and by this many of the Kalman filter's forecast 1σ
        /// (`[loop.growth] n_sigma`, in [0, 10]).
        #[arg(long)]
        growth_sigma: Option<f64>,
        /// A plan is committed only if it and its hover stay clear this long after its switch
        /// time (s, `[loop] hover_horizon_s`, in (0, 10]).
        #[arg(long)]
        hover_horizon: Option<f64>,
        /// Clock instead of the config's.
        #[arg(long, value_enum)]
        clock: Option<ClockArg>,
        /// Output folder (summary.md/.csv/.json, episodes/ROW/NNN.json); defaults to the config's.
        /// Without --resume, the episodes, summaries and config record an earlier run left there
        /// are cleared first (once everything is checked).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Keep the finished episodes in the output folder (a killed run, more --episodes, other
        /// --rows) and run only the others; refused when they were run with another config
        /// (the folder's config.sha256). The summary keeps the rows --rows leaves out.
        #[arg(long)]
        resume: bool,
        /// Also draw each episode: episodes/ROW/NNN.png (top and side views).
        #[arg(long)]
        plot: bool,
        /// Also write each episode's Foxglove scene: episodes/ROW/NNN.mcap.
        #[arg(long)]
        mcap: bool,
        /// Also keep every agent-frame query the planners were asked (episodes/ROW/queries/
        /// NNN.jsonl, and all of them in queries.jsonl): the states a planner visits, for the
        /// expert to label (`cgd generate` with distribution = "flight"; DAgger).
        #[arg(long)]
        record_queries: bool,
        /// Hide the progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Measure a claim: `far-obstacles` plans `id` queries again with N − 1 static boxes
    /// 15-60 m off the path (the broad phase: such boxes must change no plan and cost little)
    /// and reports, per planner and N, the median and p90 query time, the ratio to N = 1, the
    /// plans equal to N = 1's bit for bit and those certified against every obstacle.
    Bench {
        /// What to measure.
        #[arg(value_enum)]
        what: BenchKind,
        /// Planners, comma-separated: `expert` and checkpoints (directories or shipped names).
        #[arg(long, value_delimiter = ',', default_value = "expert,mlp,ddpm")]
        planners: Vec<String>,
        /// Obstacle counts N, comma-separated (1 is added first when absent: the reference).
        #[arg(long, value_delimiter = ',', default_value = "1,10,50,200,1000")]
        counts: Vec<usize>,
        /// Queries (id seeds 0..Q) per planner and count, 1 to 10000.
        #[arg(long, default_value_t = 20)]
        queries: usize,
        /// The rows as JSON.
        #[arg(long, default_value = "results/bench/far-obstacles.json")]
        out: PathBuf,
    },
}

/// What `cgd bench` measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum BenchKind {
    /// Far obstacles: their cost and that they change no plan.
    FarObstacles,
}

/// Where `cgd simulate` takes the obstacles' predicted paths from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PredictionArg {
    /// The true path.
    Exact,
    /// The last observed centre and velocity, on a line.
    ConstantVelocity,
    /// The centre measured with Gaussian noise at the config's `[loop.tracking]`
    /// sensor_rate_hz (required), a Kalman filter per obstacle, its mean extrapolated.
    Tracked,
}

/// Whether `cgd simulate` charges planning time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ClockArg {
    /// Not charged: deterministic, episodes in parallel.
    Frozen,
    /// Charged: a plan starts at t + max(period, planning time); one episode at a time.
    Wall,
}

/// A failure and the exit code it maps to.
pub enum Failure {
    /// Bad input (file, field, config): exit 2.
    Input(anyhow::Error),
    /// The job ran but its result is not acceptable (collision, violation, infeasible): exit 1.
    Outcome(String),
}

impl From<anyhow::Error> for Failure {
    fn from(e: anyhow::Error) -> Self {
        Failure::Input(e)
    }
}

/// Entry point of the binary.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match commands::run(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Outcome(message)) => {
            eprintln!("{message}");
            ExitCode::from(1)
        }
        Err(Failure::Input(e)) => {
            eprintln!("error: {}", error_line(&e));
            ExitCode::from(2)
        }
    }
}

/// An error and its causes on one line, each cause once: a cause whose text the message
/// already holds (an error type that prints its source and also returns it) is skipped;
/// 300-digit numbers are shortened.
pub fn error_line(e: &anyhow::Error) -> String {
    cgd_io::error_line(&**e)
}

#[cfg(test)]
mod tests {
    use super::error_line;

    #[derive(Debug)]
    struct Wrapper(std::io::Error);

    impl std::fmt::Display for Wrapper {
        // prints its source, as `#[error("{path}: {source}")]` does
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "d.mcap: {}", self.0)
        }
    }

    impl std::error::Error for Wrapper {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn each_cause_is_printed_once_on_one_line() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "gone");
        let e = anyhow::Error::new(Wrapper(io)).context("c.toml");
        assert_eq!(error_line(&e), "c.toml: d.mcap: gone");
        let e = anyhow::anyhow!("x\n  y {}", 1e308);
        assert_eq!(error_line(&e), "x; y 1e308");
    }
}
