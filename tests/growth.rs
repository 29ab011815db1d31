//! End-to-end tests of boxes that grow with the prediction's age (docs/formats.md#growth): the
//! expert and a student plan around a growing box and `cgd check` proves their plans, a
//! certificate that assumed less growth than the scenario gives is refused, and a bad growth is
//! refused on one line naming the field.

mod common;

use common::{assert_refused, cgd, path, stderr};
use serde_json::{json, Value};

/// A static box beside the start–goal line whose half sides grow by `speed_m_s` per second.
fn scenario(speed_m_s: f64) -> Value {
    let knots: Vec<f64> = [0.0; 4]
        .into_iter()
        .chain((1..7).map(|k| 10.0 * k as f64 / 7.0))
        .chain([10.0; 4])
        .collect();
    json!({
        "start": {"position": [0, 0, 0], "velocity": [0, 0, 0], "acceleration": [0, 0, 0],
                  "yaw": 0.0, "yaw_rate": 0.0},
        "goal": [4.0, 0.0, 0.0],
        "obstacle": {"inflated_size": [1.0, 1.0, 1.0],
                     "path": {"degree": 3, "knots": knots, "control_points": vec![[2.0, 0.2, 0.0]; 10]},
                     "growth": {"speed_m_s": [speed_m_s, speed_m_s, speed_m_s], "acceleration_m_s2": [0.0, 0.0, 0.0]}},
        "limits": {"velocity": 2.5, "acceleration": 5.5, "jerk": 30.0, "yaw_rate": 5.0}
    })
}

fn read(p: &std::path::Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn planners_prove_their_plans_against_growing_boxes_and_check_holds_them_to_it() {
    let dir = tempfile::tempdir().unwrap();
    let scenario_file = dir.path().join("growing.json");
    std::fs::write(&scenario_file, scenario(0.1).to_string()).unwrap();
    let expert_plan = dir.path().join("expert.json");
    let student_plan = dir.path().join("student.json");
    common::expert_plan(&scenario_file, &expert_plan);
    let o = cgd(&[
        "sample",
        "--checkpoint",
        "checkpoints/mlp",
        "--scenario",
        path(&scenario_file),
        "--out",
        path(&student_plan),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for plan_file in [&expert_plan, &student_plan] {
        let plan = read(plan_file);
        assert_eq!(
            plan["certificate"]["growth"],
            json!([{"obstacle": 0, "speed_m_s": [0.1, 0.1, 0.1], "acceleration_m_s2": [0.0, 0.0, 0.0]}]),
            "{}",
            plan_file.display()
        );
        let o = cgd(&["check", path(plan_file)]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
        // the same plan, its scenario's box growing three times as fast: the certificate
        // assumed less, so it proves nothing (and the exact test decides the collision)
        let mut faster = plan.clone();
        faster["scenario"] = scenario(0.3);
        let faster_file = dir.path().join("faster.json");
        std::fs::write(&faster_file, faster.to_string()).unwrap();
        let o = cgd(&["check", "--json", path(&faster_file)]);
        let out = String::from_utf8_lossy(&o.stdout);
        assert_eq!(o.status.code(), Some(1), "{out}");
        assert!(out.contains("certificate_error"), "{out}");
        assert!(out.contains("grows by") && out.contains("assumed"), "{out}");
        // a certificate that drops its growth entry is refused the same way
        let mut dropped = plan.clone();
        dropped["certificate"]
            .as_object_mut()
            .unwrap()
            .remove("growth");
        std::fs::write(&faster_file, dropped.to_string()).unwrap();
        let o = cgd(&["check", path(&faster_file)]);
        assert_eq!(o.status.code(), Some(1));
    }
}

#[test]
fn a_bad_growth_is_refused_by_field() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("bad.json");
    let plan = dir.path().join("p.json");
    for (field, value, wanted) in [
        (
            "acceleration_m_s2",
            json!([0.0, -0.5, 0.0]),
            "obstacle.growth.acceleration_m_s2",
        ),
        ("jerk", json!([0.0, 0.0, 0.0]), "jerk"),
    ] {
        let mut bad = scenario(0.1);
        bad["obstacle"]["growth"][field] = value;
        std::fs::write(&file, bad.to_string()).unwrap();
        let o = cgd(&["expert", "--scenario", path(&file), "--out", path(&plan)]);
        assert_refused(&o, &["bad.json", wanted]);
        assert!(!plan.exists());
    }
}

#[test]
fn growth_and_hover_flags_are_checked_and_named() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sim");
    let run = |extra: &[&str]| {
        let mut args = vec![
            "simulate",
            "--config",
            "configs/sim/single.toml",
            "--episodes",
            "1",
            "--rows",
            "0",
            "--quiet",
            "--out",
            path(&out),
        ];
        args.extend_from_slice(extra);
        cgd(&args)
    };
    for (flags, wanted) in [
        (
            &["--growth-sigma", "2"][..],
            "--growth-sigma (loop.growth.n_sigma)",
        ),
        (
            &["--growth-speed=-1"][..],
            "--growth-speed (loop.growth.speed_m_s)",
        ),
        (
            &["--growth-acceleration", "NaN"][..],
            "--growth-acceleration (loop.growth.acceleration_m_s2)",
        ),
        (
            &["--hover-horizon", "11"][..],
            "--hover-horizon (loop.hover_horizon_s)",
        ),
        (
            &["--prediction", "tracked", "--noise-sigma=-0.1"][..],
            "--noise-sigma (loop.tracking.noise_sigma_m)",
        ),
    ] {
        assert_refused(&run(flags), &[wanted]);
        assert!(!out.exists(), "{flags:?} wrote {}", out.display());
    }
    // a tracked run with a σ growth and a short hover horizon flies
    let o = run(&[
        "--prediction",
        "tracked",
        "--noise-sigma",
        "0.02",
        "--growth-sigma",
        "2",
        "--growth-speed",
        "0.1",
        "--hover-horizon",
        "2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let config: Value = read(&out.join("config.json"));
    assert_eq!(config["loop"]["growth"]["n_sigma"], json!(2.0));
    assert_eq!(config["loop"]["hover_horizon_s"], json!(2.0));
    assert_eq!(config["loop"]["tracking"]["noise_sigma_m"], json!(0.02));
}
