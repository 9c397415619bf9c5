//! Figures with plotters: s-plane maps (poles, zeros, root loci) and
//! frequency plots, as SVG (`.svg`) or PNG (`.png`) by the file's name.
//! Text is drawn with DejaVu Sans, read from the system (Debian's
//! `fonts-dejavu-core`; `MAGLEV_FONT` names another TrueType file).

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::lti::C64;

/// Where the font is looked for.
const FONT_PATHS: [&str; 2] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// Registers the font once; the error names the files looked for.
fn font() -> Result<(), String> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            let candidates: Vec<String> = std::env::var("MAGLEV_FONT")
                .into_iter()
                .chain(FONT_PATHS.iter().map(|s| s.to_string()))
                .collect();
            let bytes = candidates
                .iter()
                .find_map(|p| std::fs::read(p).ok())
                .ok_or_else(|| {
                    format!(
                        "figures need a TrueType font: none of {} exists (install Debian's \
                         fonts-dejavu-core, or set MAGLEV_FONT)",
                        candidates.join(", ")
                    )
                })?;
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
                .map_err(|_| "the font file is not a TrueType font".to_string())
        })
        .clone()
}

/// One panel of an s-plane figure.
pub struct SPlanePanel {
    pub title: String,
    /// Named point sets with their marker: (legend, points, marker).
    pub series: Vec<(String, Vec<C64>, Marker)>,
    /// Visible window: re from..to, im from..to (rad/s).
    pub re: (f64, f64),
    pub im: (f64, f64),
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Marker {
    /// Open-loop poles.
    Cross(RGBColor),
    /// Zeros.
    Circle(RGBColor),
    /// Root-locus points.
    Dot(RGBColor),
    /// Closed-loop poles at the design gain (the dissertation's squares).
    Square(RGBColor),
}

pub const BLUE_: RGBColor = RGBColor(31, 119, 180);
pub const ORANGE_: RGBColor = RGBColor(255, 127, 14);
pub const GREEN_: RGBColor = RGBColor(44, 160, 44);
pub const RED_: RGBColor = RGBColor(214, 39, 40);
pub const GREY_: RGBColor = RGBColor(120, 120, 120);

type Err = Box<dyn std::error::Error>;

fn splane_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    p: &SPlanePanel,
) -> Result<(), Err>
where
    DB::ErrorType: 'static,
{
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(45)
        .build_cartesian_2d(p.re.0..p.re.1, p.im.0..p.im.1)?;
    chart
        .configure_mesh()
        .x_desc("Re s (1/s)")
        .y_desc("Im s (rad/s)")
        .label_style(("sans-serif", 11))
        .light_line_style(TRANSPARENT)
        .draw()?;
    chart.draw_series(LineSeries::new([(0.0, p.im.0), (0.0, p.im.1)], GREY_))?;
    let inside = |s: &C64| s.re >= p.re.0 && s.re <= p.re.1 && s.im >= p.im.0 && s.im <= p.im.1;
    for (label, points, marker) in &p.series {
        let pts: Vec<(f64, f64)> = points
            .iter()
            .filter(|s| inside(s))
            .map(|s| (s.re, s.im))
            .collect();
        let anno = match *marker {
            Marker::Cross(c) => {
                chart.draw_series(pts.iter().map(|&q| Cross::new(q, 5, c.stroke_width(2))))?
            }
            Marker::Circle(c) => {
                chart.draw_series(pts.iter().map(|&q| Circle::new(q, 5, c.stroke_width(2))))?
            }
            Marker::Dot(c) => {
                chart.draw_series(pts.iter().map(|&q| Circle::new(q, 1, c.filled())))?
            }
            Marker::Square(c) => chart.draw_series(pts.iter().map(|&q| {
                EmptyElement::at(q) + Rectangle::new([(-4, -4), (4, 4)], c.stroke_width(2))
            }))?,
        };
        let color = match *marker {
            Marker::Cross(c) | Marker::Circle(c) | Marker::Dot(c) | Marker::Square(c) => c,
        };
        anno.label(label.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 4), (x + 8, y + 4)], color.filled()));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(GREY_)
        .label_font(("sans-serif", 11))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()?;
    Ok(())
}

/// One curve of a frequency plot: (w rad/s, value) points.
pub struct Curve {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub color: RGBColor,
    pub dashed: bool,
}

/// One panel of a frequency plot: curves over a log frequency axis.
pub struct FrequencyPanel {
    pub title: String,
    pub y_desc: String,
    /// The value axis (log scale), values clamped into it.
    pub y: (f64, f64),
    pub curves: Vec<Curve>,
}

fn frequency_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    p: &FrequencyPanel,
) -> Result<(), Err>
where
    DB::ErrorType: 'static,
{
    let (lo, hi) = p
        .curves
        .iter()
        .flat_map(|c| c.points.iter().map(|q| q.0))
        .fold((f64::INFINITY, 0.0_f64), |(a, b), w| (a.min(w), b.max(w)));
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(45)
        .build_cartesian_2d((lo..hi).log_scale(), (p.y.0..p.y.1).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("frequency (rad/s)")
        .y_desc(p.y_desc.as_str())
        .label_style(("sans-serif", 11))
        .light_line_style(TRANSPARENT)
        .draw()?;
    for Curve {
        label,
        points,
        color,
        dashed,
    } in &p.curves
    {
        let style = color.stroke_width(2);
        let pts: Vec<(f64, f64)> = points
            .iter()
            .map(|&(w, v)| (w, v.clamp(p.y.0, p.y.1)))
            .collect();
        let anno = if *dashed {
            chart.draw_series(DashedLineSeries::new(pts.iter().cloned(), 6, 4, style))?
        } else {
            chart.draw_series(LineSeries::new(pts.iter().cloned(), style))?
        };
        let c = *color;
        anno.label(label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 14, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(GREY_)
        .label_font(("sans-serif", 11))
        .position(SeriesLabelPosition::MiddleLeft)
        .draw()?;
    Ok(())
}

/// A figure of panels in a grid of `cols` columns.
pub enum Panel {
    SPlane(SPlanePanel),
    Frequency(FrequencyPanel),
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    panels: &[Panel],
    cols: usize,
) -> Result<(), Err>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let rows = panels.len().div_ceil(cols.max(1));
    let areas = root.split_evenly((rows, cols.max(1)));
    for (area, panel) in areas.iter().zip(panels) {
        match panel {
            Panel::SPlane(p) => splane_panel(area, p)?,
            Panel::Frequency(p) => frequency_panel(area, p)?,
        }
    }
    root.present()?;
    Ok(())
}

/// Writes the panels to `path` (`.svg` or `.png`), each panel 420 x 320 px.
pub fn figure(path: &Path, panels: &[Panel], cols: usize) -> Result<(), String> {
    font()?;
    let rows = panels.len().div_ceil(cols.max(1)) as u32;
    let size = (420 * cols as u32, 320 * rows);
    let result = match path.extension().and_then(|e| e.to_str()) {
        Some("svg") => draw(
            SVGBackend::new(path, size).into_drawing_area(),
            panels,
            cols,
        ),
        Some("png") => draw(
            BitMapBackend::new(path, size).into_drawing_area(),
            panels,
            cols,
        ),
        _ => return Err(format!("{}: a figure is .svg or .png", path.display())),
    };
    result.map_err(|e| format!("{}: {e}", path.display()))
}
