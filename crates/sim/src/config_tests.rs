//! The sim config's ranges: extreme time values, tiny periods and huge sizes are refused at
//! load, at once, naming the file and the field; what is accepted is bounded in the work one
//! episode does. A `[world.forest]` is held to its ranges the same way, and every shipped
//! config (the forest tiers too) is within them.

use std::path::Path;
use std::time::Instant;

use proptest::prelude::*;

use crate::config::{
    SimConfig, MAX_BACKOFF_STEPS, MAX_PATH_SEGMENTS, MAX_REPLANS, MAX_SAMPLES, MAX_TIMEOUT_S,
};

const BASE: &str = r#"
episodes = 2
[loop]
period_s = 0.2
timeout_s = 20.0
path_segment_s = 0.25
sample_period_s = 0.01
goal_backoff_step_m = 0.05
[world]
goal = [5.0, 0.0, 0.0]
[[world.obstacles]]
families = ["trefoil"]
amplitude_m = [0.6, 1.2]
crossing_time_s = [2.0, 4.0]
period_s = [6.0, 10.0]
[[rows]]
kind = "expert"
"#;

/// Values from the harmless to the absurd.
fn extreme() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(0.0),
        Just(-1.0),
        Just(1e-300),
        Just(1e-9),
        Just(1e-3),
        Just(0.05),
        Just(0.25),
        Just(5000.0),
        Just(1e9),
        Just(1e300),
        0.001f64..100.0,
    ]
}

/// `BASE` with `key = value` in its line replaced (the first line starting with `key =`).
fn with(text: &str, key: &str, value: &str) -> String {
    let prefix = format!("{key} = ");
    text.lines()
        .scan(false, |done, line| {
            Some(if !*done && line.starts_with(&prefix) {
                *done = true;
                format!("{prefix}{value}")
            } else {
                line.to_string()
            })
        })
        .collect::<Vec<_>>()
        .join("\n")
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    /// Every combination of extreme durations and periods is accepted only when an episode's
    /// replanning instants, metric samples, path segments and back-off steps are within their
    /// caps, and is otherwise refused on one line naming the file and a loop field, in well
    /// under a second (nothing is allocated for the episode before the check).
    #[test]
    fn extreme_times_are_refused_at_once_or_bounded(
        timeout in extreme(),
        period in extreme(),
        segment in extreme(),
        sample in extreme(),
        backoff in extreme(),
    ) {
        let mut text = BASE.to_string();
        for (key, v) in [
            ("timeout_s", timeout),
            ("period_s", period),
            ("path_segment_s", segment),
            ("sample_period_s", sample),
            ("goal_backoff_step_m", backoff),
        ] {
            text = with(&text, key, &format!("{v:?}"));
        }
        let started = Instant::now();
        let parsed = SimConfig::parse(&text, Path::new("x.toml"));
        prop_assert!(started.elapsed().as_secs_f64() < 0.1);
        match parsed {
            Ok(c) => {
                let l = &c.loop_;
                prop_assert!(l.timeout_s > 0.0 && l.timeout_s <= MAX_TIMEOUT_S);
                prop_assert!(l.timeout_s / l.period_s <= MAX_REPLANS);
                prop_assert!(l.timeout_s / l.sample_period_s <= MAX_SAMPLES);
                prop_assert!((l.timeout_s + 11.0) / l.path_segment_s <= MAX_PATH_SEGMENTS);
                prop_assert!(l.local_goal_m / l.goal_backoff_step_m <= MAX_BACKOFF_STEPS);
            }
            Err(e) => {
                let e = e.to_string();
                prop_assert!(e.starts_with("x.toml: field `loop."), "{}", e);
                prop_assert_eq!(e.lines().count(), 1, "{}", e);
            }
        }
    }
}

/// Sizes, positions and times beyond the world (or not finite) are refused naming the field,
/// so that every number a run writes is finite and reads back; the largest allowed pass.
#[test]
fn sizes_beyond_the_world_are_refused_by_field() {
    let obstacle = "world.obstacles[0]";
    for (key, value, field, accepted) in [
        ("amplitude_m", "[0.5, 1e300]", "amplitude_m", false),
        ("amplitude_m", "[0.5, 2e4]", "amplitude_m", false),
        ("amplitude_m", "[0.5, 1e4]", "amplitude_m", true),
        ("crossing_time_s", "[0.0, 1e9]", "crossing_time_s", false),
        ("crossing_time_s", "[0.0, 3600.0]", "crossing_time_s", true),
        ("goal", "[2e4, 0.0, 0.0]", "world.goal", false),
        ("goal", "[1e4, 0.0, 0.0]", "world.goal", true),
    ] {
        let text = with(BASE, key, value);
        let result = SimConfig::parse(&text, Path::new("x.toml"));
        match (result, accepted) {
            (Ok(_), true) => {}
            (Err(e), false) => {
                let e = e.to_string();
                let field = if field.starts_with("world.") {
                    field.to_string()
                } else {
                    format!("{obstacle}.{field}")
                };
                assert!(e.starts_with(&format!("x.toml: field `{field}`")), "{e}");
            }
            (other, _) => panic!("{key} = {value}: {other:?}"),
        }
    }
    let text = BASE.replace("period_s = [6.0, 10.0]", "period_s = [6.0, 1e7]");
    let e = SimConfig::parse(&text, Path::new("x.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("world.obstacles[0].period_s"), "{e}");
}

#[test]
fn the_issues_configs_are_refused_by_field() {
    for (key, value, field) in [
        ("path_segment_s", "1e-6", "loop.path_segment_s"),
        ("timeout_s", "1e9", "loop.timeout_s"),
        ("timeout_s", "5000.0", "loop.timeout_s"),
        ("period_s", "1e-9", "loop.period_s"),
        ("sample_period_s", "1e-9", "loop.sample_period_s"),
        (
            "amplitude_m",
            "[0.6, 1e300]",
            "world.obstacles[0].amplitude_m",
        ),
        ("episodes", "1000000", "episodes"),
    ] {
        let text = with(BASE, key, value);
        let started = Instant::now();
        let e = SimConfig::parse(&text, Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(started.elapsed().as_secs_f64() < 0.1, "{key}");
        assert!(
            e.starts_with(&format!("x.toml: field `{field}`: ")),
            "{key} = {value}: {e}"
        );
        assert_eq!(e.lines().count(), 1, "{e}");
    }
    // the shipped configs are within every range
    for shipped in [
        include_str!("../../../configs/sim/single.toml"),
        include_str!("../../../configs/sim/corridor.toml"),
        include_str!("../../../configs/sim/crowd-20.toml"),
        include_str!("../../../configs/sim/forest-10.toml"),
        include_str!("../../../configs/sim/forest-50.toml"),
        include_str!("../../../configs/sim/forest-100.toml"),
        include_str!("../../../configs/sim/forest-200.toml"),
    ] {
        let config: SimConfig = cgd_io::parse_toml(shipped, "shipped").unwrap();
        // checkpoints are resolved from the repository root; the numbers alone here
        let mut rowless = config.clone();
        rowless.rows = vec![cgd_eval::RowConfig::Expert {
            label: None,
            expert: None,
        }];
        rowless.validate(Path::new("shipped")).unwrap();
    }
}

/// A forest world with no listed obstacles.
const FOREST: &str = r#"
episodes = 2
[loop]
timeout_s = 30.0
[world]
goal = [20.0, 0.0, 0.0]
obstacles = []
[world.forest]
count = 30
moving_share = 0.65
lateral_half_width_m = 3.0
vertical_half_width_m = 1.0
[[rows]]
kind = "expert"
"#;

/// Every bad forest setting, a start on the goal and a world with no box at all are refused
/// at load on one line naming the file and the field; the documented bound passes.
#[test]
fn bad_forests_are_refused_by_field() {
    let parsed = SimConfig::parse(FOREST, Path::new("f.toml")).unwrap();
    assert_eq!(parsed.world.forest.as_ref().map(|f| f.count), Some(30));
    let bound = crate::config::MAX_FOREST_OBSTACLES;
    let ok = with(FOREST, "count", &bound.to_string());
    assert!(SimConfig::parse(&ok, Path::new("f.toml")).is_ok());
    for (key, value, field) in [
        ("count", &*(bound + 1).to_string(), "world.forest.count"),
        ("count", "0", "world.obstacles"),
        ("moving_share", "1.5", "world.forest.moving_share"),
        ("moving_share", "-0.1", "world.forest.moving_share"),
        ("moving_share", "nan", "world.forest.moving_share"),
        (
            "lateral_half_width_m",
            "0.0",
            "world.forest.lateral_half_width_m",
        ),
        (
            "lateral_half_width_m",
            "-2.0",
            "world.forest.lateral_half_width_m",
        ),
        (
            "vertical_half_width_m",
            "-1.0",
            "world.forest.vertical_half_width_m",
        ),
        (
            "vertical_half_width_m",
            "inf",
            "world.forest.vertical_half_width_m",
        ),
        ("goal", "[0.0, 0.0, 0.0]", "world.goal"),
        ("goal", "[0.05, 0.0, 0.0]", "world.goal"),
    ] {
        let text = with(FOREST, key, value);
        let e = SimConfig::parse(&text, Path::new("f.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with(&format!("f.toml: field `{field}`: ")),
            "{key} = {value}: {e}"
        );
        assert_eq!(e.lines().count(), 1, "{e}");
    }
    for (line, field) in [
        ("along_before_m = -1.0", "world.forest.along_before_m"),
        (
            "pillar_size_m = [0.8, 0.8, 0.0]",
            "world.forest.pillar_size_m",
        ),
        ("period_s = [0.0, 8.0]", "world.forest.period_s"),
        ("amplitude_m = [1.0, 0.5]", "world.forest.amplitude_m"),
    ] {
        let text = FOREST.replace("[world.forest]", &format!("[world.forest]\n{line}"));
        let e = SimConfig::parse(&text, Path::new("f.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with(&format!("f.toml: field `{field}`: ")), "{e}");
    }
    // an unknown forest key is refused naming it
    let text = FOREST.replace("[world.forest]", "[world.forest]\ntrees = 3");
    let e = SimConfig::parse(&text, Path::new("f.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("f.toml") && e.contains("trees"), "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");
}

/// Every shipped forest tier draws its first episodes' worlds: the tier's count of boxes, the
/// documented share of them moving, none on the start or the goal.
#[test]
fn the_forest_tiers_draw_their_worlds() {
    for (text, count) in [
        (include_str!("../../../configs/sim/forest-10.toml"), 10),
        (include_str!("../../../configs/sim/forest-50.toml"), 50),
        (include_str!("../../../configs/sim/forest-100.toml"), 100),
        (include_str!("../../../configs/sim/forest-200.toml"), 200),
    ] {
        let config: SimConfig = cgd_io::parse_toml(text, "shipped").unwrap();
        assert_eq!(config.episodes, 10);
        let l = &config.loop_;
        let episode_s = l.timeout_s + crate::world::PREDICTION_HORIZON_S + 1.0;
        for i in 0..2 {
            let world = crate::world::draw_world(
                &config.world,
                i,
                config.seed + i as u64,
                episode_s,
                l.path_segment_s,
                "shipped",
            )
            .unwrap();
            assert_eq!(world.obstacles.len(), count);
            let moving = world
                .families
                .iter()
                .filter(|f| **f == crate::config::Family::Trefoil)
                .count();
            assert_eq!(moving, (count as f64 * 0.65).round() as usize);
            assert!(world
                .obstacles
                .iter()
                .all(|o| !o.contains(&world.start.position, 0.0) && !o.contains(&world.goal, 0.0)));
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]
    /// Any forest share and region is accepted exactly when the share is in [0, 1], the
    /// lateral half width in (0, 10000] m and the vertical one in [0, 10000] m; otherwise it is
    /// refused on one line naming the file and that field.
    #[test]
    fn forest_shares_and_regions_are_accepted_only_within_their_ranges(
        share in prop_oneof![Just(f64::NAN), Just(-0.0), Just(1.0), Just(1.0 + 1e-12), -2.0f64..3.0],
        lateral in extreme(),
        vertical in prop_oneof![extreme(), Just(-1e-9)],
    ) {
        let mut text = FOREST.to_string();
        for (key, v) in [
            ("moving_share", share),
            ("lateral_half_width_m", lateral),
            ("vertical_half_width_m", vertical),
        ] {
            let v = if v.is_nan() { "nan".to_string() } else { format!("{v:?}") };
            text = with(&text, key, &v);
        }
        let share_ok = (0.0..=1.0).contains(&share);
        let lateral_ok = lateral > 0.0 && lateral <= 1e4;
        let vertical_ok = (0.0..=1e4).contains(&vertical);
        match SimConfig::parse(&text, Path::new("f.toml")) {
            Ok(_) => prop_assert!(share_ok && lateral_ok && vertical_ok),
            Err(e) => {
                let e = e.to_string();
                let field = if !share_ok {
                    "moving_share"
                } else if !lateral_ok {
                    "lateral_half_width_m"
                } else {
                    "vertical_half_width_m"
                };
                prop_assert!(!(share_ok && lateral_ok && vertical_ok), "{}", e);
                prop_assert!(
                    e.starts_with(&format!("f.toml: field `world.forest.{field}`: ")),
                    "{}",
                    e
                );
                prop_assert_eq!(e.lines().count(), 1);
            }
        }
    }
}
