//! The rows of a simulation: each config row resolved (its label, slug, and how to make its
//! planner: the expert, or a student with its sampler config and training envelope), and the
//! `--rows` selection.

use std::path::PathBuf;

use cgd_eval::RowConfig;
use cgd_expert::ExpertConfig;
use cgd_models::Student;
use cgd_sampler::{ModuleSet, Planner, SamplerConfig};

use crate::config::SimConfig;
use crate::episode::{ExpertPlanner, LocalPlanner};
use crate::SimError;

/// A resolved row: its label, slug and how to make its planner.
pub(crate) struct Row {
    pub(crate) label: String,
    pub(crate) slug: String,
    pub(crate) kind: &'static str,
    pub(crate) checkpoint: Option<PathBuf>,
    pub(crate) modules: Option<String>,
    pub(crate) start_step: Option<usize>,
    pub(crate) maker: Maker,
}

pub(crate) enum Maker {
    Expert(ExpertConfig),
    Student {
        student: Student,
        config: SamplerConfig,
        envelope: Option<cgd_sampler::ObservationEnvelope>,
    },
}

impl Maker {
    pub(crate) fn make(&self) -> Result<Box<dyn LocalPlanner>, String> {
        match self {
            Maker::Expert(config) => Ok(Box::new(ExpertPlanner::new(config.clone()))),
            Maker::Student {
                student,
                config,
                envelope,
            } => Planner::new(student.clone(), config.clone())
                .map(|p| Box::new(p.with_envelope(envelope.clone())) as Box<dyn LocalPlanner>)
                .map_err(|e| e.to_string()),
        }
    }
}

fn slugify(label: &str) -> String {
    let mut out = String::new();
    for c in label.chars() {
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.ends_with('-') {
            out.push('-');
        }
    }
    let out = out.trim_matches('-').to_string();
    if out.is_empty() {
        "row".into()
    } else {
        out
    }
}

pub(crate) fn resolve_rows(config: &SimConfig) -> Result<Vec<Row>, SimError> {
    let device = cgd_models::default_device();
    let mut rows: Vec<Row> = Vec::with_capacity(config.rows.len());
    for (i, row) in config.rows.iter().enumerate() {
        let mut resolved = match row {
            RowConfig::Expert { label, expert } => Row {
                label: label.clone().unwrap_or_else(|| "Expert".into()),
                slug: String::new(),
                kind: "expert",
                checkpoint: None,
                modules: None,
                start_step: None,
                maker: Maker::Expert(
                    expert
                        .clone()
                        .or_else(|| config.expert.clone())
                        .unwrap_or_default(),
                ),
            },
            RowConfig::Student {
                label,
                checkpoint,
                modules,
                start_step,
                rollouts,
                sampler,
            } => {
                let set: ModuleSet = modules.parse().map_err(|e: String| SimError::Config {
                    path: PathBuf::from("<sim config>"),
                    field: format!("rows[{i}].modules"),
                    reason: e,
                })?;
                let mut sampler_config = sampler
                    .clone()
                    .or_else(|| config.sampler.clone())
                    .unwrap_or_default()
                    .with_modules(set, *start_step);
                if let Some(n) = rollouts {
                    sampler_config.rollouts = *n;
                }
                let context = || format!("rows[{i}]: checkpoint {}", checkpoint.display());
                let source = cgd_models::CheckpointSource::resolve(checkpoint).map_err(|e| {
                    SimError::Planner {
                        context: format!("rows[{i}].checkpoint"),
                        reason: e.to_string(),
                    }
                })?;
                let planner = Planner::from_source(&source, sampler_config.clone(), &device)
                    .map_err(|e| SimError::Planner {
                        context: context(),
                        reason: e.to_string(),
                    })?;
                let envelope =
                    cgd_models::read_envelope(&source).map_err(|e| SimError::Planner {
                        context: context(),
                        reason: e.to_string(),
                    })?;
                let name = match planner.student() {
                    Student::Ddpm(_) => "DDPM",
                    Student::Mlp(_) => "MLP",
                };
                let mut default_label = format!("{name} [{}]", set.label());
                if let Some(k) = start_step {
                    default_label.push_str(&format!(" t≤{k}"));
                }
                Row {
                    label: label.clone().unwrap_or(default_label),
                    slug: String::new(),
                    kind: "student",
                    checkpoint: Some(PathBuf::from(source.label())),
                    modules: Some(set.label()),
                    start_step: *start_step,
                    maker: Maker::Student {
                        student: planner.student().clone(),
                        config: planner.config().clone(),
                        envelope,
                    },
                }
            }
        };
        let mut slug = slugify(&resolved.label);
        if rows.iter().any(|r| r.slug == slug) {
            slug = format!("{slug}-{i}");
        }
        resolved.slug = slug;
        rows.push(resolved);
    }
    Ok(rows)
}

/// Which of `rows` a `--rows` selection names (every one when it is empty).
pub(crate) fn selected_rows(rows: &[Row], wanted: &[String]) -> Result<Vec<bool>, SimError> {
    if wanted.is_empty() {
        return Ok(vec![true; rows.len()]);
    }
    let mut keep = vec![false; rows.len()];
    for w in wanted {
        let w = w.trim();
        let index = match w.parse::<usize>() {
            Ok(i) if i < rows.len() => Some(i),
            _ => rows
                .iter()
                .position(|r| r.slug == w || r.label.eq_ignore_ascii_case(w)),
        };
        match index {
            Some(i) => keep[i] = true,
            None => {
                let known: Vec<String> = rows
                    .iter()
                    .enumerate()
                    .map(|(i, r)| format!("{i} = {}", r.slug))
                    .collect();
                return Err(SimError::Rows(format!(
                    "no row `{w}` (rows: {})",
                    known.join(", ")
                )));
            }
        }
    }
    Ok(keep)
}
