//! The `stuck` outcome: a UAV whose every replan falls back hovers at the start and ends
//! `stuck` after `[loop] stuck_after_s` (a timeout when that is not shorter than the
//! episode); one that flies to its goal is never stuck, even with a short window; the
//! summary counts stuck episodes in its own column.

use cgd_expert::ExpertConfig;

use crate::config::{Family, LoopConfig, ObstacleConfig, WorldConfig};
use crate::episode::{run_episode, ExpertPlanner, LocalPlanner, Outcome, Proposal};
use crate::rows::{Maker, Row};
use crate::summary::summarize;
use crate::world::draw_world;

/// A planner that never has a plan: every replan is a fallback, the UAV hovers at the start.
struct NeverPlans;

impl LocalPlanner for NeverPlans {
    fn propose(
        &mut self,
        _scenario: &cgd_scenario::Scenario,
        _seed: u64,
    ) -> Result<(Proposal, Vec<String>), String> {
        Ok((Proposal::Infeasible("no plan".into()), Vec::new()))
    }
}

fn world() -> crate::world::World {
    let config = WorldConfig {
        goal: [5.0, 0.0, 0.0],
        obstacles: vec![ObstacleConfig {
            families: vec![Family::Static],
            crossing_fraction: [0.4, 0.4],
            ..ObstacleConfig::default()
        }],
        ..WorldConfig::default()
    };
    draw_world(&config, 0, 7, 31.0, 0.25, "test").unwrap()
}

fn quick_loop(stuck_after_s: f64) -> LoopConfig {
    LoopConfig {
        period_s: 0.2,
        timeout_s: 20.0,
        stuck_after_s,
        ..LoopConfig::default()
    }
}

#[test]
fn a_uav_that_never_moves_ends_stuck_after_the_window() {
    let world = world();
    for stuck_after_s in [1.0, 4.0, 10.0] {
        let l = quick_loop(stuck_after_s);
        let episode = run_episode(&world, &l, &mut NeverPlans, 0, 7);
        let r = &episode.record;
        assert_eq!(r.outcome, Outcome::Stuck, "{stuck_after_s}: {r:?}");
        assert!(!r.collision && r.reason.is_none());
        // the first instant at which the window has passed (instants every 0.2 s)
        assert!(
            (r.flight_time_s - stuck_after_s).abs() < 1e-6,
            "{stuck_after_s}: {}",
            r.flight_time_s
        );
        assert_eq!(r.fallbacks, r.replans);
        assert!(r.path_length_m < 1e-9, "{}", r.path_length_m);
    }
    // a window as long as the episode: the timeout comes first
    let l = quick_loop(20.0);
    let r = run_episode(&world, &l, &mut NeverPlans, 0, 7).record;
    assert_eq!(r.outcome, Outcome::Timeout, "{r:?}");
    // radius 0: a hover does not move at all, so it is still stuck
    let l = LoopConfig {
        stuck_radius_m: 0.0,
        ..quick_loop(2.0)
    };
    let r = run_episode(&world, &l, &mut NeverPlans, 0, 7).record;
    assert_eq!(r.outcome, Outcome::Stuck, "{r:?}");
}

#[test]
fn a_uav_that_flies_is_not_stuck_and_the_summary_counts_stuck_episodes() {
    let world = world();
    let config = ExpertConfig {
        max_modes: 2,
        ..ExpertConfig::default()
    };
    // a 2 s window is shorter than the flight, which moves on well within it
    let l = quick_loop(2.0);
    let flown = run_episode(&world, &l, &mut ExpertPlanner::new(config.clone()), 0, 7).record;
    assert_eq!(flown.outcome, Outcome::Success, "{flown:?}");
    assert!(flown.flight_time_s > 2.0, "{}", flown.flight_time_s);
    let stuck = run_episode(&world, &l, &mut NeverPlans, 1, 8).record;
    assert_eq!(stuck.outcome, Outcome::Stuck);
    let row = Row {
        label: "Expert".into(),
        slug: "expert".into(),
        kind: "expert",
        checkpoint: None,
        modules: None,
        start_step: None,
        maker: Maker::Expert(config),
    };
    let summary = summarize(&row, &[flown, stuck.clone(), stuck]);
    assert!(
        (summary.stuck_pct - 200.0 / 3.0).abs() < 1e-9,
        "{summary:?}"
    );
    assert!((summary.success_pct - 100.0 / 3.0).abs() < 1e-9);
    assert_eq!(summary.timeout_pct, 0.0);
    assert!(summary.mean_flight_time_s.is_some());
    // the table and the CSV carry the column, each CSV line as many fields as its header
    let config = crate::config::SimConfig::parse(
        "[[rows]]\nkind = \"expert\"\n",
        std::path::Path::new("t.toml"),
    )
    .unwrap();
    let report = crate::summary::SimReport {
        title: String::new(),
        episodes: 3,
        seed: 0,
        warnings: Vec::new(),
        rows: vec![summary],
        config,
    };
    assert!(report.markdown().contains("| stuck % |"));
    assert!(
        report
            .markdown()
            .contains("| Expert | 33 | 0 | 0 | 67 | 0 |"),
        "{}",
        report.markdown()
    );
    let csv = report.csv();
    let lines: Vec<&str> = csv.lines().collect();
    assert!(lines[0].contains(",stuck_pct,"));
    let stuck_column = lines[0].split(',').position(|c| c == "stuck_pct").unwrap();
    assert_eq!(lines[0].split(',').count(), lines[1].split(',').count());
    let value: f64 = lines[1]
        .split(',')
        .nth(stuck_column)
        .unwrap()
        .parse()
        .unwrap();
    assert!((value - 200.0 / 3.0).abs() < 1e-9, "{csv}");
}
