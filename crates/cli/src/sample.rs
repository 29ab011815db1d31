//! `cgd sample`: one query of a student through the guided sampler, written as a plan with
//! its plot and Foxglove scene beside it (all or none).

use std::path::Path;

use anyhow::anyhow;
use cgd_metrics::describe_failure;
use cgd_models::Device;
use cgd_sampler::{ModuleSet, PlanStatus, Planner, SamplerConfig};
use cgd_scenario::Scenario;
use cgd_trajectory::Trajectory;

use crate::shared::print_evaluation;
use crate::Failure;

/// Which of the flags that override a sampler config's keys were given.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct SampleFlags {
    /// `--start-step` or `--all-steps`.
    pub(crate) start_step: bool,
    pub(crate) rollouts: bool,
    pub(crate) threads: bool,
    pub(crate) inference_steps: bool,
}

/// The flags of `cgd sample` that set a sampler config's keys; `None`: not given.
pub(crate) struct SampleOverrides<'a> {
    pub(crate) seed: Option<u64>,
    pub(crate) rollouts: Option<usize>,
    pub(crate) modules: Option<&'a str>,
    /// The guides' start step: the flag's, or the default for the student's kind.
    pub(crate) start_step: Option<usize>,
    pub(crate) inference_steps: Option<usize>,
    pub(crate) scheduler: Option<cgd_models::SchedulerKind>,
    pub(crate) threads: Option<usize>,
}

/// The sampler config of `cgd sample`: each key is the flag's when given, else the config
/// file's when it writes the key, else the default. The guides' start step (`start_step`:
/// the flag's or the student's default) replaces a guide's only when the flag was given
/// (`start_step_given`) or the file does not write that guide's `start_step`.
pub(crate) fn sampler_config(
    path: Option<&Path>,
    flags: SampleOverrides<'_>,
    start_step_given: bool,
) -> anyhow::Result<SamplerConfig> {
    let (mut sampler, written) = match path {
        Some(path) => {
            let text = cgd_io::read_to_string_limited(path, cgd_io::MAX_INPUT_BYTES)
                .map_err(|e| anyhow!("{}: {e}", path.display()))?;
            let sampler: SamplerConfig = cgd_io::parse_toml(&text, &path.display().to_string())?;
            let table: toml::Table = text
                .parse()
                .map_err(|e| anyhow!("{}: {e}", path.display()))?;
            (sampler, table)
        }
        None => (SamplerConfig::default(), toml::Table::new()),
    };
    if let Some(modules) = flags.modules {
        let set: ModuleSet = modules
            .parse()
            .map_err(|e: String| anyhow!("--modules: {e}"))?;
        sampler.goal_conditioning.enabled = set.goal;
        sampler.tf_guide.enabled = set.tf;
        sampler.collision_guide.enabled = set.collision;
        sampler.qp_enabled = set.qp;
        sampler.safe.enabled = set.safe;
    }
    let writes_start = |guide: &str| {
        written
            .get(guide)
            .and_then(|t| t.as_table())
            .is_some_and(|t| t.contains_key("start_step"))
    };
    for (guide, switch) in [
        ("goal_conditioning", &mut sampler.goal_conditioning),
        ("tf_guide", &mut sampler.tf_guide),
        ("collision_guide", &mut sampler.collision_guide),
    ] {
        if start_step_given || !writes_start(guide) {
            switch.start_step = flags.start_step;
        }
    }
    if let Some(seed) = flags.seed {
        sampler.seed = seed;
    }
    if let Some(rollouts) = flags.rollouts {
        sampler.rollouts = rollouts;
    }
    if flags.inference_steps.is_some() {
        sampler.inference_steps = flags.inference_steps;
    }
    if let Some(kind) = flags.scheduler {
        sampler.inference_scheduler = Some(kind);
    }
    if let Some(threads) = flags.threads {
        sampler.threads = threads;
    }
    Ok(sampler)
}

pub(crate) struct SampleArgs<'a> {
    pub(crate) checkpoint: &'a cgd_models::CheckpointSource,
    pub(crate) scenario: &'a Scenario,
    pub(crate) sampler: SamplerConfig,
    /// The sampler config file, when one was given (errors about its keys name it).
    pub(crate) config: Option<&'a Path>,
    pub(crate) flags: SampleFlags,
    pub(crate) out: &'a Path,
    pub(crate) plot: &'a Path,
    pub(crate) mcap: &'a Path,
    pub(crate) device: Device,
    pub(crate) json: bool,
}

/// How an output was named on the command line: `flag`, or its default beside `--out`.
fn output_label(flag: &str, path: &Path, out: &Path, extension: &str) -> String {
    if path == out.with_extension(extension) {
        format!("{flag} (default: beside --out)")
    } else {
        flag.to_string()
    }
}

pub(crate) fn sample(args: SampleArgs<'_>) -> Result<(), Failure> {
    // three distinct, replaceable outputs, or nothing is planned and nothing written
    let plot_label = output_label("--plot", args.plot, args.out, "png");
    let mcap_label = output_label("--mcap", args.mcap, args.out, "mcap");
    cgd_io::check_distinct_outputs(&[
        ("--out", args.out),
        (plot_label.as_str(), args.plot),
        (mcap_label.as_str(), args.mcap),
    ])
    .map_err(anyhow::Error::from)?;
    let mut planner = Planner::from_source(args.checkpoint, args.sampler.clone(), &args.device)
        .map_err(|e| match e {
            // a key a flag set names the flag; one the config file set names the file
            cgd_sampler::SamplerError::Config { field, reason } => {
                let f = args.flags;
                let flag = match field.as_str() {
                    s if s.ends_with("start_step") && f.start_step => Some("--start-step"),
                    "rollouts" if f.rollouts => Some("--rollouts"),
                    "threads" if f.threads => Some("--threads"),
                    "inference_steps" if f.inference_steps => Some("--inference-steps"),
                    s if s.ends_with("start_step") && args.config.is_none() => Some("--start-step"),
                    _ => None,
                };
                match (flag, args.config) {
                    (Some(flag), _) => anyhow!("{flag}: {reason}"),
                    (None, Some(path)) => {
                        anyhow!("{}: field `{field}`: {reason}", path.display())
                    }
                    (None, None) => anyhow!("sampler: field `{field}`: {reason}"),
                }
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
    let out_tmp = staged.stage(args.out).map_err(anyhow::Error::from)?;
    let plot_tmp = staged.stage(args.plot).map_err(anyhow::Error::from)?;
    let mcap_tmp = staged.stage(args.mcap).map_err(anyhow::Error::from)?;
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
