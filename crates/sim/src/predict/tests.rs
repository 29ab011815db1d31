//! Tests of the tracked prediction in the loop: its settings are refused by field when bad or
//! missing, and a short tracked episode writes what was measured and estimated into a flight
//! file that reads back (exact and constant-velocity flight files stay without it).

use std::path::Path;

use crate::config::SimConfig;
use crate::flight::load_flight;
use crate::run::{run_simulation, RunOptions};

const TRACKED: &str = r#"
title = "tracked"
episodes = 1
output = "unused"
[loop]
period_s = 0.2
timeout_s = 20.0
prediction = "tracked"
[loop.tracking]
sensor_rate_hz = 20.0
noise_sigma_m = 0.02
model = "constant-velocity"
process_noise = 0.5
[world]
goal = [5.0, 0.0, 0.0]
[[world.obstacles]]
families = ["static"]
crossing_fraction = [0.4, 0.4]
[expert]
max_modes = 2
[[rows]]
kind = "expert"
"#;

/// The tracked config without its `[loop.tracking]` table.
fn no_tracking_table() -> String {
    let start = TRACKED.find("[loop.tracking]").unwrap();
    let end = TRACKED.find("[world]").unwrap();
    format!("{}{}", &TRACKED[..start], &TRACKED[end..])
}

fn refusal(text: &str) -> String {
    SimConfig::parse(text, Path::new("t.toml"))
        .unwrap_err()
        .to_string()
}

#[test]
fn bad_or_missing_tracking_settings_are_refused_by_field() {
    assert!(SimConfig::parse(TRACKED, Path::new("t.toml")).is_ok());
    let rate = "sensor_rate_hz = 20.0";
    let sigma = "noise_sigma_m = 0.02";
    let q = "process_noise = 0.5";
    let cases = [
        (TRACKED.replace(rate, ""), "loop.tracking.sensor_rate_hz"),
        (no_tracking_table(), "loop.tracking.sensor_rate_hz"),
        (
            TRACKED.replace(rate, "sensor_rate_hz = 0.0"),
            "loop.tracking.sensor_rate_hz",
        ),
        (
            TRACKED.replace(rate, "sensor_rate_hz = -5.0"),
            "loop.tracking.sensor_rate_hz",
        ),
        (
            TRACKED.replace(rate, "sensor_rate_hz = nan"),
            "loop.tracking.sensor_rate_hz",
        ),
        (
            TRACKED.replace(rate, "sensor_rate_hz = inf"),
            "loop.tracking.sensor_rate_hz",
        ),
        (
            TRACKED.replace(rate, "sensor_rate_hz = 1e9"),
            "loop.tracking.sensor_rate_hz",
        ),
        (
            TRACKED.replace(sigma, "noise_sigma_m = -0.1"),
            "loop.tracking.noise_sigma_m",
        ),
        (
            TRACKED.replace(sigma, "noise_sigma_m = nan"),
            "loop.tracking.noise_sigma_m",
        ),
        (
            TRACKED.replace(sigma, "noise_sigma_m = inf"),
            "loop.tracking.noise_sigma_m",
        ),
        (
            TRACKED.replace(q, "process_noise = -1.0"),
            "loop.tracking.process_noise",
        ),
        (
            TRACKED.replace(q, "process_noise = nan"),
            "loop.tracking.process_noise",
        ),
        (
            TRACKED.replace(q, "process_noise = 1e300"),
            "loop.tracking.process_noise",
        ),
        (
            TRACKED.replace(q, "process_noise = 0.5\nlag_s = 1"),
            "lag_s",
        ),
        (
            TRACKED.replace("model = \"constant-velocity\"", "model = \"jerk\""),
            "loop.tracking.model",
        ),
    ];
    for (text, field) in cases {
        let e = refusal(&text);
        assert!(
            e.contains("t.toml") && e.contains(field) && !e.contains('\n'),
            "{field}: {e}"
        );
    }
    // bad settings are refused even when the run does not predict with them, but a missing
    // rate is fine then
    let exact = TRACKED.replace("prediction = \"tracked\"", "prediction = \"exact\"");
    assert!(refusal(&exact.replace(sigma, "noise_sigma_m = -1.0")).contains("noise_sigma_m"));
    assert!(SimConfig::parse(&exact.replace(rate, ""), Path::new("t.toml")).is_ok());
    // zero noise and zero process noise are valid
    let zero = TRACKED
        .replace(sigma, "noise_sigma_m = 0.0")
        .replace(q, "process_noise = 0.0");
    assert!(SimConfig::parse(&zero, Path::new("t.toml")).is_ok());
}

#[test]
fn a_tracked_flight_records_what_was_measured_and_estimated() {
    let dir = tempfile::tempdir().unwrap();
    let config = SimConfig::parse(TRACKED, Path::new("t.toml")).unwrap();
    let report = run_simulation(&config, dir.path(), &RunOptions::default()).unwrap();
    assert_eq!(report.rows[0].success_pct, 100.0, "{:?}", report.rows[0]);
    let path = dir.path().join("episodes/expert/000.json");
    let flight = load_flight(&path).unwrap();
    // it reads back to itself
    let again: crate::FlightJson =
        serde_json::from_str(&serde_json::to_string(&flight).unwrap()).unwrap();
    assert_eq!(again, flight);
    let truth = crate::world::draw_world(
        &config.world,
        0,
        config.seed,
        config.loop_.timeout_s + 11.0,
        config.loop_.path_segment_s,
        "t",
    )
    .unwrap();
    let obstacle = &truth.obstacles[0];
    let tracking = &flight.tracking;
    assert!(tracking.len() > 5, "{}", tracking.len());
    let mut measured = Vec::new();
    for (k, instant) in tracking.iter().enumerate() {
        // one entry per replanning instant, every 0.2 s
        assert!(
            (instant.t - k as f64 * 0.2).abs() < 1e-9,
            "{k}: {}",
            instant.t
        );
        assert_eq!(instant.obstacles.len(), 1);
        let o = &instant.obstacles[0];
        assert_eq!(o.measurements.len(), if k == 0 { 1 } else { 4 }, "{k}");
        for m in &o.measurements {
            assert!(m.t <= instant.t + 1e-9);
            let truth_m = obstacle.center_at(m.t);
            let d = (nalgebra::Vector3::from(m.center) - truth_m).abs().max();
            assert!(d < 0.02 * 6.0, "{}: {d}", m.t);
            measured.push(m.t);
        }
        assert_eq!(o.velocity.is_some(), k > 0);
        if k >= 5 {
            // the estimate is near the truth and better known than one measurement
            let err = (nalgebra::Vector3::from(o.center) - obstacle.center_at(instant.t)).norm();
            assert!(err < 0.1, "{k}: {err}");
            assert!(
                o.position_sigma.iter().all(|s| *s > 0.0 && *s < 0.02),
                "{o:?}"
            );
            assert!(o.velocity_sigma.unwrap().iter().all(|s| *s > 0.0));
        }
    }
    // the sensor's instants, each once, in order
    for (k, t) in measured.iter().enumerate() {
        assert!((t - k as f64 / 20.0).abs() < 1e-12, "{k}: {t}");
    }
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("\"tracking\"") && text.contains("\"position_sigma\""));
    // the same seeds measure the same noise: a second run writes the same flight
    let second = tempfile::tempdir().unwrap();
    run_simulation(&config, second.path(), &RunOptions::default()).unwrap();
    assert_eq!(
        load_flight(&second.path().join("episodes/expert/000.json")).unwrap(),
        flight
    );
    // an exact or constant-velocity flight has no `tracking`
    for prediction in ["exact", "constant-velocity"] {
        let other = tempfile::tempdir().unwrap();
        let text = TRACKED.replace(
            "prediction = \"tracked\"",
            &format!("prediction = \"{prediction}\""),
        );
        let c = SimConfig::parse(&text, Path::new("t.toml")).unwrap();
        run_simulation(&c, other.path(), &RunOptions::default()).unwrap();
        let written =
            std::fs::read_to_string(other.path().join("episodes/expert/000.json")).unwrap();
        assert!(!written.contains("tracking"), "{prediction}");
        assert!(load_flight(&other.path().join("episodes/expert/000.json"))
            .unwrap()
            .tracking
            .is_empty());
    }
}
