//! The subcommands' bodies: each reads its inputs, runs one library call and writes its outputs.
//!
//! One file, though over 600 lines: it is the binary's only glue, one short function per
//! subcommand that all share the same error type, file helpers and printing; splitting it by
//! subcommand is part of the restructuring issue (#13).

use std::path::Path;

use anyhow::{anyhow, Context};
use cgd_metrics::{describe_failure, PlanJson, TrajectoryJson};
use cgd_models::{BackendChoice, Device};
use cgd_sampler::{ModuleSet, PlanStatus, Planner, SamplerConfig};
use cgd_scenario::{Distribution, DistributionConfig, Scenario, ScenarioJson};
use cgd_trajectory::Trajectory;

use crate::{Backend, ClockArg, Command, Failure, PredictionArg};

pub fn run(command: Command) -> Result<(), Failure> {
    match command {
        Command::Scenario { dist, seed, out } => scenario(&dist, seed, out.as_deref()),
        Command::Check {
            plan,
            scenario,
            trajectory,
            json,
        } => match (plan, scenario, trajectory) {
            (Some(plan), _, _) => check(&plan, json),
            (None, Some(scenario), Some(trajectory)) => check_pair(&scenario, &trajectory, json),
            _ => Err(anyhow!("check: give a plan file, or --scenario and --trajectory").into()),
        },
        Command::Expert {
            scenario,
            all,
            out,
            plot,
            config,
        } => expert(&scenario, all, &out, plot.as_deref(), config.as_deref()),
        Command::Generate {
            config,
            shard,
            quiet,
        } => generate(&config, shard.as_deref(), !quiet),
        Command::Train {
            config,
            resume,
            overwrite,
            out,
            allow_truncated,
            backend,
        } => crate::train::train(crate::train::TrainArgs {
            config: &config,
            out: out.as_deref(),
            resume,
            overwrite,
            allow_truncated,
            device: device(backend)?,
        }),
        Command::Sample {
            checkpoint,
            scenario,
            dist,
            seed,
            rollouts,
            modules,
            start_step,
            all_steps,
            inference_steps,
            scheduler,
            threads,
            config,
            out,
            plot,
            mcap,
            backend,
            json,
        } => {
            // files derived from the plan go beside it unless named
            let plot = plot.unwrap_or_else(|| out.with_extension("png"));
            let mcap = mcap.unwrap_or_else(|| out.with_extension("mcap"));
            let checkpoint = cgd_models::CheckpointSource::resolve(&checkpoint)
                .map_err(|e| anyhow!("--checkpoint: {e}"))?;
            // the student's kind decides the default start step
            let kind = checkpoint
                .meta()
                .map_err(|e| anyhow!("--checkpoint: {e}"))?
                .student_kind;
            let start_step = cgd_sampler::start_step_for(kind, start_step, all_steps)
                .map_err(|e| anyhow!("--all-steps: {} is an MLP: {e}", checkpoint.label()))?;
            let scenario = match scenario {
                Some(path) => load_scenario(&path)?,
                None => draw(&dist, seed)?,
            };
            let mut sampler = match config {
                Some(path) => read_toml::<SamplerConfig>(&path)?,
                None => SamplerConfig::default(),
            };
            let modules: ModuleSet = modules
                .parse()
                .map_err(|e: String| anyhow!("--modules: {e}"))?;
            sampler = sampler.with_modules(modules, start_step);
            sampler.rollouts = rollouts;
            sampler.seed = seed;
            if inference_steps.is_some() {
                sampler.inference_steps = inference_steps;
            }
            if let Some(kind) = scheduler {
                sampler.inference_scheduler = Some(kind.into());
            }
            if let Some(threads) = threads {
                sampler.threads = threads;
            }
            sample(SampleArgs {
                checkpoint: &checkpoint,
                scenario: &scenario,
                sampler,
                out: &out,
                plot: &plot,
                mcap: &mcap,
                device: device(backend)?,
                json,
            })
        }
        Command::Eval { config, out, quiet } => {
            let config = cgd_eval::EvalConfig::load(&config).map_err(anyhow::Error::from)?;
            let out = out.unwrap_or_else(|| config.output.clone());
            let _lock = cgd_io::OutputLock::for_dir(&out).map_err(anyhow::Error::from)?;
            let report = cgd_eval::run_eval(&config, &out, !quiet).map_err(anyhow::Error::from)?;
            println!("{}", report.markdown());
            println!("wrote {}", out.display());
            Ok(())
        }
        Command::Simulate {
            config,
            rows,
            episodes,
            seed,
            period,
            prediction,
            clock,
            out,
            resume,
            plot,
            mcap,
            record_queries,
            quiet,
        } => simulate(SimulateArgs {
            config: &config,
            rows,
            episodes,
            seed,
            period,
            prediction,
            clock,
            out,
            resume,
            plot,
            mcap,
            record_queries,
            progress: !quiet,
        }),
        Command::Compare {
            checkpoints,
            dist,
            modules,
            scenarios,
            rollouts,
            out,
            demonstrations,
        } => {
            let modules: ModuleSet = modules
                .parse()
                .map_err(|e: String| anyhow!("--modules: {e}"))?;
            let distribution: Distribution =
                dist.parse().map_err(|e: String| anyhow!("--dist: {e}"))?;
            if scenarios == 0 || scenarios > cgd_eval::config::MAX_SCENARIOS {
                return Err(anyhow!(
                    "--scenarios: must be in 1..={}, got {scenarios}",
                    cgd_eval::config::MAX_SCENARIOS
                )
                .into());
            }
            let _lock = cgd_io::OutputLock::for_dir(&out).map_err(anyhow::Error::from)?;
            let report = cgd_eval::compare(
                &cgd_eval::CompareConfig {
                    checkpoints,
                    distribution,
                    modules,
                    scenarios,
                    rollouts,
                    demonstrations,
                },
                &out,
                true,
            )
            .map_err(anyhow::Error::from)?;
            println!("{}", report.markdown());
            println!("wrote {}", out.display());
            Ok(())
        }
    }
}

pub fn device(backend: Backend) -> anyhow::Result<Device> {
    match backend {
        Backend::Flex => Ok(BackendChoice::Flex.device()),
        Backend::Ndarray => {
            #[cfg(feature = "ndarray")]
            {
                Ok(BackendChoice::Ndarray.device())
            }
            #[cfg(not(feature = "ndarray"))]
            {
                Err(anyhow!(
                    "--backend ndarray: this build has no ndarray backend; rebuild with `--features ndarray`"
                ))
            }
        }
    }
}

/// Reads a TOML file strictly (unknown keys are refused by the type's serde attributes); an
/// error is one line naming the file and the field.
pub fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    Ok(cgd_io::read_toml(path)?)
}

fn draw(dist: &str, seed: u64) -> anyhow::Result<Scenario> {
    let distribution: Distribution = dist.parse().map_err(|e: String| anyhow!("--dist: {e}"))?;
    Ok(DistributionConfig::default().sample(distribution, seed)?)
}

fn load_scenario(path: &Path) -> anyhow::Result<Scenario> {
    Ok(cgd_scenario::load_scenario(path)?)
}

fn scenario(dist: &str, seed: u64, out: Option<&Path>) -> Result<(), Failure> {
    let s = draw(dist, seed)?;
    match out {
        Some(path) => {
            cgd_scenario::save_scenario(path, &s).map_err(anyhow::Error::from)?;
            eprintln!("wrote {}", path.display());
        }
        None => println!(
            "{}",
            serde_json::to_string_pretty(&ScenarioJson::from_scenario(&s))
                .map_err(anyhow::Error::from)?
        ),
    }
    Ok(())
}

fn check(path: &Path, as_json: bool) -> Result<(), Failure> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    if text.trim_start().starts_with('[') {
        return check_many(path, &text, as_json);
    }
    let parsed =
        cgd_metrics::parse_plan(&text, &path.display().to_string()).map_err(anyhow::Error::from)?;
    check_one(path, parsed, as_json)
}

/// A plan given as a scenario file and a trajectory file (no metrics, no certificate).
fn check_pair(scenario_path: &Path, trajectory_path: &Path, as_json: bool) -> Result<(), Failure> {
    let scenario = load_scenario(scenario_path)?;
    let source = trajectory_path.display().to_string();
    let text = std::fs::read_to_string(trajectory_path)
        .with_context(|| format!("{source}: cannot read"))?;
    let json: TrajectoryJson =
        cgd_scenario::file::parse_json(&text, &source).map_err(anyhow::Error::from)?;
    let trajectory = json.to_trajectory(&source).map_err(anyhow::Error::from)?;
    let plan = PlanJson {
        scenario: cgd_scenario::file::ScenarioJson::from_scenario(&scenario),
        trajectory: json,
        metrics: None,
        certificate: None,
        extra: serde_json::Map::new(),
    };
    check_one(trajectory_path, (plan, scenario, trajectory), as_json)
}

/// Every plan of a JSON array (a table's plans file): each checked as one plan, then a tally.
fn check_many(path: &Path, text: &str, as_json: bool) -> Result<(), Failure> {
    let values: Vec<serde_json::Value> =
        serde_json::from_str(text).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let mut failed = Vec::new();
    for (i, value) in values.iter().enumerate() {
        let source = format!("{}[{i}]", path.display());
        let parsed =
            cgd_metrics::parse_plan(&value.to_string(), &source).map_err(anyhow::Error::from)?;
        if let Err(Failure::Outcome(reason)) = check_one(Path::new(&source), parsed, as_json) {
            failed.push(reason);
        }
    }
    eprintln!(
        "{}: {} plans checked, {} failed",
        path.display(),
        values.len(),
        failed.len()
    );
    if failed.is_empty() {
        Ok(())
    } else {
        Err(Failure::Outcome(failed.join("\n")))
    }
}

fn check_one(
    path: &Path,
    (plan, scenario, trajectory): (PlanJson, Scenario, Trajectory),
    as_json: bool,
) -> Result<(), Failure> {
    let report = cgd_metrics::check_plan(&plan, &scenario, &trajectory);
    let e = &report.evaluation;
    if as_json {
        println!(
            "{}",
            serde_json::to_string(&report.json()).map_err(anyhow::Error::from)?
        );
    } else {
        print_evaluation(e);
        println!(
            "min clearance {:.4} m  deepest penetration {:.4} m  time inside {:.4} s  certificate {}",
            e.safety.min_clearance_m,
            e.safety.max_penetration_m,
            e.safety.time_inside_s,
            report.certificate_status()
        );
    }
    for w in &report.warnings {
        eprintln!("warning: {}: {w}", path.display());
    }
    if report.passed() {
        Ok(())
    } else {
        Err(Failure::Outcome(format!(
            "{}: {}",
            path.display(),
            report.failures.join("; ")
        )))
    }
}

fn print_evaluation(e: &cgd_metrics::Evaluation) {
    let c = &e.cost;
    println!(
        "cost {:.3}  (jerk {:.4}, yaw {:.4}, time {:.3}, goal {:.3}, fov {:.3})",
        c.total, c.jerk, c.yaw, c.time, c.goal, c.fov
    );
    println!(
        "collision {}  dynamic violation {}",
        e.collision, e.dynamic_violation
    );
    let u = &e.control_point_usage;
    println!(
        "limit use (control points): velocity {:.0} %, acceleration {:.0} %, jerk {:.0} %, yaw rate {:.0} %",
        100.0 * u.velocity,
        100.0 * u.acceleration,
        100.0 * u.jerk,
        100.0 * u.yaw_rate
    );
}

fn expert(
    scenario_path: &Path,
    all: bool,
    out: &Path,
    plot: Option<&Path>,
    config: Option<&Path>,
) -> Result<(), Failure> {
    let scenario = load_scenario(scenario_path)?;
    let config = match config {
        Some(path) => read_toml::<cgd_expert::ExpertConfig>(path)?,
        None => cgd_expert::ExpertConfig::default(),
    };
    let outcome = match cgd_expert::plan(&scenario, &config) {
        Ok(outcome) => outcome,
        Err(cgd_expert::ExpertError::Infeasible { reason, stats }) => {
            return Err(Failure::Outcome(format!(
                "{}: infeasible: {reason} ({} QP solves, {} solver failures)",
                scenario_path.display(),
                stats.qp_solves,
                stats.solver_failures
            )))
        }
        Err(e) => return Err(Failure::Input(e.into())),
    };
    for (i, d) in outcome.demonstrations.iter().enumerate() {
        println!(
            "mode {i} ({}): cost {:.3}, t_f {:.3} s, collision {}, violation {}",
            d.mode,
            d.evaluation.cost.total,
            d.trajectory.t_final_s(),
            d.evaluation.collision,
            d.evaluation.dynamic_violation
        );
    }
    println!(
        "{} modes in {:.1} ms ({} QP solves, {} solver failures)",
        outcome.demonstrations.len(),
        outcome.stats.wall_time_ms,
        outcome.stats.qp_solves,
        outcome.stats.solver_failures
    );
    let Some(plan) = cgd_expert::plan_file(&scenario, &outcome, &config, all) else {
        return Err(Failure::Outcome(format!(
            "{}: the expert returned no demonstration",
            scenario_path.display()
        )));
    };
    // the plan and its plot replace their targets together, or neither does
    let mut staged = cgd_io::StagedOutputs::new();
    let out_tmp = staged
        .stage(out)
        .with_context(|| format!("{}: cannot write beside it", out.display()))?;
    cgd_metrics::save_plan(&out_tmp, &plan).map_err(|e| anyhow!("{}: {e}", out.display()))?;
    if let Some(plot) = plot {
        let plot_tmp = staged
            .stage(plot)
            .with_context(|| format!("{}: cannot write beside it", plot.display()))?;
        let trajectories: Vec<Trajectory> = outcome
            .demonstrations
            .iter()
            .map(|d| d.trajectory.clone())
            .collect();
        cgd_viz::plot_trajectories(
            &plot_tmp,
            &scenario,
            &trajectories,
            Some(0),
            "expert: every mode",
        )
        .map_err(|e| anyhow!("{}: {e}", plot.display()))?;
    }
    staged.commit().map_err(anyhow::Error::from)?;
    println!("wrote {}", out.display());
    if let Some(plot) = plot {
        println!("wrote {}", plot.display());
    }
    Ok(())
}

fn generate(config_path: &Path, shard: Option<&str>, progress: bool) -> Result<(), Failure> {
    let mut config = cgd_dataset::DatasetConfig::load(config_path).map_err(anyhow::Error::from)?;
    if let Some(text) = shard {
        let shard: cgd_dataset::Shard = text.parse().map_err(|e| anyhow!("--shard: {e}"))?;
        shard.fits(config.scenarios).map_err(|e| {
            anyhow!(
                "--shard {shard}: {e} ({}: `scenarios` = {})",
                config_path.display(),
                config.scenarios
            )
        })?;
        config.shard = Some(shard);
    }
    let summary = cgd_dataset::generate(&config, progress).map_err(anyhow::Error::from)?;
    let which = match config.shard {
        Some(shard) => {
            format!(
                " (shard {shard}: {} of {})",
                cgd_dataset::shard::describe_range(&config.scenario_range()),
                config.scenarios
            )
        }
        None => String::new(),
    };
    if summary.already_complete {
        println!(
            "{}{which} is already complete: nothing to do",
            summary.output.display()
        );
    } else {
        println!(
            "wrote {}{which}: {} scenarios, {} solved, {} infeasible, {} demonstrations ({} resumed), {:.1} s",
            summary.output.display(),
            summary.scenarios,
            summary.solved,
            summary.infeasible,
            summary.demonstrations,
            summary.resumed,
            summary.elapsed_s
        );
    }
    Ok(())
}

struct SampleArgs<'a> {
    checkpoint: &'a cgd_models::CheckpointSource,
    scenario: &'a Scenario,
    sampler: SamplerConfig,
    out: &'a Path,
    plot: &'a Path,
    mcap: &'a Path,
    device: Device,
    json: bool,
}

fn sample(args: SampleArgs<'_>) -> Result<(), Failure> {
    let mut planner = Planner::from_source(args.checkpoint, args.sampler.clone(), &args.device)
        .map_err(|e| match e {
            // these two always come from the command line (they override the config's)
            cgd_sampler::SamplerError::Config { field, reason }
                if field.ends_with("start_step") =>
            {
                anyhow!("--start-step: {reason}")
            }
            cgd_sampler::SamplerError::Config { field, reason } if field == "rollouts" => {
                anyhow!("--rollouts: {reason}")
            }
            cgd_sampler::SamplerError::Config { field, reason } if field == "threads" => {
                anyhow!("--threads: {reason}")
            }
            // the checkpoint's own files (weights missing or changed)
            cgd_sampler::SamplerError::Model(e) => {
                anyhow!("--checkpoint: {}", cgd_io::error_line(&e))
            }
            e => anyhow::Error::from(e),
        })?;
    for w in planner.load_warnings() {
        eprintln!("warning: {w}");
    }
    let modules = args.sampler.modules();
    let plan = planner
        .plan_seeded(args.scenario, args.sampler.seed)
        .map_err(anyhow::Error::from)?;
    for w in &plan.warnings {
        eprintln!("warning: {w}");
    }
    let t = &plan.timing;
    let label = args.checkpoint.label();
    let (Some(best), Some(plan_file)) = (
        plan.best_rollout(),
        planner.plan_file(&plan, args.scenario, &label),
    ) else {
        return Err(Failure::Outcome(format!(
            "no trajectory: every rollout failed ({})",
            plan.warnings.join("; ")
        )));
    };
    let Some(evaluation) = best.evaluation.as_ref() else {
        return Err(Failure::Outcome(
            "the chosen rollout has no trajectory".into(),
        ));
    };
    let status = plan.status.name();
    // Every output goes to a temporary first; they replace the targets together, only when
    // all three were written.
    let mut staged = cgd_io::StagedOutputs::new();
    let stage = |staged: &mut cgd_io::StagedOutputs, target: &Path| {
        staged
            .stage(target)
            .with_context(|| format!("{}: cannot write beside it", target.display()))
    };
    let out_tmp = stage(&mut staged, args.out)?;
    let plot_tmp = stage(&mut staged, args.plot)?;
    let mcap_tmp = stage(&mut staged, args.mcap)?;
    cgd_metrics::save_plan(&out_tmp, &plan_file)
        .map_err(|e| anyhow!("{}: {}", args.out.display(), e))?;
    let trajectories: Vec<Trajectory> = plan
        .rollouts
        .iter()
        .filter_map(|r| r.trajectory.clone())
        .collect();
    let highlight = plan
        .rollouts
        .iter()
        .take(plan.best.unwrap_or(0))
        .filter(|r| r.trajectory.is_some())
        .count();
    cgd_viz::plot_trajectories(
        &plot_tmp,
        args.scenario,
        &trajectories,
        Some(highlight),
        &format!(
            "cgd sample: {} rollouts, modules {}",
            trajectories.len(),
            modules.label()
        ),
    )
    .map_err(|e| anyhow!("{}: {}", args.plot.display(), e))?;
    cgd_viz::write_plan_mcap(&mcap_tmp, &plan_file, &trajectories, Some(highlight))
        .map_err(|e| anyhow!("{}: {}", args.mcap.display(), e))?;
    staged.commit().map_err(anyhow::Error::from)?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&plan_file).map_err(anyhow::Error::from)?
        );
    } else {
        println!(
            "{} rollouts, modules {}, status {status}",
            plan.rollouts.len(),
            modules.label()
        );
        print_evaluation(evaluation);
        let certified = plan
            .rollouts
            .iter()
            .filter(|r| r.certificate.is_some())
            .count();
        println!(
            "min clearance {:.4} m; certificate {} ({certified} of {} rollouts certified by the safe QP)",
            evaluation.safety.min_clearance_m,
            if best.certificate.is_some() {
                "written (cgd check verifies it)"
            } else {
                "absent"
            },
            plan.rollouts.len()
        );
        println!(
            "time {:.2} ms: network {:.2}, goal {:.3}, t_f guide {:.3}, collision guide {:.3}, QP {:.2}, metrics {:.2}",
            t.total_ms, t.network_ms, t.goal_ms, t.tf_guide_ms, t.collision_guide_ms, t.qp_ms, t.metrics_ms
        );
        println!(
            "wrote {}, {}, {}",
            args.out.display(),
            args.plot.display(),
            args.mcap.display()
        );
    }
    match plan.status {
        PlanStatus::Feasible => Ok(()),
        _ => Err(Failure::Outcome(format!(
            "no feasible rollout: the best one {} (kept in {}, marked status `{status}`)",
            describe_failure(evaluation),
            args.out.display()
        ))),
    }
}

struct SimulateArgs<'a> {
    config: &'a Path,
    rows: Vec<String>,
    episodes: Option<usize>,
    seed: Option<u64>,
    period: Option<f64>,
    prediction: Option<PredictionArg>,
    clock: Option<ClockArg>,
    out: Option<std::path::PathBuf>,
    resume: bool,
    plot: bool,
    mcap: bool,
    record_queries: bool,
    progress: bool,
}

/// `cgd simulate`: the config, the flags over it, the run, the table.
fn simulate(args: SimulateArgs<'_>) -> Result<(), Failure> {
    let mut config = cgd_sim::SimConfig::load(args.config).map_err(anyhow::Error::from)?;
    if let Some(n) = args.episodes {
        config.episodes =
            cgd_sim::config::checked_episodes(n).map_err(|e| anyhow!("--episodes: {e}"))?;
    }
    if let Some(s) = args.seed {
        config.seed = s;
    }
    if let Some(p) = args.period {
        if !(p.is_finite() && p > 0.0) {
            return Err(
                anyhow!("--period (loop.period_s): must be positive and finite, got {p}").into(),
            );
        }
        config.loop_.period_s = p;
    }
    if let Some(p) = args.prediction {
        config.loop_.prediction = match p {
            PredictionArg::Exact => cgd_sim::Prediction::Exact,
            PredictionArg::ConstantVelocity => cgd_sim::Prediction::ConstantVelocity,
        };
    }
    if let Some(c) = args.clock {
        config.loop_.clock = match c {
            ClockArg::Frozen => cgd_sim::Clock::Frozen,
            ClockArg::Wall => cgd_sim::Clock::Wall,
        };
    }
    if args.record_queries {
        config.loop_.record_queries = true;
    }
    config.validate(args.config).map_err(anyhow::Error::from)?;
    for w in config.warnings() {
        eprintln!("warning: {w}");
    }
    let out = args.out.unwrap_or_else(|| config.output.clone());
    let _lock = cgd_io::OutputLock::for_dir(&out).map_err(anyhow::Error::from)?;
    let report = cgd_sim::run_simulation(
        &config,
        &out,
        &cgd_sim::RunOptions {
            resume: args.resume,
            progress: args.progress,
            rows: args.rows,
            plot: args.plot,
            mcap: args.mcap,
            config_name: args.config.display().to_string(),
        },
    )
    .map_err(anyhow::Error::from)?;
    println!("{}", report.markdown());
    println!("wrote {}", out.display());
    Ok(())
}
