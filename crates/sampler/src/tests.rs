//! Tests of the guided sampler with small untrained students (their outputs are arbitrary, so
//! the assertions are about what the modules guarantee, not about plan quality).

use super::*;
use cgd_models::Student;
use cgd_models::{
    default_device, DdpmPolicy, DdpmSchedulerConfig, MlpConfig, MlpPolicy, Normalizer, UnetConfig,
};
use cgd_scenario::Scenario;
use cgd_scenario::{Distribution, DistributionConfig};

fn ddpm() -> Student {
    ddpm_with(Normalizer::default())
}

fn ddpm_with(normalizer: Normalizer) -> Student {
    let device = default_device();
    let config = UnetConfig::new();
    // seeded: the tests see the same (untrained) network on every run
    let model = cgd_models::seeded_init(&device, 11, |d| config.init(d));
    let policy = DdpmPolicy::new(
        model,
        config,
        &DdpmSchedulerConfig::default(),
        normalizer,
        &device,
    )
    .unwrap();
    Student::Ddpm(policy)
}

fn mlp() -> Student {
    mlp_with(Normalizer::default())
}

fn mlp_with(normalizer: Normalizer) -> Student {
    let device = default_device();
    let config = MlpConfig::new();
    let model = cgd_models::seeded_init(&device, 12, |d| config.init(d));
    Student::Mlp(MlpPolicy::new(model, config, normalizer).unwrap())
}

/// The normaliser of each action position frame.
fn both_frames() -> [Normalizer; 2] {
    [
        Normalizer::default(),
        Normalizer {
            action_position_frame: cgd_models::ActionPositionFrame::GoalLine,
            ..Normalizer::default()
        },
    ]
}

fn scenario(seed: u64) -> Scenario {
    DistributionConfig::default()
        .sample(Distribution::Id, seed)
        .unwrap()
}

#[test]
fn qp_guarantees_limits_for_every_rollout() {
    for student in [ddpm(), mlp()] {
        let mut planner = Planner::new(student, SamplerConfig::default()).unwrap();
        for seed in 0..4 {
            let s = scenario(seed);
            let plan = planner.plan(&s).unwrap();
            assert_eq!(plan.rollouts.len(), 8);
            for r in &plan.rollouts {
                if r.status == RolloutStatus::Ok {
                    let e = r.evaluation.unwrap();
                    assert!(!e.dynamic_violation, "{:?}", e.control_point_usage);
                }
            }
            let best = plan.best_evaluation().unwrap();
            match plan.status {
                PlanStatus::Feasible => assert!(best.is_feasible()),
                PlanStatus::NoFeasibleRollout => {
                    assert!(plan
                        .rollouts
                        .iter()
                        .all(|r| !r.evaluation.unwrap().is_feasible()))
                }
                PlanStatus::NetworkFailure => panic!("finite network"),
            }
            assert!(plan.timing.total_ms >= plan.timing.qp_ms);
        }
    }
}

#[test]
fn goal_conditioning_alone_lands_on_the_goal() {
    let s = scenario(5);
    let config = SamplerConfig::default().with_modules(
        ModuleSet {
            goal: true,
            ..ModuleSet::NONE
        },
        None,
    );
    for normalizer in both_frames() {
        let frame = normalizer.action_position_frame;
        for student in [ddpm_with(normalizer.clone()), mlp_with(normalizer.clone())] {
            let mut planner = Planner::new(student, config.clone()).unwrap();
            let plan = planner.plan(&s).unwrap();
            for r in &plan.rollouts {
                let t = r.trajectory.as_ref().unwrap();
                let end = t.position.value(t.t_final_s());
                assert!(
                    (end - s.goal).norm() < 1e-4,
                    "{frame:?}: {end:?} vs {:?}",
                    s.goal
                );
            }
        }
    }
}

#[test]
fn start_step_controls_when_modules_act() {
    let switch = ModuleSwitch {
        enabled: true,
        start_step: Some(2),
    };
    assert!(!switch.active_at(5, 5));
    assert!(!switch.active_at(3, 5));
    assert!(switch.active_at(2, 5));
    assert!(switch.active_at(1, 5));
    assert!(ModuleSwitch::default().active_at(5, 5));
    assert!(!ModuleSwitch::off().active_at(1, 5));
    assert_eq!("goal,qp".parse::<ModuleSet>().unwrap().label(), "goal,qp");
    assert_eq!("all".parse::<ModuleSet>().unwrap(), ModuleSet::ALL);
    assert!("goal,warp".parse::<ModuleSet>().is_err());
    // an empty list is a mistake, not `none`
    for empty in ["", " ", ",", " , "] {
        let e = empty.parse::<ModuleSet>().unwrap_err();
        assert!(e.contains("`none`"), "{e}");
    }
    assert_eq!("none".parse::<ModuleSet>().unwrap(), ModuleSet::NONE);
    let bad = SamplerConfig {
        rollouts: 0,
        ..SamplerConfig::default()
    };
    assert!(bad.validate().is_err());
    let bad = SamplerConfig::default().with_modules(ModuleSet::ALL, Some(0));
    assert!(bad.validate().is_err());
}

#[test]
fn seeded_plans_repeat_and_differ_across_seeds() {
    let s = scenario(2);
    // Without the QP, bit for bit.
    let no_qp = SamplerConfig::default().with_modules("goal,tf,collision".parse().unwrap(), None);
    let mut planner = Planner::new(ddpm(), no_qp).unwrap();
    let a = planner.plan_seeded(&s, 7).unwrap();
    let b = planner.plan_seeded(&s, 7).unwrap();
    let c = planner.plan_seeded(&s, 8).unwrap();
    let actions = |p: &Plan| p.rollouts.iter().map(|r| r.action).collect::<Vec<_>>();
    assert_eq!(actions(&a), actions(&b));
    assert_ne!(actions(&a), actions(&c));
    // With it, to the solver's rounding: the reused solver keeps the scaling of its first
    // problem, so a repeated query may differ in the last digits.
    let mut planner = Planner::new(ddpm(), SamplerConfig::default()).unwrap();
    let a = planner.plan_seeded(&s, 7).unwrap();
    let b = planner.plan_seeded(&s, 7).unwrap();
    for (ra, rb) in a.rollouts.iter().zip(&b.rollouts) {
        assert!((ra.action.t_final_s - rb.action.t_final_s).abs() < 1e-9);
        for k in 0..5 {
            let d = (ra.action.free_position[k] - rb.action.free_position[k]).norm();
            // clarabel's default tolerances leave the solution accurate to about 1e-5 m here
            assert!(d < 1e-4, "rollout control point {k} moved {d} m");
        }
    }
    assert_eq!(a.best, b.best);
}

#[test]
fn nan_network_is_reported_never_passed_off() {
    let device = default_device();
    let config = UnetConfig::new();
    let model = cgd_models::seeded_init(&device, 13, |d| config.init(d));
    let params = cgd_models::parameters::read_parameters(&model).unwrap();
    let nan: Vec<Vec<f32>> = params.iter().map(|p| vec![f32::NAN; p.len()]).collect();
    let model = cgd_models::parameters::write_parameters(model, &nan, &device).unwrap();
    let policy = DdpmPolicy::new(
        model,
        config,
        &DdpmSchedulerConfig::default(),
        Normalizer::default(),
        &device,
    )
    .unwrap();
    let mut planner = Planner::new(Student::Ddpm(policy), SamplerConfig::default()).unwrap();
    let plan = planner.plan(&scenario(1)).unwrap();
    assert_eq!(plan.status, PlanStatus::NetworkFailure);
    assert!(plan.best.is_none());
    assert!(plan
        .rollouts
        .iter()
        .all(|r| matches!(r.status, RolloutStatus::NonFinite(_))));
    assert!(plan.warnings.iter().any(|w| w.contains("non-finite")));
}

/// Counts the bytes this thread holds from the heap, so that a test can see whether repeated
/// queries make the planner grow (other test threads do not disturb the count).
mod heap {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    pub struct ThreadCounting;

    thread_local! {
        static LIVE_BYTES: Cell<i64> = const { Cell::new(0) };
    }

    fn add(delta: i64) {
        // `try_with`: the count is simply skipped while the thread is being torn down.
        let _ = LIVE_BYTES.try_with(|b| b.set(b.get() + delta));
    }

    pub fn live_bytes() -> i64 {
        LIVE_BYTES.try_with(|b| b.get()).unwrap_or(0)
    }

    unsafe impl GlobalAlloc for ThreadCounting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            add(layout.size() as i64);
            unsafe { System.alloc(layout) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            add(-(layout.size() as i64));
            unsafe { System.dealloc(ptr, layout) }
        }
        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            add(new_size as i64 - layout.size() as i64);
            unsafe { System.realloc(ptr, layout, new_size) }
        }
    }

    #[global_allocator]
    static ALLOCATOR: ThreadCounting = ThreadCounting;
}

#[test]
fn repeated_queries_do_not_grow_the_planner() {
    for student in [ddpm(), mlp()] {
        let mut planner = Planner::new(student, SamplerConfig::default()).unwrap();
        let scenarios: Vec<Scenario> = (0..6).map(scenario).collect();
        // Warm up: the first queries size the planner's buffers and build the QP solver.
        for (i, s) in scenarios.iter().enumerate() {
            drop(planner.plan_seeded(s, i as u64).unwrap());
        }
        let before = heap::live_bytes();
        for round in 0..5 {
            for (i, s) in scenarios.iter().enumerate() {
                let plan = planner.plan_seeded(s, (round * 10 + i) as u64).unwrap();
                assert_eq!(plan.rollouts.len(), 8);
                drop(plan);
            }
        }
        let growth = heap::live_bytes() - before;
        assert!(
            growth <= 0,
            "the planner kept {growth} more bytes after 30 more queries"
        );
    }
}

#[test]
fn inference_schedule_can_be_overridden_and_restored() {
    let steps = |p: &Planner| match p.student() {
        Student::Ddpm(policy) => (policy.inference_steps(), policy.scheduler().config().kind),
        Student::Mlp(_) => panic!("a DDPM"),
    };
    let mut config = SamplerConfig {
        inference_steps: Some(3),
        inference_scheduler: Some(cgd_models::SchedulerKind::Ddim),
        ..SamplerConfig::default()
    };
    let mut planner = Planner::new(ddpm(), config.clone()).unwrap();
    assert_eq!(steps(&planner), (3, cgd_models::SchedulerKind::Ddim));
    let plan = planner.plan_seeded(&scenario(1), 1).unwrap();
    assert!(plan.rollouts.iter().all(|r| r.trajectory.is_some()));
    // back to the checkpoint's own schedule
    planner.set_config(SamplerConfig::default()).unwrap();
    assert_eq!(steps(&planner), (5, cgd_models::SchedulerKind::Ddpm));
    // bad values name the field
    config.inference_steps = Some(0);
    assert!(matches!(
        Planner::new(ddpm(), config.clone()),
        Err(SamplerError::Config { ref field, .. }) if field == "inference_steps"
    ));
    config.inference_steps = Some(1000);
    assert!(matches!(
        Planner::new(ddpm(), config.clone()),
        Err(SamplerError::Config { ref field, .. }) if field == "inference_steps"
    ));
    // DDPM-only settings given for an MLP are refused (issue #16), as is a start step beyond
    // the DDPM's denoising steps
    config.inference_steps = Some(3);
    assert!(matches!(
        Planner::new(mlp(), config),
        Err(SamplerError::Config { ref field, .. }) if field == "inference_steps"
    ));
    let beyond =
        SamplerConfig::default().with_modules("all".parse::<ModuleSet>().unwrap(), Some(6));
    assert!(matches!(
        Planner::new(ddpm(), beyond.clone()),
        Err(SamplerError::Config { ref field, .. }) if field.ends_with("start_step")
    ));
    assert!(Planner::new(mlp(), beyond).is_err());
    let at_most =
        SamplerConfig::default().with_modules("all".parse::<ModuleSet>().unwrap(), Some(5));
    assert!(Planner::new(ddpm(), at_most).is_ok());
}

#[test]
fn safe_qp_certifies_rollouts_in_multi_obstacle_scenes_and_never_certifies_a_collision() {
    let mut certified = 0;
    for student in [ddpm(), mlp()] {
        let mut planner = Planner::new(student, SamplerConfig::default()).unwrap();
        for dist in [
            Distribution::Id,
            Distribution::IdMulti3,
            Distribution::IdMulti5,
        ] {
            for seed in 0..3 {
                let s = DistributionConfig::default().sample(dist, seed).unwrap();
                let plan = planner.plan(&s).unwrap();
                for r in &plan.rollouts {
                    let (Some(t), Some(e)) = (&r.trajectory, &r.evaluation) else {
                        continue;
                    };
                    match &r.certificate {
                        Some(c) => {
                            certified += 1;
                            assert_eq!(r.status, RolloutStatus::Ok);
                            assert!(cgd_safety::verify(c, &t.position, &s.obstacles).is_ok());
                            assert!(!e.collision, "{dist} {seed}: certified but {:?}", e.safety);
                        }
                        None => assert!(
                            !matches!(r.status, RolloutStatus::Ok),
                            "an uncertified rollout says why"
                        ),
                    }
                }
            }
        }
    }
    assert!(certified > 0);
}

#[test]
fn safe_module_needs_the_qp() {
    assert!("safe".parse::<ModuleSet>().is_err());
    assert!("qp,safe".parse::<ModuleSet>().unwrap().safe);
    assert!(!"qp".parse::<ModuleSet>().unwrap().safe);
    assert!("all".parse::<ModuleSet>().unwrap().safe);
    let config = SamplerConfig::default().with_modules("goal".parse().unwrap(), None);
    assert!(config.validate().is_ok());
}

proptest::proptest! {
    #![proptest_config(proptest::test_runner::Config::with_cases(256))]
    /// Random mutations of the shipped sampler config never panic: each is refused with one
    /// line naming the file, or accepted and then either valid or refused by `validate`.
    #[test]
    fn mutated_sampler_configs_are_accepted_or_refused(
        operations in proptest::collection::vec((proptest::prelude::any::<usize>(), 0u8..6, proptest::prelude::any::<u8>()), 1..6),
    ) {
        let text = include_str!("../../../configs/sampler.toml");
        let mutated = cgd_io::mutate(text, &operations);
        match cgd_io::parse_toml::<SamplerConfig>(&mutated, "m.toml") {
            Ok(config) => {
                let _ = config.validate();
            }
            Err(e) => {
                let e = e.to_string();
                proptest::prop_assert!(e.starts_with("m.toml"), "{}", e);
                proptest::prop_assert_eq!(e.lines().count(), 1, "{}", e);
            }
        }
    }
}

#[test]
fn absurd_counts_and_factors_are_refused() {
    let mut config = SamplerConfig {
        rollouts: 100_000,
        ..SamplerConfig::default()
    };
    assert!(config.validate().is_err());
    config.rollouts = MAX_ROLLOUTS;
    assert!(config.validate().is_ok());
    config.qp.t_final_raise_factor = f64::INFINITY;
    assert!(config.validate().is_err());
    config.qp.t_final_raise_factor = 1.5;
    config.inference_steps = Some(MAX_INFERENCE_STEPS + 1);
    assert!(config.validate().is_err());
}

#[test]
fn shortening_t_final_only_ever_keeps_a_shorter_cheaper_feasible_chosen_plan() {
    let mut shortened = 0;
    for modules in ["all", "goal,tf,collision,qp"] {
        for student in [ddpm(), mlp()] {
            let paper = SamplerConfig::default().with_modules(modules.parse().unwrap(), None);
            let mut shortening = paper.clone();
            shortening.qp.t_final_shortenings = 4;
            let mut planner = Planner::new(student, paper).unwrap();
            for seed in 0..4 {
                let s = scenario(seed);
                let before = planner.plan_seeded(&s, seed).unwrap();
                planner.set_config(shortening.clone()).unwrap();
                let after = planner.plan_seeded(&s, seed).unwrap();
                let mut config = shortening.clone();
                config.qp.t_final_shortenings = 0;
                planner.set_config(config).unwrap();
                assert_eq!(
                    after.best, before.best,
                    "{modules} {seed}: the choice stays"
                );
                for (i, (b, a)) in before.rollouts.iter().zip(&after.rollouts).enumerate() {
                    assert!(a.t_final_shortenings <= 4);
                    if a.t_final_shortenings == 0 {
                        assert_eq!(
                            a.action, b.action,
                            "{modules} {seed}: untouched when not shortened"
                        );
                        continue;
                    }
                    assert_eq!(Some(i), after.best, "only the chosen rollout is shortened");
                    shortened += 1;
                    let (eb, ea) = (b.evaluation.unwrap(), a.evaluation.unwrap());
                    assert!(a.action.t_final_s < b.action.t_final_s);
                    assert!(
                        ea.is_feasible(),
                        "{modules} {seed}: a shortened plan is feasible"
                    );
                    if eb.is_feasible() {
                        assert!(ea.cost.total < eb.cost.total);
                    }
                    assert_eq!(a.certificate.is_some(), b.certificate.is_some());
                    if let (Some(c), Some(t)) = (&a.certificate, &a.trajectory) {
                        assert!(cgd_safety::verify(c, &t.position, &s.obstacles).is_ok());
                    }
                }
            }
        }
    }
    assert!(shortened > 0, "no rollout was ever shortened");
}

#[test]
fn worker_threads_give_the_plans_of_one_thread() {
    for student in [ddpm(), mlp()] {
        let one = SamplerConfig::default();
        let two = SamplerConfig {
            threads: 2,
            ..one.clone()
        };
        let mut planner = Planner::new(student, one.clone()).unwrap();
        for dist in [Distribution::Id, Distribution::IdMulti3] {
            for seed in 0..3 {
                let s = DistributionConfig::default().sample(dist, seed).unwrap();
                planner.set_config(one.clone()).unwrap();
                let a = planner.plan_seeded(&s, seed).unwrap();
                planner.set_config(two.clone()).unwrap();
                let b = planner.plan_seeded(&s, seed).unwrap();
                assert_eq!(a.best, b.best, "{dist} {seed}");
                assert_eq!(a.status, b.status);
                for (x, y) in a.rollouts.iter().zip(&b.rollouts) {
                    assert_eq!(x.status, y.status, "{dist} {seed}");
                    assert_eq!(x.certificate.is_some(), y.certificate.is_some());
                    // each worker's solver is set up from its own first problem: the same
                    // solution up to the solver's tolerance
                    let (fx, fy) = (x.action.to_flat(), y.action.to_flat());
                    for (u, v) in fx.iter().zip(&fy) {
                        assert!((u - v).abs() < 1e-4, "{dist} {seed}: {u} vs {v}");
                    }
                }
            }
        }
    }
    let zero = SamplerConfig {
        threads: 0,
        ..SamplerConfig::default()
    };
    assert!(zero.validate().unwrap_err().to_string().contains("threads"));
}
