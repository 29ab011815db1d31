//! `cgd simulate`: the config, the flags over it, the closed-loop run, the table.

use std::path::Path;

use anyhow::anyhow;

use crate::{ClockArg, Failure, PredictionArg};

pub(crate) struct SimulateArgs<'a> {
    pub(crate) config: &'a Path,
    pub(crate) rows: Vec<String>,
    pub(crate) episodes: Option<usize>,
    pub(crate) seed: Option<u64>,
    pub(crate) period: Option<f64>,
    pub(crate) prediction: Option<PredictionArg>,
    pub(crate) noise_sigma: Option<f64>,
    pub(crate) growth: GrowthFlags,
    pub(crate) hover_horizon: Option<f64>,
    pub(crate) clock: Option<ClockArg>,
    pub(crate) out: Option<std::path::PathBuf>,
    pub(crate) resume: bool,
    pub(crate) plot: bool,
    pub(crate) mcap: bool,
    pub(crate) record_queries: bool,
    pub(crate) progress: bool,
}

/// `--growth-speed`, `--growth-acceleration`, `--growth-sigma`: each sets its `[loop.growth]`
/// field (the table is added when the config has none).
#[derive(Default)]
pub(crate) struct GrowthFlags {
    pub(crate) speed_m_s: Option<f64>,
    pub(crate) acceleration_m_s2: Option<f64>,
    pub(crate) n_sigma: Option<f64>,
}

impl GrowthFlags {
    fn any(&self) -> bool {
        self.speed_m_s.is_some() || self.acceleration_m_s2.is_some() || self.n_sigma.is_some()
    }
}

/// `cgd simulate`: the config, the flags over it, the run, the table.
pub(crate) fn simulate(args: SimulateArgs<'_>) -> Result<(), Failure> {
    let mut config = cgd_sim::SimConfig::load(args.config).map_err(anyhow::Error::from)?;
    if let Some(n) = args.episodes {
        config.episodes =
            cgd_sim::config::checked_episodes(n).map_err(|e| anyhow!("--episodes: {e}"))?;
    }
    if let Some(s) = args.seed {
        config.seed = s;
    }
    if let Some(p) = args.period {
        config.loop_.period_s = p;
    }
    if let Some(p) = args.prediction {
        config.loop_.prediction = match p {
            PredictionArg::Exact => cgd_sim::Prediction::Exact,
            PredictionArg::ConstantVelocity => cgd_sim::Prediction::ConstantVelocity,
            PredictionArg::Tracked => cgd_sim::Prediction::Tracked,
        };
    }
    if let Some(sigma) = args.noise_sigma {
        config
            .loop_
            .tracking
            .get_or_insert_with(Default::default)
            .noise_sigma_m = sigma;
    }
    if args.growth.any() {
        let growth = config.loop_.growth.get_or_insert_with(Default::default);
        if let Some(v) = args.growth.speed_m_s {
            growth.speed_m_s = v;
        }
        if let Some(v) = args.growth.acceleration_m_s2 {
            growth.acceleration_m_s2 = v;
        }
        if let Some(v) = args.growth.n_sigma {
            growth.n_sigma = v;
        }
    }
    if let Some(h) = args.hover_horizon {
        config.loop_.hover_horizon_s = h;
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
    // the file was valid as written: what fails now is a flag's doing, and names the flag
    config
        .validate(args.config)
        .map_err(|e| blame_flag(e, &args))?;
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

/// A config error after the flags were applied, naming the flag that set the field (`--period`
/// for `loop.period_s`, `--seed` or else `--episodes` for `seed + episodes`), not the file.
fn blame_flag(e: cgd_sim::SimError, args: &SimulateArgs<'_>) -> anyhow::Error {
    let cgd_sim::SimError::Config { field, reason, .. } = &e else {
        return e.into();
    };
    let flag = match field.as_str() {
        "loop.period_s" if args.period.is_some() => Some("--period"),
        "episodes" if args.episodes.is_some() => Some("--episodes"),
        "seed" if args.seed.is_some() => Some("--seed"),
        "seed" if args.episodes.is_some() => Some("--episodes"),
        "loop.tracking.noise_sigma_m" if args.noise_sigma.is_some() => Some("--noise-sigma"),
        "loop.growth.speed_m_s" if args.growth.speed_m_s.is_some() => Some("--growth-speed"),
        "loop.growth.acceleration_m_s2" if args.growth.acceleration_m_s2.is_some() => {
            Some("--growth-acceleration")
        }
        "loop.growth.n_sigma" if args.growth.n_sigma.is_some() => Some("--growth-sigma"),
        "loop.hover_horizon_s" if args.hover_horizon.is_some() => Some("--hover-horizon"),
        _ => None,
    };
    match flag {
        Some(flag) => anyhow!("{flag} ({field}): {reason}"),
        None => e.into(),
    }
}
