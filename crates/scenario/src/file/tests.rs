//! Tests of the scenario file: round trips, and every malformed or out-of-range field refused
//! by name.

use super::*;
use crate::{Distribution, DistributionConfig};

fn sample_json() -> serde_json::Value {
    let s = DistributionConfig::default()
        .sample(Distribution::Id, 7)
        .unwrap();
    serde_json::to_value(ScenarioJson::from_scenario(&s)).unwrap()
}

fn expect_invalid(value: serde_json::Value, field: &str) {
    let text = value.to_string();
    match parse_scenario(&text, "bad.json") {
        Err(ScenarioError::Invalid { path, field: f, .. }) => {
            assert_eq!(path, "bad.json");
            assert_eq!(f, field);
        }
        other => panic!("expected invalid {field}, got {other:?}"),
    }
}

#[test]
fn json_round_trip() {
    for dist in [
        Distribution::Id,
        Distribution::OodGoal,
        Distribution::OodTight,
    ] {
        for seed in 0..20 {
            let s = DistributionConfig::default().sample(dist, seed).unwrap();
            let text = serde_json::to_string(&ScenarioJson::from_scenario(&s)).unwrap();
            let back = parse_scenario(&text, "x.json").unwrap();
            assert!((back.goal - s.goal).norm() < 1e-12);
            assert_eq!(back.limits, s.limits);
            for (a, b) in back.obstacles[0]
                .path
                .control_points()
                .iter()
                .zip(s.obstacles[0].path.control_points())
            {
                assert!((a - b).norm() < 1e-12);
            }
        }
    }
}

#[test]
fn file_round_trip_is_atomic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.json");
    let s = DistributionConfig::default()
        .sample(Distribution::Id, 3)
        .unwrap();
    save_scenario(&path, &s).unwrap();
    let back = load_scenario(&path).unwrap();
    assert!((back.goal - s.goal).norm() < 1e-12);
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn bad_inputs_name_the_field() {
    let mut v = sample_json();
    v["limits"]["velocity"] = serde_json::json!(0.0);
    expect_invalid(v, "limits.velocity");
    let mut v = sample_json();
    v["limits"]["jerk"] = serde_json::json!(-3.0);
    expect_invalid(v, "limits.jerk");
    let mut v = sample_json();
    v["start"]["velocity"] = serde_json::json!([9.0, 0.0, 0.0]);
    expect_invalid(v, "start.velocity");
    let mut v = sample_json();
    v["start"]["acceleration"] = serde_json::json!([0.0, 90.0, 0.0]);
    expect_invalid(v, "start.acceleration");
    let mut v = sample_json();
    v["start"]["yaw_rate"] = serde_json::json!(50.0);
    expect_invalid(v, "start.yaw_rate");
    let mut v = sample_json();
    let c = v["obstacle"]["path"]["control_points"][0].clone();
    v["goal"] = c;
    expect_invalid(v, "goal");
    let mut v = sample_json();
    let n = v["obstacle"]["path"]["control_points"]
        .as_array()
        .unwrap()
        .len();
    v["obstacle"]["path"]["control_points"] = serde_json::json!(vec![[0.0, 0.0, 0.0]; n]);
    expect_invalid(v, "start.position");
    let mut v = sample_json();
    v["obstacle"]["path"]["control_points"]
        .as_array_mut()
        .unwrap()
        .pop();
    expect_invalid(v, "obstacle.path.control_points");
    let mut v = sample_json();
    v["obstacle"]["path"]["knots"][5] = serde_json::json!(4.9);
    expect_invalid(v, "obstacle.path.knots");
    let mut v = sample_json();
    v["obstacle"]["path"]["degree"] = serde_json::json!(2);
    expect_invalid(v, "obstacle.path.degree");
    let mut v = sample_json();
    v["obstacle"]["inflated_size"] = serde_json::json!([1.0, 0.0, 1.0]);
    expect_invalid(v, "obstacle.inflated_size");
    let mut v = sample_json();
    v["start"]["position"] = serde_json::json!([1.0, 0.0, 0.0]);
    expect_invalid(v, "start.position");
}

#[test]
fn several_obstacles_round_trip_and_a_single_one_still_reads() {
    let s = DistributionConfig::default()
        .sample(Distribution::IdMulti5, 4)
        .unwrap();
    assert_eq!(s.obstacles.len(), 5);
    let value = serde_json::to_value(ScenarioJson::from_scenario(&s)).unwrap();
    assert_eq!(value["obstacles"].as_array().unwrap().len(), 5);
    let observed = s.observed_obstacle_index();
    assert_eq!(value["obstacle"], value["obstacles"][observed]);
    let back = parse_scenario(&value.to_string(), "m.json").unwrap();
    assert_eq!(back, s);
    // `obstacles` alone
    let mut alone = value.clone();
    alone.as_object_mut().unwrap().remove("obstacle");
    assert_eq!(parse_scenario(&alone.to_string(), "m.json").unwrap(), s);
    // one obstacle writes `obstacle` only
    let single = sample_json();
    assert!(single.get("obstacles").is_none());
    // an `obstacle` that is not in `obstacles`
    let mut stray = value.clone();
    stray["obstacle"]["inflated_size"] = serde_json::json!([2.0, 2.0, 2.0]);
    expect_invalid(stray, "obstacle");
    let mut empty = value.clone();
    empty["obstacles"] = serde_json::json!([]);
    expect_invalid(empty, "obstacles");
    let mut zero = alone.clone();
    zero["obstacles"][3]["inflated_size"] = serde_json::json!([1.0, 0.0, 1.0]);
    expect_invalid(zero, "obstacles[3].inflated_size");
    let mut short = alone.clone();
    short["obstacles"][2]["path"]["control_points"]
        .as_array_mut()
        .unwrap()
        .pop();
    expect_invalid(short, "obstacles[2].path.control_points");
    let mut none = alone;
    none.as_object_mut().unwrap().remove("obstacles");
    expect_invalid(none, "obstacles");
    let nan = value
        .to_string()
        .replacen("\"inflated_size\":[", "\"inflated_size\":[NaN,", 1);
    assert!(matches!(
        parse_scenario(&nan, "m.json"),
        Err(ScenarioError::Parse { .. })
    ));
}

#[test]
fn malformed_unknown_missing_and_non_finite_are_parse_errors() {
    let text = sample_json().to_string();
    let truncated = &text[..text.len() / 2];
    let mut unknown = sample_json();
    unknown["limits"]["snap"] = serde_json::json!(1.0);
    let mut missing = sample_json();
    missing["start"].as_object_mut().unwrap().remove("yaw_rate");
    let non_finite = text.replacen("\"yaw\":0.0", "\"yaw\":NaN", 1);
    for (case, body, needle) in [
        ("truncated", truncated.to_string(), "EOF"),
        ("unknown", unknown.to_string(), "snap"),
        ("missing", missing.to_string(), "yaw_rate"),
        ("nan", non_finite, "line"),
    ] {
        match parse_scenario(&body, "f.json") {
            Err(ScenarioError::Parse { path, message }) => {
                assert_eq!(path, "f.json", "{case}");
                assert!(message.contains(needle), "{case}: {message}");
            }
            other => panic!("{case}: expected a parse error, got {other:?}"),
        }
    }
}

proptest::proptest! {
    #![proptest_config(proptest::test_runner::Config::with_cases(256))]
    /// Random mutations of a valid scenario file never panic: each is accepted (and then
    /// within every documented range) or refused naming the file.
    #[test]
    fn mutated_scenario_files_are_accepted_or_refused(
        seed in 0u64..50,
        operations in proptest::collection::vec((proptest::prelude::any::<usize>(), 0u8..6, proptest::prelude::any::<u8>()), 1..6),
    ) {
        let s = DistributionConfig::default().sample(Distribution::IdMulti3, seed).unwrap();
        let text = serde_json::to_string_pretty(&ScenarioJson::from_scenario(&s)).unwrap();
        let mutated = cgd_io::mutate(&text, &operations);
        match parse_scenario(&mutated, "m.json") {
            Ok(back) => {
                let goal = back.goal.norm();
                proptest::prop_assert!((MIN_GOAL_DISTANCE_M..=MAX_GOAL_DISTANCE_M).contains(&goal));
            }
            Err(e) => proptest::prop_assert!(e.to_string().starts_with("m.json"), "{}", e),
        }
    }

    /// Random text (not JSON at all) is refused, never a panic.
    #[test]
    fn random_text_is_refused(text in "\\PC{0,200}") {
        proptest::prop_assert!(parse_scenario(&text, "r.json").is_err());
    }
}
