//! SVG figures of the experiments, drawn with plotters into a string: points and lines on
//! numeric axes, and bars (with optional ± whiskers) on a categorical axis.
//!
//! Pure: each function returns the SVG text; writing it is the caller's business.

use plotters::coord::Shift;
use plotters::prelude::*;
use thiserror::Error;

use crate::sync::Mode;

const SIZE: (u32, u32) = (800, 500);
const FONT: &str = "sans-serif";

/// plotters refused to draw.
#[derive(Debug, Error)]
#[error("cannot draw the figure: {0}")]
pub struct PlotError(String);

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for PlotError {
    fn from(e: DrawingAreaErrorKind<E>) -> PlotError {
        PlotError(e.to_string())
    }
}

/// The colour a controller is drawn in, in every figure.
pub fn mode_color(mode: Mode) -> RGBColor {
    match mode {
        Mode::None => RGBColor(214, 39, 40),
        Mode::Full => RGBColor(31, 119, 180),
        Mode::Intermittent => RGBColor(44, 160, 44),
    }
}

/// One set of points on an [`xy`] figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// The legend entry; `None` draws the series without one (e.g. further trials of a
    /// mode already in the legend).
    pub legend: Option<String>,
    pub color: RGBColor,
    pub points: Vec<(f64, f64)>,
    /// Join the points with a line, in the given order.
    pub joined: bool,
}

/// Axis labels and the title of a figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Labels<'a> {
    pub title: &'a str,
    pub x: &'a str,
    pub y: &'a str,
}

/// A padded range around `values`, from 0 when `from_zero` (and always non-empty).
fn range(values: impl Iterator<Item = f64>, from_zero: bool) -> std::ops::Range<f64> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return 0.0..1.0;
    }
    let lo = if from_zero { lo.min(0.0) } else { lo };
    let pad = ((hi - lo) * 0.05).max(1e-3);
    let lo = if from_zero && lo >= 0.0 {
        0.0
    } else {
        lo - pad
    };
    lo..hi + pad
}

fn canvas(svg: &mut String) -> DrawingArea<SVGBackend<'_>, Shift> {
    SVGBackend::with_string(svg, SIZE).into_drawing_area()
}

/// Points (and lines) on numeric axes; the y axis starts at 0.
pub fn xy(labels: Labels, series: &[Series]) -> Result<String, PlotError> {
    let mut svg = String::new();
    {
        let root = canvas(&mut svg);
        root.fill(&WHITE)?;
        let points = || series.iter().flat_map(|s| s.points.iter().copied());
        let mut chart = ChartBuilder::on(&root)
            .caption(labels.title, (FONT, 20))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(
                range(points().map(|p| p.0), false),
                range(points().map(|p| p.1), true),
            )?;
        chart
            .configure_mesh()
            .x_desc(labels.x)
            .y_desc(labels.y)
            .draw()?;
        for s in series {
            let color = s.color;
            if s.joined {
                chart.draw_series(LineSeries::new(s.points.iter().copied(), color))?;
            }
            let drawn = chart.draw_series(PointSeries::<_, _, Circle<_, _>, _>::new(
                s.points.iter().copied(),
                3,
                color.filled(),
            ))?;
            if let Some(name) = &s.legend {
                drawn
                    .label(name.as_str())
                    .legend(move |(x, y)| Circle::new((x + 10, y), 4, color.filled()));
            }
        }
        if series.iter().any(|s| s.legend.is_some()) {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()?;
        }
        root.present()?;
    }
    Ok(svg)
}

/// One bar of a [`bars`] figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Bar {
    pub label: String,
    pub color: RGBColor,
    /// `None` leaves the slot empty (nothing to show, e.g. no trial finished).
    pub value: Option<f64>,
    /// Drawn as a whisker of ± this around the value.
    pub spread: Option<f64>,
}

/// Bars on a categorical x axis, from 0.
pub fn bars(labels: Labels, bars: &[Bar]) -> Result<String, PlotError> {
    let mut svg = String::new();
    {
        let root = canvas(&mut svg);
        root.fill(&WHITE)?;
        let tops = bars
            .iter()
            .filter_map(|b| b.value.map(|v| v + b.spread.unwrap_or(0.0)));
        let y = range(tops, true);
        let n = bars.len().max(1);
        let mut chart = ChartBuilder::on(&root)
            .caption(labels.title, (FONT, 20))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            // plotters' integer ranges include their end: 0..n - 1 holds n slots.
            .build_cartesian_2d((0..n - 1).into_segmented(), y)?;
        let name = |v: &SegmentValue<usize>| match v {
            SegmentValue::CenterOf(i) | SegmentValue::Exact(i) => {
                bars.get(*i).map_or(String::new(), |b| b.label.clone())
            }
            SegmentValue::Last => String::new(),
        };
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n)
            .x_label_formatter(&name)
            .x_desc(labels.x)
            .y_desc(labels.y)
            .draw()?;
        for (i, b) in bars.iter().enumerate() {
            let Some(v) = b.value else { continue };
            let mut bar = Rectangle::new(
                [
                    (SegmentValue::Exact(i), 0.0),
                    (SegmentValue::Exact(i + 1), v),
                ],
                b.color.mix(0.8).filled(),
            );
            bar.set_margin(0, 0, 20, 20);
            chart.draw_series([bar])?;
            if let Some(s) = b.spread {
                let at = || SegmentValue::CenterOf(i);
                chart.draw_series([PathElement::new(
                    [(at(), (v - s).max(0.0)), (at(), v + s)],
                    BLACK.stroke_width(2),
                )])?;
            }
        }
        root.present()?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels() -> Labels<'static> {
        Labels {
            title: "t",
            x: "x",
            y: "y",
        }
    }

    #[test]
    fn xy_draws_an_svg_with_its_legend() {
        let svg = xy(
            labels(),
            &[Series {
                legend: Some("Int. Sync".into()),
                color: mode_color(Mode::Intermittent),
                points: vec![(0.0, 1.0), (1.0, 2.0)],
                joined: true,
            }],
        )
        .unwrap();
        assert!(svg.starts_with("<svg"), "{svg}");
        assert!(svg.trim_end().ends_with("</svg>"));
        assert!(svg.contains("Int. Sync"));
        assert!(svg.contains("<circle"));
        // Nothing to draw still gives a figure.
        assert!(xy(labels(), &[]).unwrap().contains("</svg>"));
    }

    #[test]
    fn bars_label_each_slot_and_skip_missing_values() {
        let bar = |label: &str, value| Bar {
            label: label.into(),
            color: mode_color(Mode::None),
            value,
            spread: Some(0.5),
        };
        let svg = bars(labels(), &[bar("X Only", Some(1.7)), bar("6D", None)]).unwrap();
        assert!(
            bars(labels(), &[bar("one", Some(1.0))])
                .unwrap()
                .contains("one")
        );
        assert!(bars(labels(), &[]).unwrap().contains("</svg>"));
        assert!(svg.contains("X Only") && svg.contains("6D"), "{svg}");
        assert!(svg.contains("<polyline"), "the whisker");
    }

    #[test]
    fn ranges_are_padded_and_never_empty() {
        assert_eq!(range([].into_iter(), true), 0.0..1.0);
        let r = range([2.0, 4.0].into_iter(), true);
        assert_eq!(r.start, 0.0);
        assert!(r.end > 4.0);
        let r = range([2.0, 2.0, f64::NAN].into_iter(), false);
        assert!(r.start < 2.0 && r.end > 2.0);
    }
}
