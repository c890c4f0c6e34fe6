//! The report's plots, each drawn by plotters into an RGB buffer of its own.

use crate::font;
use grasp_core::RgbImage;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::ops::Range;

pub const WIDTH: u32 = 720;
pub const HEIGHT: u32 = 440;

pub const BLUE_: RGBColor = RGBColor(31, 119, 180);
pub const ORANGE_: RGBColor = RGBColor(255, 127, 14);
pub const GREEN_: RGBColor = RGBColor(44, 160, 44);
pub const RED_: RGBColor = RGBColor(214, 39, 40);
pub const GREY_: RGBColor = RGBColor(150, 150, 150);
/// The fine grid: barely there, so the data stands out.
const LIGHT: RGBColor = RGBColor(242, 242, 242);

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type Chart<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Every plot's frame: title, margins, label areas, the axes' ranges.
fn chart<'a, 'b>(area: &'a Area<'b>, title: &str, xs: Range<f64>, ys: Range<f64>) -> Result<Chart<'a, 'b>, String> {
    ChartBuilder::on(area)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(xs, ys)
        .map_err(err)
}

/// Axes with their descriptions and a faint grid.
fn axes(c: &mut Chart, x_desc: &str, y_desc: &str) -> Result<(), String> {
    c.configure_mesh().x_desc(x_desc).y_desc(y_desc).label_style(("sans-serif", 13)).light_line_style(LIGHT).draw().map_err(err)
}

/// The series' legend box.
fn legend<'a, 'b: 'a>(c: &mut Chart<'a, 'b>, at: SeriesLabelPosition) -> Result<(), String> {
    c.configure_series_labels().position(at).background_style(WHITE.mix(0.85)).border_style(BLACK).label_font(("sans-serif", 13)).draw().map_err(err)
}

pub(crate) fn err(e: impl std::fmt::Display) -> String {
    format!("drawing a plot: {e}")
}

/// Draws with `f` on a white canvas of `w` x `h`.
pub fn render(w: u32, h: u32, f: impl FnOnce(&Area) -> Result<(), String>) -> Result<RgbImage, String> {
    font::ensure()?;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        f(&root)?;
        root.present().map_err(err)?;
    }
    Ok(RgbImage::from_raw(w as usize, h as usize, buf).expect("w*h*3 bytes"))
}

/// The values' extent with a margin (a unit around a single value).
pub fn span(values: impl IntoIterator<Item = f64>) -> Range<f64> {
    let (lo, hi) = values.into_iter().filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        return 0.0..1.0;
    }
    let pad = if hi > lo { 0.06 * (hi - lo) } else { lo.abs().max(1.0) * 0.1 };
    (lo - pad)..(hi + pad)
}

/// A set of points drawn in one colour, named in the legend.
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub colour: RGBColor,
}

/// Points of several series over one x axis (accuracy against a setting).
pub fn scatter(title: &str, x_desc: &str, y_desc: &str, series: &[Series], y_range: Option<Range<f64>>) -> Result<RgbImage, String> {
    render(WIDTH, HEIGHT, |root| {
        let xs = span(series.iter().flat_map(|s| s.points.iter().map(|p| p.0)));
        let ys = y_range.clone().unwrap_or_else(|| span(series.iter().flat_map(|s| s.points.iter().map(|p| p.1))));
        let mut chart = chart(root, title, xs, ys)?;
        axes(&mut chart, x_desc, y_desc)?;
        for s in series {
            let c = s.colour;
            chart
                .draw_series(s.points.iter().map(|&p| Circle::new(p, 5, c.filled())))
                .map_err(err)?
                .label(s.label.as_str())
                .legend(move |(x, y)| Circle::new((x + 8, y), 5, c.filled()));
        }
        legend(&mut chart, SeriesLabelPosition::LowerRight)?;
        Ok(())
    })
}

/// Colour of `t` in [0, 1] on a light-yellow to dark-blue scale.
pub fn heat_colour(t: f64) -> RGBColor {
    let stops = [(255.0, 255.0, 204.0), (65.0, 182.0, 196.0), (37.0, 52.0, 148.0)];
    let t = t.clamp(0.0, 1.0) * 2.0;
    let (a, b, f) = if t < 1.0 { (stops[0], stops[1], t) } else { (stops[1], stops[2], t - 1.0) };
    let mix = |x: f64, y: f64| (x + (y - x) * f).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Bin edges over `values`: each distinct value its own bin when they repeat (a grid's few
/// choices), else up to `n` equal bins (about the square root of the count: continuous values
/// from a random search).
pub fn bins(values: &[f64], n: usize) -> Vec<f64> {
    let mut distinct: Vec<f64> = values.to_vec();
    distinct.sort_by(f64::total_cmp);
    distinct.dedup();
    if distinct.len() == 1 || (distinct.len() <= n && distinct.len() < values.len()) {
        // Edges halfway between neighbours.
        let mut edges = Vec::with_capacity(distinct.len() + 1);
        let half = |i: usize| if distinct.len() > 1 { (distinct[i.min(distinct.len() - 1)] - distinct[i.saturating_sub(1)]) / 2.0 } else { 0.5 };
        edges.push(distinct[0] - half(1).max(1e-9));
        for i in 1..distinct.len() {
            edges.push((distinct[i - 1] + distinct[i]) / 2.0);
        }
        edges.push(distinct[distinct.len() - 1] + half(distinct.len() - 1).max(1e-9));
        return edges;
    }
    let (lo, hi) = (distinct[0], distinct[distinct.len() - 1]);
    let n = ((values.len() as f64).sqrt().ceil() as usize).clamp(2, n);
    (0..=n).map(|i| lo + (hi - lo) * i as f64 / n as f64).collect()
}

fn bin_of(edges: &[f64], v: f64) -> Option<usize> {
    (0..edges.len() - 1).find(|&i| v >= edges[i] && (v < edges[i + 1] || (i + 2 == edges.len() && v <= edges[i + 1])))
}

/// Mean value per (x, y) bin, each cell labelled with its mean and trial count.
pub fn heatmap(title: &str, x_desc: &str, y_desc: &str, cells: &[(f64, f64, f64)]) -> Result<RgbImage, String> {
    let xs: Vec<f64> = cells.iter().map(|c| c.0).collect();
    let ys: Vec<f64> = cells.iter().map(|c| c.1).collect();
    let (ex, ey) = (bins(&xs, 6), bins(&ys, 6));
    let mut sum = vec![vec![(0.0, 0usize); ey.len() - 1]; ex.len() - 1];
    for &(x, y, v) in cells {
        if let (Some(i), Some(j)) = (bin_of(&ex, x), bin_of(&ey, y)) {
            sum[i][j].0 += v;
            sum[i][j].1 += 1;
        }
    }
    let means: Vec<f64> = sum.iter().flatten().filter(|c| c.1 > 0).map(|c| c.0 / c.1 as f64).collect();
    let (lo, hi) = means.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    render(WIDTH, HEIGHT, |root| {
        let (plot, bar) = root.split_horizontally(WIDTH - 90);
        let mut chart = chart(&plot, title, ex[0]..ex[ex.len() - 1], ey[0]..ey[ey.len() - 1])?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .label_style(("sans-serif", 13))
            .light_line_style(LIGHT)
            .draw()
            .map_err(err)?;
        for (i, col) in sum.iter().enumerate() {
            for (j, &(s, n)) in col.iter().enumerate() {
                let (x0, x1, y0, y1) = (ex[i], ex[i + 1], ey[j], ey[j + 1]);
                if n == 0 {
                    chart.draw_series(std::iter::once(Rectangle::new([(x0, y0), (x1, y1)], RGBColor(235, 235, 235).filled()))).map_err(err)?;
                    continue;
                }
                let m = s / n as f64;
                let t = if hi > lo { (m - lo) / (hi - lo) } else { 0.5 };
                chart.draw_series(std::iter::once(Rectangle::new([(x0, y0), (x1, y1)], heat_colour(t).filled()))).map_err(err)?;
                let ink = if t > 0.55 { WHITE } else { BLACK };
                let label = format!("{:.1}% ({n})", 100.0 * m);
                let style = TextStyle::from(("sans-serif", 13).into_font()).color(&ink).pos(Pos::new(HPos::Center, VPos::Center));
                chart.draw_series(std::iter::once(Text::new(label, ((x0 + x1) / 2.0, (y0 + y1) / 2.0), style))).map_err(err)?;
            }
        }
        // The colour scale.
        let steps = 40;
        let (top, bottom) = (60i32, HEIGHT as i32 - 60);
        for k in 0..steps {
            let y0 = bottom - (bottom - top) * (k + 1) / steps;
            let y1 = bottom - (bottom - top) * k / steps;
            bar.draw(&Rectangle::new([(20, y0), (44, y1)], heat_colour(k as f64 / (steps - 1) as f64).filled())).map_err(err)?;
        }
        let t = |s: String, y: i32| bar.draw(&Text::new(s, (14, y), ("sans-serif", 12))).map_err(err);
        t(format!("{:.1}%", 100.0 * hi), top - 18)?;
        t(format!("{:.1}%", 100.0 * lo), bottom + 6)?;
        t("top-1".into(), bottom + 22)?;
        Ok(())
    })
}

/// ms per image against accuracy; the Pareto front (nothing faster is as accurate) in red,
/// joined in ms order.
pub fn pareto(title: &str, y_desc: &str, points: &[(f64, f64)], front: &[bool]) -> Result<RgbImage, String> {
    render(WIDTH, HEIGHT, |root| {
        let xs = span(points.iter().map(|p| p.0));
        let ys = span(points.iter().map(|p| p.1));
        let mut chart = chart(root, title, xs, ys)?;
        axes(&mut chart, "ms per image (preprocessing + scoring)", y_desc)?;
        let mut on: Vec<(f64, f64)> = points.iter().zip(front).filter(|(_, f)| **f).map(|(p, _)| *p).collect();
        on.sort_by(|a, b| a.0.total_cmp(&b.0));
        chart
            .draw_series(points.iter().zip(front).filter(|(_, f)| !**f).map(|(&p, _)| Circle::new(p, 5, BLUE_.filled())))
            .map_err(err)?
            .label("trial")
            .legend(|(x, y)| Circle::new((x + 8, y), 5, BLUE_.filled()));
        chart.draw_series(LineSeries::new(on.clone(), RED_.stroke_width(2))).map_err(err)?;
        chart
            .draw_series(on.iter().map(|&p| Circle::new(p, 7, RED_.filled())))
            .map_err(err)?
            .label("Pareto front")
            .legend(|(x, y)| Circle::new((x + 8, y), 7, RED_.filled()));
        legend(&mut chart, SeriesLabelPosition::LowerRight)?;
        Ok(())
    })
}

/// Per-frame curves (faint) and their mean (bold) over iterations.
pub fn convergence(title: &str, curves: &[Vec<f64>]) -> Result<RgbImage, String> {
    let len = curves.iter().map(Vec::len).max().unwrap_or(1).max(1);
    let mean: Vec<(f64, f64)> = (0..len)
        .filter_map(|i| {
            // A frame that stopped early keeps its final best.
            let v: Vec<f64> = curves.iter().filter_map(|c| c.get(i).or(c.last()).copied()).collect();
            (!v.is_empty()).then(|| (i as f64, v.iter().sum::<f64>() / v.len() as f64))
        })
        .collect();
    render(WIDTH, HEIGHT, |root| {
        let ys = span(curves.iter().flatten().copied());
        let mut chart = chart(root, title, -0.3..(len as f64 - 0.7).max(1.0), ys)?;
        chart
            .configure_mesh()
            .x_desc("swarm iteration (0 = initial swarm)")
            .y_desc("global best score")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(err)?;
        let faint = RGBColor(160, 190, 220);
        for (k, c) in curves.iter().enumerate() {
            let s = chart.draw_series(LineSeries::new(c.iter().enumerate().map(|(i, &v)| (i as f64, v)), faint.stroke_width(1))).map_err(err)?;
            if k == 0 {
                s.label("one frame").legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], faint.stroke_width(2)));
            }
        }
        chart
            .draw_series(LineSeries::new(mean, BLUE_.stroke_width(3)))
            .map_err(err)?
            .label("mean over frames")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLUE_.stroke_width(3)));
        legend(&mut chart, SeriesLabelPosition::LowerRight)?;
        Ok(())
    })
}

/// Histograms of several samples of scores in [0, 1], side by side in each bin, over the
/// part of [0, 1] the samples occupy (from the 0.05 step below their least value).
pub fn histogram(title: &str, x_desc: &str, samples: &[Series], n_bins: usize) -> Result<RgbImage, String> {
    let least = samples.iter().flat_map(|s| s.points.iter().map(|p| p.0)).fold(1.0f64, f64::min);
    let lo = ((least.clamp(0.0, 1.0) * 20.0).floor() / 20.0).min(0.95);
    let counts: Vec<Vec<usize>> = samples
        .iter()
        .map(|s| {
            let mut c = vec![0usize; n_bins];
            for &(v, _) in &s.points {
                let t = (v.clamp(lo, 1.0) - lo) / (1.0 - lo);
                c[((t * n_bins as f64) as usize).min(n_bins - 1)] += 1;
            }
            c
        })
        .collect();
    let top = counts.iter().flatten().copied().max().unwrap_or(1).max(1) as f64;
    render(WIDTH, HEIGHT, |root| {
        let mut chart = chart(root, title, lo..1.0, 0.0..top * 1.1)?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc("frames")
            .y_label_formatter(&|v| format!("{v:.0}"))
            .label_style(("sans-serif", 13))
            .light_line_style(LIGHT)
            .draw()
            .map_err(err)?;
        let width = (1.0 - lo) / n_bins as f64;
        let k = samples.len().max(1) as f64;
        for (si, (s, c)) in samples.iter().zip(&counts).enumerate() {
            let col = s.colour;
            chart
                .draw_series(c.iter().enumerate().filter(|(_, n)| **n > 0).map(|(b, &n)| {
                    let x0 = lo + b as f64 * width + si as f64 * width / k;
                    Rectangle::new([(x0, 0.0), (x0 + width / k * 0.9, n as f64)], col.filled())
                }))
                .map_err(err)?
                .label(format!("{} ({})", s.label, s.points.len()))
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], col.filled()));
        }
        legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_give_each_of_few_values_its_own_cell() {
        let e = bins(&[1.0, 1.5, 2.0, 1.5], 6);
        // Distinct continuous values: about sqrt(count) equal bins.
        assert_eq!(bins(&[0.1, 0.2, 0.35, 0.5, 0.9], 6).len(), 4);
        assert_eq!(e.len(), 4);
        assert_eq!(bin_of(&e, 1.0), Some(0));
        assert_eq!(bin_of(&e, 1.5), Some(1));
        assert_eq!(bin_of(&e, 2.0), Some(2));
        // 20 distinct values: ceil(sqrt(20)) = 5 equal bins, the top value in the last.
        let many: Vec<f64> = (0..20).map(|i| f64::from(i) / 19.0).collect();
        let e = bins(&many, 6);
        assert_eq!(e.len(), 6);
        assert_eq!(bin_of(&e, 1.0), Some(4));
        assert_eq!(bins(&(0..100).map(f64::from).collect::<Vec<_>>(), 6).len(), 7, "at most n bins");
        assert_eq!(bins(&[0.7], 6).len(), 2);
    }

    #[test]
    fn span_pads_and_survives_one_value() {
        let s = span([0.5]);
        assert!(s.start < 0.5 && s.end > 0.5);
        let s = span([0.0, 1.0]);
        assert!(s.start < 0.0 && s.end > 1.0);
    }
}
