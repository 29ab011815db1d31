//! Tests of the Foxglove scene: every entity with valid times, frames over the duration, and
//! a plan's MCAP that reads back.

use super::*;
use crate::test_support::{sample_scenario, sample_trajectories};
use cgd_metrics::{MetricsJson, TrajectoryJson};
use cgd_scenario::ScenarioJson;

#[test]
fn scene_update_has_every_entity_and_valid_times() {
    let scenario = sample_scenario();
    let trajectories = sample_trajectories(&scenario);
    let update = scene_update(&scenario, &trajectories, Some(1), 1.25);
    let entities = update["entities"].as_array().unwrap();
    // obstacle, goal, trajectories, uav
    assert_eq!(entities.len(), 2 + trajectories.len() + 1);
    assert_eq!(entities[0]["frame_id"], FRAME_ID);
    assert_eq!(entities[0]["timestamp"]["sec"], 1);
    assert_eq!(entities[0]["timestamp"]["nsec"], 250_000_000);
    let cube = &entities[0]["cubes"][0];
    let center = scenario.obstacles[0].center_at(1.25);
    assert!((cube["pose"]["position"]["x"].as_f64().unwrap() - center.x).abs() < 1e-12);
    assert_eq!(
        cube["size"]["x"].as_f64().unwrap(),
        scenario.obstacles[0].inflated_size.x
    );
    let line = &entities[3]["lines"][0];
    assert_eq!(line["type"], 0);
    assert!(line["points"].as_array().unwrap().len() > 10);
    assert!(
        line["thickness"].as_f64().unwrap()
            > entities[2]["lines"][0]["thickness"].as_f64().unwrap()
    );
    let uav = &entities.last().unwrap()["spheres"][0]["pose"]["position"];
    let expected = trajectories[1].position.value(1.25);
    assert!((uav["y"].as_f64().unwrap() - expected.y).abs() < 1e-12);
    assert_eq!(update["deletions"][0]["type"], DELETE_ALL);
}

#[test]
fn frame_times_cover_the_duration() {
    let t = scene_frame_times(1.0);
    assert_eq!(t.len(), 11);
    assert!((t[10] - 1.0).abs() < 1e-12);
    let t = scene_frame_times(1.05);
    assert_eq!(t.len(), 12);
    assert!((t[11] - 1.05).abs() < 1e-12);
    assert_eq!(scene_frame_times(0.0), vec![0.0]);
}

#[test]
fn plan_mcap_reads_back() {
    let scenario = sample_scenario();
    let trajectories = sample_trajectories(&scenario);
    let chosen = &trajectories[1];
    let plan = PlanJson {
        scenario: ScenarioJson::from_scenario(&scenario),
        trajectory: TrajectoryJson::from_trajectory(chosen),
        metrics: Some(MetricsJson {
            cost: 17.0,
            collision: false,
            dynamic_violation: false,
            computation_ms: Some(2.0),
            cost_terms: None,
            control_point_usage: None,
            dense_usage: None,
            safety: None,
            goal_miss_m: None,
        }),
        certificate: None,
        extra: Default::default(),
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("plan.mcap");
    write_plan_mcap(&path, &plan, &trajectories, Some(1)).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let mut scenes = 0;
    let mut plans = 0;
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        let schema = message.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(message.channel.message_encoding, "json");
        let value: Value = serde_json::from_slice(&message.data).unwrap();
        match message.channel.topic.as_str() {
            "/scene" => {
                assert_eq!(schema.name, SCENE_UPDATE_SCHEMA_NAME);
                let entities = value["entities"].as_array().unwrap();
                assert_eq!(entities.len(), 2 + trajectories.len() + 1);
                scenes += 1;
            }
            "/plan" => {
                assert_eq!(schema.name, PLAN_SCHEMA_NAME);
                let back: PlanJson = serde_json::from_value(value).unwrap();
                assert_eq!(back, plan);
                plans += 1;
            }
            other => panic!("unexpected topic {other}"),
        }
    }
    assert_eq!(plans, 1);
    assert_eq!(scenes, scene_frame_times(chosen.t_final_s()).len());
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert_eq!(summary.metadata_indexes.len(), 1);
    assert_eq!(summary.metadata_indexes[0].name, "cgd.plan");
    // No temporary file is left behind.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}
