//! The dispatch: each subcommand's flags turned into its arguments, and the call of its module
//! (`check`, `expert`, `sample`, `simulate`, `train`; shared helpers in `shared`).

use anyhow::anyhow;
use cgd_sampler::ModuleSet;
use cgd_scenario::Distribution;

use crate::check::{check, check_pair, scenario};
use crate::expert::{expert, generate};
use crate::sample::{sample, sampler_config, SampleArgs, SampleFlags, SampleOverrides};
use crate::shared::{device, draw, load_scenario};
use crate::simulate::{simulate, GrowthFlags, SimulateArgs};
use crate::{Command, Failure};

pub fn run(command: Command) -> Result<(), Failure> {
    match command {
        Command::Scenario { dist, seed, out } => scenario(&dist, seed, out.as_deref()),
        Command::Bench {
            what: crate::BenchKind::FarObstacles,
            planners,
            counts,
            queries,
            out,
        } => crate::bench::far_obstacles(
            &planners,
            &counts,
            queries,
            &out,
            &device(crate::Backend::Flex)?,
        ),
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
            let flags = SampleFlags {
                start_step: start_step.is_some() || all_steps,
                rollouts: rollouts.is_some(),
                threads: threads.is_some(),
                inference_steps: inference_steps.is_some(),
            };
            // the student's kind decides the default start step
            let kind = checkpoint
                .meta()
                .map_err(|e| anyhow!("--checkpoint: {e}"))?
                .student_kind;
            let start_step = cgd_sampler::start_step_for(kind, start_step, all_steps)
                .map_err(|e| anyhow!("--all-steps: {} is an MLP: {e}", checkpoint.label()))?;
            let scenario = match scenario {
                Some(path) => load_scenario(&path)?,
                None => draw(&dist, seed.unwrap_or(0))?,
            };
            let sampler = sampler_config(
                config.as_deref(),
                SampleOverrides {
                    seed,
                    rollouts,
                    modules: modules.as_deref(),
                    start_step,
                    inference_steps,
                    scheduler: scheduler.map(Into::into),
                    threads,
                },
                flags.start_step,
            )?;
            sample(SampleArgs {
                checkpoint: &checkpoint,
                scenario: &scenario,
                sampler,
                config: config.as_deref(),
                flags,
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
            noise_sigma,
            growth_speed,
            growth_acceleration,
            growth_sigma,
            hover_horizon,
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
            noise_sigma,
            growth: GrowthFlags {
                speed_m_s: growth_speed,
                acceleration_m_s2: growth_acceleration,
                n_sigma: growth_sigma,
            },
            hover_horizon,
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
            if checkpoints.len() < 2 {
                return Err(anyhow!(
                    "compare: give two or more checkpoints to compare, got {} (`cgd sample --checkpoint` plans with one)",
                    checkpoints.len()
                )
                .into());
            }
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
            if rollouts == 0 || rollouts > cgd_sampler::MAX_ROLLOUTS {
                return Err(anyhow!(
                    "--rollouts: must be in 1..={}, got {rollouts}",
                    cgd_sampler::MAX_ROLLOUTS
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
