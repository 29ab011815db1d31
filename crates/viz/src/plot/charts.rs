//! The charts: the training loss curve (log y) and the cost distributions (box plots with
//! every sample drawn).

use super::*;

struct LossFigure<'a> {
    rows: &'a [LossRow],
}

impl Figure for LossFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE).map_err(draw_err)?;
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let values = self
            .rows
            .iter()
            .flat_map(|r| std::iter::once(r.train_loss).chain(r.valid_loss))
            .filter(|&v| positive(v));
        let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
        let (lo, hi) = if lo.is_finite() && hi.is_finite() {
            (lo / 1.5, hi * 1.5)
        } else {
            (1e-3, 1.0)
        };
        let first_epoch = self.rows.iter().map(|r| r.epoch).min().unwrap_or(0);
        let last_epoch = self
            .rows
            .iter()
            .map(|r| r.epoch)
            .max()
            .unwrap_or(1)
            .max(first_epoch + 1);
        let mut chart = ChartBuilder::on(root)
            .caption("training loss", (FONT_FAMILY, 22))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(first_epoch as f64..last_epoch as f64, (lo..hi).log_scale())
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc("epoch")
            .y_desc("loss (log scale)")
            .label_style((FONT_FAMILY, 14))
            .y_label_formatter(&|v| format!("{v:.1e}"))
            .draw()
            .map_err(draw_err)?;
        let train = RGBColor(30, 90, 200);
        chart
            .draw_series(LineSeries::new(
                self.rows
                    .iter()
                    .filter(|r| positive(r.train_loss))
                    .map(|r| (r.epoch as f64, r.train_loss)),
                train.stroke_width(2),
            ))
            .map_err(draw_err)?
            .label("train")
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], train.stroke_width(2))
            });
        let valid = RGBColor(230, 120, 0);
        let valid_points: Vec<(f64, f64)> = self
            .rows
            .iter()
            .filter_map(|r| {
                r.valid_loss
                    .filter(|&v| positive(v))
                    .map(|v| (r.epoch as f64, v))
            })
            .collect();
        if !valid_points.is_empty() {
            chart
                .draw_series(LineSeries::new(
                    valid_points.iter().copied(),
                    valid.stroke_width(2),
                ))
                .map_err(draw_err)?
                .label("validation")
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 16, y)], valid.stroke_width(2))
                });
            chart
                .draw_series(
                    valid_points
                        .iter()
                        .map(|&p| Circle::new(p, 3, valid.filled())),
                )
                .map_err(draw_err)?;
        }
        chart
            .configure_series_labels()
            .label_font((FONT_FAMILY, 14))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.3))
            .draw()
            .map_err(draw_err)?;
        Ok(())
    }
}

/// Plots training (and validation, where present) loss per epoch on a logarithmic y axis;
/// non-positive or non-finite losses are left out.
pub fn plot_loss_curve(path: &Path, rows: &[LossRow]) -> Result<(), VizError> {
    render_figure(path, CHART_FIGURE_PX, &LossFigure { rows })
}

/// Quartiles (linear interpolation between order statistics) of sorted finite values.
pub(super) fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let i = pos.floor() as usize;
    let j = (i + 1).min(sorted.len() - 1);
    sorted[i] + (sorted[j] - sorted[i]) * (pos - i as f64)
}

struct CostFigure<'a> {
    series: &'a [(String, Vec<f64>)],
    title: &'a str,
}

impl Figure for CostFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE).map_err(draw_err)?;
        let sorted: Vec<Vec<f64>> = self
            .series
            .iter()
            .map(|(_, values)| {
                let mut v: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
                v.sort_by(f64::total_cmp);
                v
            })
            .collect();
        let (lo, hi) = padded_range(sorted.iter().flatten().copied(), 0.05);
        let n = self.series.len().max(1);
        let labels: Vec<String> = self.series.iter().map(|(name, _)| name.clone()).collect();
        let mut chart = ChartBuilder::on(root)
            .caption(self.title, (FONT_FAMILY, 22))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(-0.5..(n as f64 - 0.5), lo..hi)
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n)
            .x_label_formatter(&|x| {
                let i = x.round();
                if (x - i).abs() < 1e-6 && i >= 0.0 {
                    labels.get(i as usize).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .y_desc("cost J")
            .label_style((FONT_FAMILY, 14))
            .draw()
            .map_err(draw_err)?;
        let palette = [
            RGBColor(30, 90, 200),
            RGBColor(230, 120, 0),
            RGBColor(20, 150, 60),
            RGBColor(190, 40, 40),
            RGBColor(120, 60, 170),
            RGBColor(110, 110, 110),
        ];
        for (i, values) in sorted.iter().enumerate() {
            if values.is_empty() {
                continue;
            }
            let color = palette[i % palette.len()];
            let x = i as f64;
            let (q1, median, q3) = (
                quantile(values, 0.25),
                quantile(values, 0.5),
                quantile(values, 0.75),
            );
            let iqr = q3 - q1;
            let low_whisker = values
                .iter()
                .copied()
                .find(|&v| v >= q1 - 1.5 * iqr)
                .unwrap_or(q1);
            let high_whisker = values
                .iter()
                .rev()
                .copied()
                .find(|&v| v <= q3 + 1.5 * iqr)
                .unwrap_or(q3);
            let w = 0.3;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x - w, q1), (x + w, q3)],
                    color.mix(0.2).filled(),
                )))
                .map_err(draw_err)?;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x - w, q1), (x + w, q3)],
                    color.stroke_width(2),
                )))
                .map_err(draw_err)?;
            let lines = vec![
                vec![(x - w, median), (x + w, median)],
                vec![(x, q3), (x, high_whisker)],
                vec![(x, q1), (x, low_whisker)],
                vec![(x - w / 2.0, high_whisker), (x + w / 2.0, high_whisker)],
                vec![(x - w / 2.0, low_whisker), (x + w / 2.0, low_whisker)],
            ];
            chart
                .draw_series(
                    lines
                        .into_iter()
                        .map(|l| PathElement::new(l, color.stroke_width(2))),
                )
                .map_err(draw_err)?;
            // every sample, spread deterministically across the box width
            let count = values.len();
            chart
                .draw_series(values.iter().enumerate().map(|(k, &v)| {
                    let spread = if count > 1 {
                        (k as f64 * 0.618_034).fract() - 0.5
                    } else {
                        0.0
                    };
                    Circle::new((x + spread * w, v), 2, color.mix(0.6).filled())
                }))
                .map_err(draw_err)?;
        }
        Ok(())
    }
}

/// Box plots of cost per named series (quartiles, whiskers at 1.5 IQR, every sample drawn as a
/// dot), e.g. one series per checkpoint; non-finite values are left out.
pub fn plot_cost_distributions(
    path: &Path,
    series: &[(String, Vec<f64>)],
    title: &str,
) -> Result<(), VizError> {
    render_figure(path, CHART_FIGURE_PX, &CostFigure { series, title })
}
