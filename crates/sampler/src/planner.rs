//! The planner a robot's code keeps (built once from a student, then `plan` per query) and its
//! one query: the denoising loop with the guides, the QP per rollout, the metrics, best-of-N
//! selection and the t_f shortening of the chosen rollout (each rollout's QP and metrics, and
//! the shortening, in `planner/rollout.rs`).

use std::time::Instant;

use cgd_metrics::{evaluate, select_best, Evaluation};
use cgd_models::{DdpmSchedulerConfig, Student, ACTION_DIM};
use cgd_safety::PlaneFinder;
use cgd_scenario::{observation, Scenario};
use cgd_trajectory::{Action, Limits, Trajectory};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::{
    guides, MinimumDeviationQp, ModuleTiming, ObservationEnvelope, Plan, PlanStatus, QpConfig,
    Rollout, RolloutStatus, SamplerConfig, SamplerError, TfGuide,
};

mod rollout;
use rollout::{finish_rollout, shorten_t_final, RolloutSolvers, StageTiming};

/// The planner a robot's code keeps: built once from a student, then `plan` per query.
pub struct Planner {
    student: Student,
    config: SamplerConfig,
    envelope: Option<ObservationEnvelope>,
    rng: ChaCha8Rng,
    /// One set of QP solvers per worker thread (`threads`; the first also shortens t_f).
    solvers: Vec<RolloutSolvers>,
    /// The workers when `threads` > 1.
    pool: Option<std::sync::Arc<rayon::ThreadPool>>,
    /// One t_f guide per worker thread (its buffers are its own), for one limit set.
    tf_guides: Option<(Limits, Vec<TfGuide>)>,
    physical: Vec<f32>,
    actions: Vec<Action>,
    /// The DDPM checkpoint's own scheduler, which `inference_*` overrides start from.
    trained_scheduler: Option<DdpmSchedulerConfig>,
    /// What loading the checkpoint found lacking (no envelope, no weight hashes).
    load_warnings: Vec<String>,
    /// Where the last query's time went.
    pub(crate) last_timing: Option<ModuleTiming>,
}

impl Planner {
    pub fn new(student: Student, config: SamplerConfig) -> Result<Self, SamplerError> {
        config.validate()?;
        let trained_scheduler = match &student {
            Student::Ddpm(policy) => Some(policy.scheduler().config().clone()),
            Student::Mlp(_) => None,
        };
        let mut planner = Self {
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            student,
            config,
            envelope: None,
            solvers: Vec::new(),
            pool: None,
            tf_guides: None,
            physical: Vec::new(),
            actions: Vec::new(),
            trained_scheduler,
            load_warnings: Vec::new(),
            last_timing: None,
        };
        planner.apply_inference_schedule()?;
        planner.check_against_student()?;
        Ok(planner)
    }

    /// Refuses what the student cannot do: DDPM-only settings (inference steps or scheduler,
    /// a guide's start step) for an MLP, and a start step beyond the DDPM's denoising steps.
    fn check_against_student(&self) -> Result<(), SamplerError> {
        let switches = [
            (
                "goal_conditioning.start_step",
                self.config.goal_conditioning,
            ),
            ("tf_guide.start_step", self.config.tf_guide),
            ("collision_guide.start_step", self.config.collision_guide),
        ];
        match &self.student {
            Student::Mlp(_) => {
                let ddpm_only = [
                    ("inference_steps", self.config.inference_steps.is_some()),
                    (
                        "inference_scheduler",
                        self.config.inference_scheduler.is_some(),
                    ),
                ]
                .into_iter()
                .chain(switches.iter().map(|(f, s)| (*f, s.start_step.is_some())));
                for (field, given) in ddpm_only {
                    if given {
                        return Err(SamplerError::Config {
                            field: field.into(),
                            reason: "applies to a DDPM student only; this checkpoint is an MLP \
                                     (one network pass, no denoising steps)"
                                .into(),
                        });
                    }
                }
            }
            Student::Ddpm(policy) => {
                let n = policy.inference_steps();
                for (field, switch) in switches {
                    if let Some(k) = switch.start_step.filter(|&k| k > n) {
                        return Err(SamplerError::Config {
                            field: field.into(),
                            reason: format!(
                                "{k} is beyond the student's {n} denoising steps (t = {n}..1)"
                            ),
                        });
                    }
                }
            }
        }
        Ok(())
    }

    /// Gives a DDPM student the inference schedule the config asks for (the checkpoint's
    /// where it asks for nothing).
    fn apply_inference_schedule(&mut self) -> Result<(), SamplerError> {
        let (Student::Ddpm(policy), Some(trained)) = (&self.student, &self.trained_scheduler)
        else {
            return Ok(());
        };
        let mut wanted = trained.clone();
        if let Some(steps) = self.config.inference_steps {
            wanted.num_inference_steps = steps;
        }
        if let Some(kind) = self.config.inference_scheduler {
            wanted.kind = kind;
        }
        if &wanted != policy.scheduler().config() {
            let policy =
                policy
                    .clone()
                    .with_scheduler(&wanted)
                    .map_err(|e| SamplerError::Config {
                        field: "inference_steps".into(),
                        reason: e.to_string(),
                    })?;
            self.student = Student::Ddpm(policy);
        }
        Ok(())
    }

    /// Loads the student of a checkpoint reference (a directory, its checkpoint.json, or a
    /// shipped name: [`cgd_models::CheckpointSource::resolve`]) and its training envelope.
    pub fn from_checkpoint(
        checkpoint: &std::path::Path,
        config: SamplerConfig,
        device: &cgd_models::Device,
    ) -> Result<Self, SamplerError> {
        let source = cgd_models::CheckpointSource::resolve(checkpoint)?;
        Self::from_source(&source, config, device)
    }

    /// Loads the student of a resolved checkpoint and the training envelope recorded beside it.
    pub fn from_source(
        source: &cgd_models::CheckpointSource,
        config: SamplerConfig,
        device: &cgd_models::Device,
    ) -> Result<Self, SamplerError> {
        let (student, meta) = source.load_student_with_meta(device)?;
        let envelope =
            cgd_models::read_envelope(source).map_err(|e| SamplerError::Envelope(e.to_string()))?;
        let mut load_warnings = Vec::new();
        if envelope.is_none() {
            load_warnings.push(format!(
                "{}: missing: out-of-distribution warnings are off for this checkpoint",
                source
                    .file_path(cgd_models::checkpoint::ENVELOPE_FILE)
                    .display()
            ));
        }
        let unhashed = meta.files.unhashed_files();
        if !unhashed.is_empty() {
            // only a version-1 checkpoint loads without every hash
            load_warnings.push(format!(
                "{}: records no SHA-256 of {} (an older checkpoint, format version {}): its \
                 integrity is not checked",
                source.json_path().display(),
                unhashed.join(", "),
                meta.format_version
            ));
        }
        let mut planner = Self::new(student, config)?.with_envelope(envelope);
        planner.load_warnings = load_warnings;
        Ok(planner)
    }

    /// What loading the checkpoint found lacking: no training envelope (out-of-distribution
    /// warnings are off), weight files without a recorded hash (a version-1 checkpoint: their
    /// integrity is unchecked; each is named).
    pub fn load_warnings(&self) -> &[String] {
        &self.load_warnings
    }

    /// Where the last query's time went (`None` before the first).
    pub fn last_timing(&self) -> Option<&ModuleTiming> {
        self.last_timing.as_ref()
    }

    /// Attaches the checkpoint's training envelope (for out-of-range warnings).
    pub fn with_envelope(mut self, envelope: Option<ObservationEnvelope>) -> Self {
        self.envelope = envelope;
        self
    }

    pub fn config(&self) -> &SamplerConfig {
        &self.config
    }
    pub fn student(&self) -> &Student {
        &self.student
    }

    /// Replaces the configuration (modules, start steps, rollouts); the student is kept.
    pub fn set_config(&mut self, config: SamplerConfig) -> Result<(), SamplerError> {
        config.validate()?;
        if config.qp != self.config.qp || config.threads != self.config.threads {
            self.solvers.clear();
            self.pool = None;
        }
        if config.tf != self.config.tf {
            self.tf_guides = None;
        }
        self.config = config;
        self.apply_inference_schedule()?;
        self.check_against_student()
    }

    /// Plans with the noise stream reset to `seed` (reproducible per query).
    pub fn plan_seeded(&mut self, scenario: &Scenario, seed: u64) -> Result<Plan, SamplerError> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.plan(scenario)
    }

    /// One whole query against every obstacle of `scenario` (the broad phase's scene comes
    /// from [`Planner::plan`]): every rollout, every module, metrics and selection.
    pub(crate) fn plan_scene(&mut self, scenario: &Scenario) -> Result<Plan, SamplerError> {
        let started = Instant::now();
        let mut timing = ModuleTiming::default();
        let observation = observation(scenario);
        let mut warnings = self
            .envelope
            .as_ref()
            .map(|e| e.check(&observation))
            .unwrap_or_default();
        let observation_f32: Vec<f32> = observation.iter().map(|&v| v as f32).collect();
        let normalizer = self.student.normalizer().clone();
        let observation_normalized = normalizer.normalize_observation(&observation_f32)?;
        let goal_m = cgd_models::layout::observation_goal_m(&observation_f32);
        self.ensure_modules(&scenario.limits, scenario.obstacles.len())?;

        let config = self.config.clone();
        let mut non_finite = Vec::new();
        match &self.student {
            Student::Ddpm(policy) => {
                let n_steps = policy.inference_steps();
                let t0 = Instant::now();
                let mut state =
                    policy.begin(&observation_normalized, config.rollouts, &mut self.rng);
                if let Some(pool) = &self.pool {
                    // the network's rollouts on the workers too (the same numbers)
                    state.run_on(pool.clone());
                }
                timing.network_ms += ms(t0);
                for k in 0..n_steps {
                    let t_paper = n_steps - k;
                    let t0 = Instant::now();
                    let stepped = policy.step(&mut state, k, &mut self.rng);
                    timing.network_ms += ms(t0);
                    if let Err(e) = stepped {
                        // Never continue from a step the network could not make: every
                        // rollout of this query is marked non-finite.
                        warnings.push(format!("denoising step {t_paper}: {e}"));
                        state.x.fill(f32::NAN);
                        break;
                    }
                    let goal_on = config.goal_conditioning.active_at(t_paper, n_steps);
                    let tf_on = config.tf_guide.active_at(t_paper, n_steps);
                    let collision_on = config.collision_guide.active_at(t_paper, n_steps);
                    if goal_on || tf_on || collision_on {
                        to_actions(
                            &normalizer,
                            goal_m,
                            &state.x,
                            &mut self.physical,
                            &mut self.actions,
                        )?;
                        let last = k + 1 == n_steps;
                        apply_guides(
                            &mut self.actions,
                            self.tf_guides.as_mut().map(|(_, g)| g.as_mut_slice()),
                            self.pool.as_deref(),
                            &config,
                            scenario,
                            goal_on,
                            tf_on,
                            collision_on,
                            last,
                            &mut timing,
                        );
                        from_actions(&normalizer, goal_m, &self.actions, &mut state.x)?;
                    }
                }
                to_actions(
                    &normalizer,
                    goal_m,
                    &state.x,
                    &mut self.physical,
                    &mut self.actions,
                )?;
            }
            Student::Mlp(policy) => {
                let t0 = Instant::now();
                let heads = policy.predict(&observation_normalized)?;
                timing.network_ms += ms(t0);
                let keep = config.rollouts.min(policy.heads()) * ACTION_DIM;
                to_actions(
                    &normalizer,
                    goal_m,
                    &heads[..keep],
                    &mut self.physical,
                    &mut self.actions,
                )?;
                let modules = config.modules();
                apply_guides(
                    &mut self.actions,
                    self.tf_guides.as_mut().map(|(_, g)| g.as_mut_slice()),
                    self.pool.as_deref(),
                    &config,
                    scenario,
                    modules.goal,
                    modules.tf,
                    modules.collision,
                    false,
                    &mut timing,
                );
            }
        }
        for (i, a) in self.actions.iter().enumerate() {
            if !action_is_finite(a) {
                non_finite.push(i);
            }
        }

        // QP (safe, then the dynamic limits alone where it finds nothing), metrics.
        let plane_finder = (config.qp_enabled && config.safe.enabled).then(|| {
            PlaneFinder::new(
                &scenario.obstacles,
                config.safe.sweep_samples_per_segment,
                config.safe.margin_m,
            )
        });
        // Each rollout with its QP input (the shortening starts from it again), in order; with
        // `threads` > 1 contiguous chunks of rollouts run on the workers, one solver set each.
        let finished: Vec<(Rollout, Action, StageTiming)> = match self.pool.as_ref() {
            None => {
                let solvers = &mut self.solvers[0];
                self.actions
                    .iter()
                    .enumerate()
                    .map(|(i, a)| {
                        let finite = !non_finite.contains(&i);
                        finish_rollout(solvers, scenario, &config, plane_finder.as_ref(), a, finite)
                    })
                    .collect::<Result<_, _>>()?
            }
            Some(pool) => {
                let chunk = self.actions.len().div_ceil(self.solvers.len()).max(1);
                let actions = &self.actions;
                let finder = plane_finder.as_ref();
                let (config, non_finite) = (&config, &non_finite);
                let chunks: Vec<Result<Vec<_>, SamplerError>> = pool.install(|| {
                    self.solvers
                        .par_iter_mut()
                        .zip(actions.par_chunks(chunk))
                        .enumerate()
                        .map(|(c, (solvers, actions))| {
                            actions
                                .iter()
                                .enumerate()
                                .map(|(k, a)| {
                                    let finite = !non_finite.contains(&(c * chunk + k));
                                    finish_rollout(solvers, scenario, config, finder, a, finite)
                                })
                                .collect()
                        })
                        .collect()
                });
                let mut all = Vec::with_capacity(actions.len());
                for chunk in chunks {
                    all.extend(chunk?);
                }
                all
            }
        };
        let mut rollouts = Vec::with_capacity(finished.len());
        let mut targets = Vec::with_capacity(finished.len());
        for (rollout, target, stage) in finished {
            timing.qp_ms += stage.qp_ms;
            timing.metrics_ms += stage.metrics_ms;
            rollouts.push(rollout);
            targets.push(target);
        }
        let evaluated: Vec<(usize, Evaluation)> = rollouts
            .iter()
            .enumerate()
            .filter_map(|(i, r)| r.evaluation.map(|e| (i, e)))
            .collect();
        let evaluations: Vec<Evaluation> = evaluated.iter().map(|(_, e)| *e).collect();
        let best = select_best(&evaluations).map(|k| evaluated[k].0);
        if let Some(i) = best.filter(|_| config.qp_enabled && config.qp.t_final_shortenings > 0) {
            // Only the chosen rollout is shortened: its cost only falls, so it stays chosen.
            let t0 = Instant::now();
            let rollout = &mut rollouts[i];
            // Certified plans are shortened by the safe QP only, so that they stay certified;
            // the plain QP shortens where the safe QP is off.
            let qp = match (&rollout.certificate, plane_finder.as_ref()) {
                (Some(_), Some(finder)) => self.solvers[0]
                    .safe_qp
                    .as_mut()
                    .map(|qp| (qp, Some(finder))),
                (None, None) => self.solvers[0].qp.as_mut().map(|qp| (qp, None)),
                _ => None,
            };
            if let (Some((qp, finder)), RolloutStatus::Ok) = (qp, &rollout.status) {
                shorten_t_final(qp, finder, scenario, &targets[i], &config, rollout)?;
            }
            timing.qp_ms += ms(t0);
        }
        let status = match best.and_then(|i| rollouts[i].evaluation) {
            None => PlanStatus::NetworkFailure,
            Some(e) if e.is_feasible() => PlanStatus::Feasible,
            Some(_) => PlanStatus::NoFeasibleRollout,
        };
        if !non_finite.is_empty() {
            warnings.push(format!(
                "{} of {} rollouts were non-finite (NaN or infinity from the network)",
                non_finite.len(),
                rollouts.len()
            ));
        }
        timing.total_ms = ms(started);
        Ok(Plan {
            rollouts,
            best,
            status,
            timing,
            warnings,
        })
    }

    fn ensure_modules(&mut self, limits: &Limits, obstacles: usize) -> Result<(), SamplerError> {
        let threads = self.config.threads;
        self.solvers.resize_with(threads, RolloutSolvers::default);
        for solvers in &mut self.solvers {
            solvers.ensure(&self.config.qp, limits, obstacles);
        }
        if threads > 1 && self.pool.is_none() {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .map_err(|e| SamplerError::Config {
                    field: "threads".into(),
                    reason: format!("cannot start {threads} worker threads: {e}"),
                })?;
            self.pool = Some(std::sync::Arc::new(pool));
        }
        if self.tf_guides.as_ref().map(|(l, g)| (l, g.len())) != Some((limits, threads)) {
            let guides = (0..threads)
                .map(|_| TfGuide::new(self.config.tf.clone(), limits))
                .collect();
            self.tf_guides = Some((*limits, guides));
        }
        Ok(())
    }
}

/// Goal → t_f guide → collision guide → goal again (except after the last step).
#[allow(clippy::too_many_arguments)]
fn apply_guides(
    actions: &mut [Action],
    tf_guides: Option<&mut [TfGuide]>,
    pool: Option<&rayon::ThreadPool>,
    config: &SamplerConfig,
    scenario: &Scenario,
    goal_on: bool,
    tf_on: bool,
    collision_on: bool,
    last_step: bool,
    timing: &mut ModuleTiming,
) {
    if goal_on {
        let t0 = Instant::now();
        for a in actions.iter_mut() {
            guides::condition_on_goal(a, &scenario.goal);
        }
        timing.goal_ms += ms(t0);
    }
    if tf_on {
        let t0 = Instant::now();
        // each rollout's t_f on its own: on the workers in contiguous chunks, the same numbers
        let guide_each = |guide: &mut TfGuide, actions: &mut [Action]| {
            for a in actions.iter_mut().filter(|a| action_is_finite(a)) {
                a.t_final_s = a
                    .t_final_s
                    .clamp(config.tf.min_t_final_s, config.tf.max_t_final_s);
                guide.apply(&scenario.start, a);
            }
        };
        match (tf_guides, pool) {
            (Some(guides), Some(pool)) if guides.len() > 1 && actions.len() > 1 => {
                let chunk = actions.len().div_ceil(guides.len());
                pool.install(|| {
                    actions
                        .par_chunks_mut(chunk)
                        .zip(guides.par_iter_mut())
                        .for_each(|(actions, guide)| guide_each(guide, actions))
                });
            }
            (Some(guides), _) => {
                if let Some(guide) = guides.first_mut() {
                    guide_each(guide, actions);
                }
            }
            (None, _) => {}
        }
        timing.tf_guide_ms += ms(t0);
    }
    if collision_on {
        let t0 = Instant::now();
        for a in actions.iter_mut() {
            guides::push_from_obstacle(a, scenario, &config.collision);
        }
        timing.collision_guide_ms += ms(t0);
    }
    if goal_on && !last_step {
        let t0 = Instant::now();
        for a in actions.iter_mut() {
            guides::condition_on_goal(a, &scenario.goal);
        }
        timing.goal_ms += ms(t0);
    }
}

fn ms(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64() * 1e3
}

fn action_is_finite(a: &Action) -> bool {
    a.to_flat().iter().all(|v| v.is_finite())
}

/// Normalised rows (f32) of one query (goal in m) → physical actions, reusing buffers.
fn to_actions(
    normalizer: &cgd_models::Normalizer,
    goal_m: [f32; 3],
    normalized: &[f32],
    physical: &mut Vec<f32>,
    actions: &mut Vec<Action>,
) -> Result<(), SamplerError> {
    physical.clear();
    physical.extend_from_slice(normalized);
    normalizer.denormalize_action_in_place(physical, goal_m)?;
    actions.clear();
    for row in physical.chunks_exact(ACTION_DIM) {
        let flat: Vec<f64> = row.iter().map(|&v| v as f64).collect();
        actions.push(Action::from_flat(&flat).map_err(|e| SamplerError::Qp(e.to_string()))?);
    }
    Ok(())
}

/// Physical actions of one query (goal in m) → normalised rows (f32), in place.
fn from_actions(
    normalizer: &cgd_models::Normalizer,
    goal_m: [f32; 3],
    actions: &[Action],
    normalized: &mut [f32],
) -> Result<(), SamplerError> {
    for (row, a) in normalized.chunks_exact_mut(ACTION_DIM).zip(actions) {
        for (dst, src) in row.iter_mut().zip(a.to_flat()) {
            *dst = src as f32;
        }
    }
    normalizer.normalize_action_in_place(normalized, goal_m)?;
    Ok(())
}
