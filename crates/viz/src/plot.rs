//! Static plots with plotters, PNG or SVG by the output's extension: trajectories of one query
//! (top view x–y and side view x–z), the training loss curve (log y) and cost distributions
//! (box plots with every sample drawn). Text uses DejaVu Sans shipped in `assets/`, so PNGs
//! need no system font. The loss curve and the cost distributions are in `plot/charts.rs`; every
//! plot shares the font, the styles and the PNG/SVG dispatch defined here.

use std::path::Path;
use std::sync::OnceLock;

use cgd_scenario::Scenario;
use cgd_trajectory::Trajectory;
use nalgebra::Vector3;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::VizError;

/// DejaVu Sans (Bitstream Vera licence, see `assets/DejaVuSans-LICENSE.txt`).
static DEJAVU_SANS: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const FONT_FAMILY: &str = "sans-serif";

/// Size of the trajectory figure (pixels): two panels side by side.
pub const TRAJECTORY_FIGURE_PX: (u32, u32) = (1400, 650);
/// Size of the loss-curve and cost-distribution figures (pixels).
pub const CHART_FIGURE_PX: (u32, u32) = (900, 600);
/// Sampling period of drawn curves (s).
const CURVE_SAMPLE_PERIOD_S: f64 = 0.02;

/// One epoch of training, as plotted by [`plot_loss_curve`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossRow {
    pub epoch: usize,
    pub train_loss: f64,
    /// `None` when the epoch had no validation pass.
    pub valid_loss: Option<f64>,
}

/// Output formats, chosen by the file extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageFormat {
    Png,
    Svg,
}

impl ImageFormat {
    /// `.png` or `.svg` (case-insensitive); anything else is refused naming the file.
    pub fn from_path(path: &Path) -> Result<Self, VizError> {
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase());
        match ext.as_deref() {
            Some("png") => Ok(Self::Png),
            Some("svg") => Ok(Self::Svg),
            _ => Err(VizError::UnsupportedFormat {
                path: path.display().to_string(),
            }),
        }
    }
}

fn register_font() -> Result<(), VizError> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font(FONT_FAMILY, FontStyle::Normal, DEJAVU_SANS)
                .map_err(|_| "the embedded DejaVu Sans font could not be parsed".to_string())
        })
        .clone()
        .map_err(VizError::Font)
}

/// Error text of a plotters drawing error.
fn draw_err<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> String {
    e.to_string()
}

fn temp_path(path: &Path, ext: &str) -> std::path::PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "plot".into());
    path.with_file_name(format!(".{name}.{}.tmp.{ext}", std::process::id()))
}

/// Something that can draw itself on any plotters backend.
trait Figure {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>
    where
        DB::ErrorType: 'static;
}

fn render_figure<F: Figure>(path: &Path, size_px: (u32, u32), figure: &F) -> Result<(), VizError> {
    let format = ImageFormat::from_path(path)?;
    register_font()?;
    let shown = path.display().to_string();
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| VizError::Io {
            path: shown.clone(),
            source: e,
        })?;
    }
    let drawing = |message: String| VizError::Draw {
        path: shown.clone(),
        message,
    };
    let (tmp, result) = match format {
        ImageFormat::Png => {
            let tmp = temp_path(path, "png");
            let result = (|| {
                let root = BitMapBackend::new(&tmp, size_px).into_drawing_area();
                figure.draw(&root)?;
                root.present().map_err(draw_err)
            })();
            (tmp, result)
        }
        ImageFormat::Svg => {
            let tmp = temp_path(path, "svg");
            let result = (|| {
                let root = SVGBackend::new(&tmp, size_px).into_drawing_area();
                figure.draw(&root)?;
                root.present().map_err(draw_err)
            })();
            (tmp, result)
        }
    };
    if let Err(message) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(drawing(message));
    }
    std::fs::rename(&tmp, path).map_err(|e| VizError::Io {
        path: shown,
        source: e,
    })
}

/// A padded range holding every value (a unit range around a single value).
fn padded_range(values: impl Iterator<Item = f64>, pad_fraction: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() || !hi.is_finite() {
        return (0.0, 1.0);
    }
    let span = (hi - lo).max(1e-9);
    let pad = (span * pad_fraction).max(0.05);
    (lo - pad, hi + pad)
}

fn sampled(trajectory: &Trajectory) -> Vec<Vector3<f64>> {
    let t_final_s = trajectory.t_final_s();
    let steps = (t_final_s / CURVE_SAMPLE_PERIOD_S).ceil().max(1.0) as usize;
    (0..=steps)
        .map(|k| {
            trajectory
                .position
                .value((k as f64 * CURVE_SAMPLE_PERIOD_S).min(t_final_s))
        })
        .collect()
}

struct TrajectoryFigure<'a> {
    scenario: &'a Scenario,
    trajectories: &'a [Trajectory],
    highlight: Option<usize>,
    title: &'a str,
}

/// Index of the trajectory sample closest to the obstacle centre at the same instant, and
/// that instant (s).
fn closest_approach_s(scenario: &Scenario, trajectory: &Trajectory) -> f64 {
    let t_final_s = trajectory.t_final_s();
    let steps = (t_final_s / CURVE_SAMPLE_PERIOD_S).ceil().max(1.0) as usize;
    let mut best = (f64::INFINITY, 0.0);
    for k in 0..=steps {
        let t_s = (k as f64 * CURVE_SAMPLE_PERIOD_S).min(t_final_s);
        let d =
            (trajectory.position.value(t_s) - scenario.observed_obstacle().center_at(t_s)).norm();
        if d < best.0 {
            best = (d, t_s);
        }
    }
    best.1
}

impl Figure for TrajectoryFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE).map_err(draw_err)?;
        let root = root
            .titled(self.title, (FONT_FAMILY, 24))
            .map_err(draw_err)?;
        let (width, _) = root.dim_in_pixel();
        let (top, side) = root.split_horizontally((width / 2) as i32);
        let curves: Vec<Vec<Vector3<f64>>> = self.trajectories.iter().map(sampled).collect();
        let longest_s = self
            .trajectories
            .iter()
            .map(Trajectory::t_final_s)
            .fold(0.0, f64::max)
            .max(1e-3);
        let obstacles = &self.scenario.obstacles;
        let path_steps = 100usize;
        let obstacle_paths: Vec<Vec<Vector3<f64>>> = obstacles
            .iter()
            .map(|obstacle| {
                (0..=path_steps)
                    .map(|k| obstacle.center_at(k as f64 * longest_s / path_steps as f64))
                    .collect()
            })
            .collect();
        let highlighted = self.highlight.and_then(|i| self.trajectories.get(i));
        let closest_s = highlighted.map(|t| closest_approach_s(self.scenario, t));
        let start = self.scenario.start.position;
        let goal = self.scenario.goal;
        let endpoints = [start, goal];
        let mut box_corners = Vec::new();
        for obstacle in obstacles {
            let half = obstacle.inflated_size * 0.5;
            for t_s in std::iter::once(0.0).chain(closest_s) {
                let c = obstacle.center_at(t_s);
                box_corners.push(c - half);
                box_corners.push(c + half);
            }
        }

        // axis 1 is y (top view) or z (side view)
        for (area, axis, label) in [(&top, 1usize, "y [m]"), (&side, 2usize, "z [m]")] {
            let all = || {
                curves
                    .iter()
                    .flatten()
                    .chain(obstacle_paths.iter().flatten())
                    .chain(box_corners.iter())
                    .chain(endpoints.iter())
            };
            let (x_lo, x_hi) = padded_range(all().map(|p| p.x), 0.08);
            let (v_lo, v_hi) = padded_range(all().map(|p| p[axis]), 0.08);
            // equal scale on both axes: widen the shorter range
            let (x_lo, x_hi, v_lo, v_hi) = equalise(x_lo, x_hi, v_lo, v_hi, area.dim_in_pixel());
            let panel_title = if axis == 1 {
                "top view (x-y)"
            } else {
                "side view (x-z)"
            };
            let mut chart = ChartBuilder::on(area)
                .caption(panel_title, (FONT_FAMILY, 18))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(55)
                .build_cartesian_2d(x_lo..x_hi, v_lo..v_hi)
                .map_err(draw_err)?;
            chart
                .configure_mesh()
                .x_desc("x [m]")
                .y_desc(label)
                .label_style((FONT_FAMILY, 14))
                .light_line_style(RGBColor(235, 235, 235))
                .draw()
                .map_err(draw_err)?;
            let project = |p: &Vector3<f64>| (p.x, p[axis]);

            // obstacles: box at t = 0 (solid), at the closest approach (dashed look: lighter);
            // the legend names the first one's
            for (index, obstacle) in obstacles.iter().enumerate() {
                let half = obstacle.inflated_size * 0.5;
                let obstacle_path = &obstacle_paths[index];
                let labelled = index == 0;
                let box_at = |t_s: f64| {
                    let c = obstacle.center_at(t_s);
                    let lo = c - half;
                    let hi = c + half;
                    vec![
                        (lo.x, lo[axis]),
                        (hi.x, lo[axis]),
                        (hi.x, hi[axis]),
                        (lo.x, hi[axis]),
                        (lo.x, lo[axis]),
                    ]
                };
                chart
                    .draw_series(std::iter::once(Polygon::new(
                        box_at(0.0),
                        RGBColor(220, 60, 60).mix(0.15).filled(),
                    )))
                    .map_err(draw_err)?;
                let outline = chart
                    .draw_series(std::iter::once(PathElement::new(
                        box_at(0.0),
                        RGBColor(200, 40, 40).stroke_width(2),
                    )))
                    .map_err(draw_err)?;
                if labelled {
                    outline
                        .label("obstacle (inflated) at t = 0")
                        .legend(|(x, y)| {
                            Rectangle::new([(x, y - 5), (x + 16, y + 5)], RGBColor(200, 40, 40))
                        });
                }
                if let Some(t_s) = closest_s {
                    let closest = chart
                        .draw_series(std::iter::once(PathElement::new(
                            box_at(t_s),
                            RGBColor(240, 130, 130).stroke_width(1),
                        )))
                        .map_err(draw_err)?;
                    if labelled {
                        closest
                            .label(format!("obstacle at closest approach, t = {t_s:.2} s"))
                            .legend(|(x, y)| {
                                PathElement::new(vec![(x, y), (x + 16, y)], RGBColor(240, 130, 130))
                            });
                    }
                }
                let centre_path = chart
                    .draw_series(std::iter::once(PathElement::new(
                        obstacle_path.iter().map(project).collect::<Vec<_>>(),
                        RGBColor(200, 40, 40).stroke_width(1),
                    )))
                    .map_err(draw_err)?;
                if labelled {
                    centre_path
                        .label(format!("obstacle centre path, 0-{longest_s:.1} s"))
                        .legend(|(x, y)| {
                            PathElement::new(vec![(x, y), (x + 16, y)], RGBColor(200, 40, 40))
                        });
                }
            }

            // trajectories: others first (thin), the highlighted one last (thick)
            let others = RGBColor(120, 130, 160).mix(0.8);
            let mut labelled_other = false;
            for (i, curve) in curves.iter().enumerate() {
                if Some(i) == self.highlight {
                    continue;
                }
                let series = chart
                    .draw_series(LineSeries::new(
                        curve.iter().map(project),
                        others.stroke_width(1),
                    ))
                    .map_err(draw_err)?;
                if !labelled_other {
                    labelled_other = true;
                    series
                        .label("trajectories")
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], others));
                }
            }
            if let Some(curve) = self.highlight.and_then(|i| curves.get(i)) {
                let chosen = RGBColor(240, 130, 0);
                chart
                    .draw_series(LineSeries::new(
                        curve.iter().map(project),
                        chosen.stroke_width(3),
                    ))
                    .map_err(draw_err)?
                    .label("chosen")
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 16, y)], chosen.stroke_width(3))
                    });
            }
            let start_color = RGBColor(30, 80, 220);
            chart
                .draw_series(std::iter::once(Circle::new(
                    project(&start),
                    6,
                    start_color.filled(),
                )))
                .map_err(draw_err)?
                .label("start")
                .legend(move |(x, y)| Circle::new((x + 8, y), 5, start_color.filled()));
            let goal_color = RGBColor(20, 160, 60);
            chart
                .draw_series(std::iter::once(TriangleMarker::new(
                    project(&goal),
                    9,
                    goal_color.filled(),
                )))
                .map_err(draw_err)?
                .label("goal")
                .legend(move |(x, y)| TriangleMarker::new((x + 8, y), 6, goal_color.filled()));
            chart
                .configure_series_labels()
                .label_font((FONT_FAMILY, 13))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.3))
                .position(SeriesLabelPosition::UpperLeft)
                .draw()
                .map_err(draw_err)?;
        }
        Ok(())
    }
}

/// Widens one of two ranges so that a metre is as long on both axes of an area of `dim_px`.
fn equalise(
    x_lo: f64,
    x_hi: f64,
    y_lo: f64,
    y_hi: f64,
    dim_px: (u32, u32),
) -> (f64, f64, f64, f64) {
    let (w, h) = (dim_px.0.max(1) as f64, dim_px.1.max(1) as f64);
    let (x_span, y_span) = (x_hi - x_lo, y_hi - y_lo);
    if x_span / w > y_span / h {
        let wanted = x_span / w * h;
        let mid = 0.5 * (y_lo + y_hi);
        (x_lo, x_hi, mid - 0.5 * wanted, mid + 0.5 * wanted)
    } else {
        let wanted = y_span / h * w;
        let mid = 0.5 * (x_lo + x_hi);
        (mid - 0.5 * wanted, mid + 0.5 * wanted, y_lo, y_hi)
    }
}

/// Plots every trajectory of one query in a top view (x–y) and a side view (x–z): the
/// highlighted one thick and orange, the others thin grey-blue; the start, the goal, the
/// obstacle's inflated box at t = 0 (and where it is when the highlighted trajectory passes
/// closest) and its centre path over the longest trajectory's duration.
pub fn plot_trajectories(
    path: &Path,
    scenario: &Scenario,
    trajectories: &[Trajectory],
    highlight: Option<usize>,
    title: &str,
) -> Result<(), VizError> {
    render_figure(
        path,
        TRAJECTORY_FIGURE_PX,
        &TrajectoryFigure {
            scenario,
            trajectories,
            highlight,
            title,
        },
    )
}

mod charts;
#[cfg(test)]
use charts::quantile;
pub use charts::{plot_cost_distributions, plot_loss_curve};

#[cfg(test)]
mod tests;
