//! End-to-end test of the `id-forest` distribution: `cgd scenario --dist id-forest` writes
//! the `id` scene and its forest (21 boxes), the same for the same seed; the expert plans it
//! and `cgd check` proves the plan clear of every box, certificate included; an unknown
//! distribution name lists `id-forest`. (A file of its own: tests/cli.rs is already over 600
//! lines.)

mod common;

use common::{cgd, expert_plan, path, stderr};

#[test]
fn a_forest_scene_is_seeded_and_its_expert_plan_is_proved() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, seed: &str| {
        let file = dir.path().join(name);
        let o = cgd(&[
            "scenario",
            "--dist",
            "id-forest",
            "--seed",
            seed,
            "--out",
            path(&file),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        std::fs::read_to_string(&file).unwrap()
    };
    let text = write("a.json", "1");
    assert_eq!(text, write("b.json", "1"));
    assert_ne!(text, write("c.json", "2"));
    let value: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(value["obstacles"].as_array().unwrap().len(), 21);
    let scenario = dir.path().join("a.json");
    let plan = dir.path().join("plan.json");
    expert_plan(&scenario, &plan);
    let o = cgd(&["check", path(&plan), "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let metrics: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(metrics["collision"], false);
    assert_eq!(metrics["certificate"], "valid", "{metrics}");
    // the certificate covers every one of the 21 boxes: seven segment planes, or one far
    // plane for a box the plan cannot reach
    let plan_value: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&plan).unwrap()).unwrap();
    let count = |key: &str| {
        plan_value["certificate"][key]
            .as_array()
            .map_or(0, |a| a.len())
    };
    assert_eq!(count("planes") + 7 * count("far"), 21 * 7);
    let o = cgd(&["scenario", "--dist", "forest", "--seed", "1"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("id-forest"), "{}", stderr(&o));
}
