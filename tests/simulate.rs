//! End-to-end test of `cgd simulate`: the expert on 2 episodes of a small world writes the
//! summary (world-axis limit use, no limit violation, kept-blocked fallbacks counted), one
//! flight file (its fallbacks listed), figure and Foxglove scene per episode, a resumed run redoes nothing, and bad input
//! (Δ ≤ 0, an unknown key, an unknown row, a bad `[world.forest]`) exits with 2 naming the field;
//! a forest world flies and its summary counts `stuck`; a shipped config
//! flies from outside the repository with the compiled-in flight checkpoints.

mod common;

use common::{cgd, cgd_in, path, stderr};

const CONFIG: &str = r#"
title = "e2e"
episodes = 2
output = "unused"
[loop]
period_s = 0.2
timeout_s = 20.0
[world]
goal = [5.0, 0.0, 0.0]
[[world.obstacles]]
families = ["static", "trefoil"]
crossing_fraction = [0.4, 0.5]
crossing_time_s = [1.0, 2.0]
[expert]
max_modes = 2
[[rows]]
kind = "expert"
"#;

#[test]
fn simulate_the_expert_on_two_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("sim.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let out = dir.path().join("out");
    let o = cgd(&[
        "simulate",
        "--config",
        path(&config),
        "--out",
        path(&out),
        "--quiet",
        "--plot",
        "--mcap",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for i in 0..2 {
        let png = std::fs::read(out.join(format!("episodes/expert/{i:03}.png"))).unwrap();
        assert!(png.len() > 1000 && png.starts_with(b"\x89PNG"));
        let mcap = std::fs::read(out.join(format!("episodes/expert/{i:03}.mcap"))).unwrap();
        assert!(mcap.starts_with(b"\x89MCAP"), "not an MCAP file");
    }
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("| Expert |"), "{table}");
    for name in ["summary.md", "summary.csv", "summary.json", "config.json"] {
        assert!(out.join(name).exists(), "{name}");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let row = &summary["rows"][0];
    assert_eq!(row["episodes"], 2);
    assert_eq!(row["collision_pct"], 0.0);
    assert_eq!(row["success_pct"], 100.0, "{row}");
    // limit use on world axes, with no flight beyond a limit; the kept plans counted
    let use_ = row["max_limit_use"].as_f64().unwrap();
    assert!(use_ > 0.3 && use_ <= 1.0 + 1e-9, "{row}");
    assert_eq!(row["limit_violations"], 0, "{row}");
    let blocked = row["kept_plan_blocked"].as_u64().unwrap();
    let csv = std::fs::read_to_string(out.join("summary.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let values: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    for (column, want) in [("limit_violations", 0), ("kept_plan_blocked", blocked)] {
        let k = header.iter().position(|h| *h == column).unwrap();
        assert_eq!(values[k], want.to_string(), "{column}");
    }
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(
        md.contains("| over limits |") && md.contains("| kept blocked |"),
        "{md}"
    );
    let mut fallbacks_listed = 0;
    for i in 0..2 {
        let flight: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join(format!("episodes/expert/{i:03}.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(flight["result"]["outcome"], "success");
        assert_eq!(flight["result"]["collision"], false);
        assert_eq!(flight["world"]["obstacles"][0]["path"]["degree"], 3);
        let pieces = flight["pieces"].as_array().unwrap();
        assert!(pieces.len() > 2);
        assert_eq!(pieces[0]["t_start"], 0.0);
        for pair in pieces.windows(2) {
            assert_eq!(pair[0]["t_end"], pair[1]["t_start"]);
        }
        assert!(pieces[1]["trajectory"]["position"]["control_points"].is_array());
        // every fallback says why and whether the kept plan was clear until the horizon
        for f in flight["fallbacks"]
            .as_array()
            .map_or(&[][..], |v| v.as_slice())
        {
            assert!(f["t"].is_number() && f["reason"].is_string(), "{f}");
            assert!(f["kept_plan_clear"].is_boolean(), "{f}");
            fallbacks_listed += 1;
        }
    }
    let record_fallbacks: u64 = (0..2)
        .map(|i| {
            let r: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(out.join(format!("episodes/expert/records/{i:03}.json")))
                    .unwrap(),
            )
            .unwrap();
            r["fallbacks"].as_u64().unwrap()
        })
        .sum();
    assert_eq!(fallbacks_listed, record_fallbacks);
    // --resume redoes nothing: the flight files stay as they are
    let before = std::fs::metadata(out.join("episodes/expert/000.json"))
        .unwrap()
        .modified()
        .unwrap();
    let o = cgd(&[
        "simulate",
        "--config",
        path(&config),
        "--out",
        path(&out),
        "--resume",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let after = std::fs::metadata(out.join("episodes/expert/000.json"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(before, after);

    // bad input: exit 2, naming the field
    let o = cgd(&[
        "simulate",
        "--config",
        path(&config),
        "--period",
        "0",
        "--out",
        path(&out),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("period"), "{}", stderr(&o));
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, CONFIG.replace("period_s = 0.2", "period_s = -0.2")).unwrap();
    let o = cgd(&["simulate", "--config", path(&bad), "--out", path(&out)]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("bad.toml") && stderr(&o).contains("loop.period_s"),
        "{}",
        stderr(&o)
    );
    std::fs::write(&bad, CONFIG.replace("[world]", "[world]\nwarp = 2")).unwrap();
    let o = cgd(&["simulate", "--config", path(&bad), "--out", path(&out)]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("warp"), "{}", stderr(&o));
    std::fs::write(
        &bad,
        CONFIG.replace(
            "crossing_fraction = [0.4, 0.5]",
            "crossing_fraction = [0.0, 0.0]",
        ),
    )
    .unwrap();
    let o = cgd(&["simulate", "--config", path(&bad), "--out", path(&out)]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("bad.toml") && stderr(&o).contains("world.start"),
        "{}",
        stderr(&o)
    );
    let o = cgd(&[
        "simulate",
        "--config",
        path(&config),
        "--rows",
        "ddpm",
        "--out",
        path(&out),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--rows"), "{}", stderr(&o));
}

/// The shipped config names `checkpoints/mlp-flight`; outside the repository that is the
/// compiled-in copy, and the output goes under the working directory.
#[test]
fn a_shipped_config_flies_from_outside_the_repository() {
    let dir = tempfile::tempdir().unwrap();
    let config = std::fs::canonicalize("configs/sim/single.toml").unwrap();
    let o = cgd_in(
        dir.path(),
        &[
            "simulate",
            "--config",
            path(&config),
            "--rows",
            "1",
            "--episodes",
            "1",
            "--out",
            "flights",
            "--quiet",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("flights/summary.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        summary["rows"][0]["checkpoint"], "embedded:mlp-flight",
        "{summary}"
    );
    assert_eq!(summary["rows"][0]["episodes"], 1);
}

/// A small forest world (no listed obstacles): 6 boxes over a 6 m flight.
const FOREST: &str = r#"
title = "forest e2e"
episodes = 1
output = "unused"
[loop]
period_s = 0.2
timeout_s = 20.0
[world]
goal = [6.0, 0.0, 0.0]
obstacles = []
[world.forest]
count = 6
moving_share = 0.5
lateral_half_width_m = 2.0
vertical_half_width_m = 0.5
[expert]
max_modes = 2
[[rows]]
kind = "expert"
"#;

#[test]
fn simulate_a_forest_and_refuse_bad_forests_by_field() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("forest.toml");
    std::fs::write(&config, FOREST).unwrap();
    let out = dir.path().join("out");
    let o = cgd(&[
        "simulate",
        "--config",
        path(&config),
        "--out",
        path(&out),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let row = &summary["rows"][0];
    let total: f64 = [
        "success_pct",
        "collision_pct",
        "timeout_pct",
        "stuck_pct",
        "failure_pct",
    ]
    .iter()
    .map(|k| row[k].as_f64().unwrap())
    .sum();
    assert!((total - 100.0).abs() < 1e-9, "{row}");
    let flight: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("episodes/expert/000.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(flight["world"]["obstacles"].as_array().unwrap().len(), 6);
    assert!(std::fs::read_to_string(out.join("summary.csv"))
        .unwrap()
        .contains(",stuck_pct,"));

    // bad forests: exit 2, one line naming the file and the field, nothing written
    let impossible = FOREST.replace(
        "moving_share = 0.5\nlateral_half_width_m = 2.0\nvertical_half_width_m = 0.5",
        "moving_share = 0.0\nlateral_half_width_m = 0.01\nvertical_half_width_m = 0.0\n\
         along_before_m = 0.0\nalong_after_m = 0.0\npillar_size_m = [20.0, 20.0, 20.0]",
    );
    assert_ne!(impossible, FOREST);
    for (text, field) in [
        (
            FOREST.replace("moving_share = 0.5", "moving_share = 1.5"),
            "world.forest.moving_share",
        ),
        (
            FOREST.replace("count = 6", "count = 2001"),
            "world.forest.count",
        ),
        (
            FOREST.replace("lateral_half_width_m = 2.0", "lateral_half_width_m = 0.0"),
            "world.forest.lateral_half_width_m",
        ),
        (
            FOREST.replace("goal = [6.0, 0.0, 0.0]", "goal = [0.0, 0.0, 0.0]"),
            "world.goal",
        ),
        // every box covers the start: refused when the worlds are drawn, before any file
        (impossible, "world.forest"),
    ] {
        let bad = dir.path().join("bad.toml");
        std::fs::write(&bad, text).unwrap();
        let fresh = dir.path().join("fresh");
        let o = cgd(&[
            "simulate",
            "--config",
            path(&bad),
            "--out",
            path(&fresh),
            "--quiet",
        ]);
        common::assert_refused(&o, &["bad.toml", &format!("field `{field}`")]);
        assert!(
            !fresh.join("summary.json").exists() && !fresh.join("episodes").exists(),
            "{field}"
        );
    }
}
