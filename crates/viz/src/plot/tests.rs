//! Tests of the plots: trajectories to PNG and SVG, the loss and cost plots, an unknown
//! extension refused, and the quartiles.

use super::*;
use crate::test_support::{sample_scenario, sample_trajectories};

/// Width and height from a PNG's IHDR chunk, after checking the signature.
fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    assert_eq!(&bytes[12..16], b"IHDR");
    let w = u32::from_be_bytes([bytes[16], bytes[17], bytes[18], bytes[19]]);
    let h = u32::from_be_bytes([bytes[20], bytes[21], bytes[22], bytes[23]]);
    (w, h)
}

#[test]
fn trajectory_plot_png_and_svg() {
    let scenario = sample_scenario();
    let trajectories = sample_trajectories(&scenario);
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("sub/traj.png");
    plot_trajectories(&png, &scenario, &trajectories, Some(1), "test").unwrap();
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(png_size(&bytes), TRAJECTORY_FIGURE_PX);
    // the text was drawn (a blank white image compresses to almost nothing)
    assert!(bytes.len() > 10_000, "PNG is {} bytes", bytes.len());
    let svg = dir.path().join("traj.svg");
    plot_trajectories(&svg, &scenario, &trajectories, None, "no highlight").unwrap();
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.starts_with("<svg") || text.contains("<svg"));
    assert!(text.contains("top view"));
    // no temporary files are left
    assert_eq!(
        std::fs::read_dir(dir.path().join("sub")).unwrap().count(),
        1
    );
}

#[test]
fn loss_and_cost_plots() {
    let dir = tempfile::tempdir().unwrap();
    let rows: Vec<LossRow> = (0..20)
        .map(|e| LossRow {
            epoch: e,
            train_loss: 1.0 / (1.0 + e as f64),
            valid_loss: (e % 5 == 0).then(|| 1.2 / (1.0 + e as f64)),
        })
        .collect();
    let png = dir.path().join("loss.png");
    plot_loss_curve(&png, &rows).unwrap();
    assert_eq!(png_size(&std::fs::read(&png).unwrap()), CHART_FIGURE_PX);
    let svg = dir.path().join("loss.svg");
    plot_loss_curve(&svg, &rows).unwrap();
    assert!(std::fs::metadata(&svg).unwrap().len() > 0);
    // empty input still draws axes
    plot_loss_curve(&dir.path().join("empty.png"), &[]).unwrap();

    let series = vec![
        (
            "mlp".to_string(),
            (0..50).map(|i| 17.0 + (i % 7) as f64).collect(),
        ),
        ("ddpm".to_string(), vec![18.0, 19.5, f64::NAN, 40.0]),
        ("empty".to_string(), vec![]),
    ];
    let png = dir.path().join("cost.PNG");
    plot_cost_distributions(&png, &series, "cost").unwrap();
    assert_eq!(png_size(&std::fs::read(&png).unwrap()), CHART_FIGURE_PX);
    let svg = dir.path().join("cost.svg");
    plot_cost_distributions(&svg, &series, "cost").unwrap();
    assert!(std::fs::read_to_string(&svg).unwrap().contains("ddpm"));
}

#[test]
fn unknown_extension_is_refused() {
    let scenario = sample_scenario();
    match plot_trajectories(Path::new("x.jpg"), &scenario, &[], None, "t") {
        Err(VizError::UnsupportedFormat { path }) => assert_eq!(path, "x.jpg"),
        other => panic!("expected UnsupportedFormat, got {other:?}"),
    }
}

#[test]
fn quartiles() {
    let v = [1.0, 2.0, 3.0, 4.0, 5.0];
    assert_eq!(quantile(&v, 0.5), 3.0);
    assert_eq!(quantile(&v, 0.25), 2.0);
    assert_eq!(quantile(&[7.0], 0.75), 7.0);
}
