//! `cgd expert` and `cgd generate`: one expert plan for a scenario, and a demonstration data
//! set (whole or one shard, resumable).

use std::path::Path;

use anyhow::anyhow;
use cgd_trajectory::Trajectory;

use crate::shared::{load_scenario, read_toml};
use crate::Failure;

pub(crate) fn expert(
    scenario_path: &Path,
    all: bool,
    out: &Path,
    plot: Option<&Path>,
    config: Option<&Path>,
) -> Result<(), Failure> {
    let mut outputs = vec![("--out", out)];
    outputs.extend(plot.map(|p| ("--plot", p)));
    cgd_io::check_distinct_outputs(&outputs).map_err(anyhow::Error::from)?;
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
    let out_tmp = staged.stage(out).map_err(anyhow::Error::from)?;
    cgd_metrics::save_plan(&out_tmp, &plan).map_err(|e| anyhow!("{}: {e}", out.display()))?;
    if let Some(plot) = plot {
        let plot_tmp = staged.stage(plot).map_err(anyhow::Error::from)?;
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

pub(crate) fn generate(
    config_path: &Path,
    shard: Option<&str>,
    progress: bool,
) -> Result<(), Failure> {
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
