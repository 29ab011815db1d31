//! The sim config's ranges: extreme time values, tiny periods and huge sizes are refused at
//! load, at once, naming the file and the field; what is accepted is bounded in the work one
//! episode does.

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
