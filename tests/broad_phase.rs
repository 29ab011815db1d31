//! End-to-end: obstacles a plan cannot reach change nothing about it (the broad phase). `cgd
//! bench far-obstacles` plans `id` queries with and without 199 static boxes 15-60 m off the
//! path, by the expert and both shipped students; every plan must be the one-obstacle plan
//! bit for bit and carry a certificate that verifies against all 200 boxes.

use std::process::Command;

#[test]
fn far_obstacles_change_no_plan_and_every_plan_is_certified_against_all_of_them() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("far.json");
    let o = Command::new(env!("CARGO_BIN_EXE_cgd"))
        .args([
            "bench",
            "far-obstacles",
            "--queries",
            "3",
            "--counts",
            "1,200",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 6, "{rows:?}");
    for row in rows {
        assert_eq!(row["planned"], 3, "{row}");
        assert_eq!(row["identical"], 3, "{row}");
        assert_eq!(row["certified"], 3, "{row}");
    }
    let planners: Vec<&str> = rows
        .iter()
        .map(|r| r["planner"].as_str().unwrap())
        .collect();
    assert_eq!(planners, ["expert", "expert", "mlp", "mlp", "ddpm", "ddpm"]);
}

#[test]
fn the_bench_refuses_a_zero_count_by_its_flag() {
    let o = Command::new(env!("CARGO_BIN_EXE_cgd"))
        .args([
            "bench",
            "far-obstacles",
            "--counts",
            "0,5",
            "--out",
            "unused.json",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--counts"));
    assert!(!std::path::Path::new("unused.json").exists());
}
