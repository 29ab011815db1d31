//! `cgd scenario` and `cgd check`: draw a scenario; check a plan file (one or many, with or
//! without metrics) or a scenario + trajectory pair by the exact test, never trusting the
//! file's own claims.

use std::path::Path;

use anyhow::{anyhow, Context};
use cgd_metrics::{PlanJson, TrajectoryJson};
use cgd_scenario::{Scenario, ScenarioJson};
use cgd_trajectory::Trajectory;

use crate::shared::{draw, load_scenario, print_evaluation};
use crate::Failure;

pub(crate) fn scenario(dist: &str, seed: u64, out: Option<&Path>) -> Result<(), Failure> {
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

pub(crate) fn check(path: &Path, as_json: bool) -> Result<(), Failure> {
    // a plans array may be large (a table's plans/ROW.json); a device or FIFO is refused
    let text = cgd_io::read_to_string_limited(path, cgd_io::MAX_DATA_BYTES)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    if text.trim_start().starts_with('[') {
        return check_many(path, &text, as_json);
    }
    let parsed =
        cgd_metrics::parse_plan(&text, &path.display().to_string()).map_err(anyhow::Error::from)?;
    check_one(path, parsed, as_json)
}

/// A plan given as a scenario file and a trajectory file (no metrics, no certificate).
pub(crate) fn check_pair(
    scenario_path: &Path,
    trajectory_path: &Path,
    as_json: bool,
) -> Result<(), Failure> {
    let scenario = load_scenario(scenario_path)?;
    let source = trajectory_path.display().to_string();
    let text = cgd_io::read_to_string_limited(trajectory_path, cgd_io::MAX_INPUT_BYTES)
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
pub(crate) fn check_many(path: &Path, text: &str, as_json: bool) -> Result<(), Failure> {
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

pub(crate) fn check_one(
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
