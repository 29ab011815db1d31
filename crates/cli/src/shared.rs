//! What the subcommands share: the device a `--backend` names, strict TOML and scenario
//! reading, drawing a scenario from `--dist`/`--seed`, and printing an evaluation.

use std::path::Path;

use anyhow::anyhow;
use cgd_models::{BackendChoice, Device};
use cgd_scenario::{Distribution, DistributionConfig, Scenario};

use crate::Backend;

pub(crate) fn device(backend: Backend) -> anyhow::Result<Device> {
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
pub(crate) fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    Ok(cgd_io::read_toml(path)?)
}

pub(crate) fn draw(dist: &str, seed: u64) -> anyhow::Result<Scenario> {
    let distribution: Distribution = dist.parse().map_err(|e: String| anyhow!("--dist: {e}"))?;
    Ok(DistributionConfig::default().sample(distribution, seed)?)
}

pub(crate) fn load_scenario(path: &Path) -> anyhow::Result<Scenario> {
    Ok(cgd_scenario::load_scenario(path)?)
}

pub(crate) fn print_evaluation(e: &cgd_metrics::Evaluation) {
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
