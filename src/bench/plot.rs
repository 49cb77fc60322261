//! Line plots with error bands and heat maps as SVG (plotters), rasterised to PNG (resvg).

use std::path::Path;

use plotters::prelude::*;

/// One curve: label, points `(x, y, half-width of the band)`.
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64, f64)>,
}

/// One panel of a multi-panel line figure.
#[derive(Debug, Clone)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub log_x: bool,
    /// Lower end of the y axis (lines below it are cut off); `None` fits the data.
    pub y_floor: Option<f64>,
    /// Extend the y axis downwards so that the legend (lower right) sits below every curve
    /// instead of over them.
    pub legend_below: bool,
    pub series: Vec<Series>,
}

/// Height in pixels of the legend box of `n` series at the label font below.
fn legend_height(n: usize) -> f64 {
    15.0 * n as f64 + 10.0
}

const COLOURS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn bounds(panel: &Panel) -> (f64, f64, f64, f64) {
    let mut b = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for s in &panel.series {
        for &(x, y, e) in &s.points {
            let x = if panel.log_x { x.log10() } else { x };
            b = (b.0.min(x), b.1.max(x), b.2.min(y - e), b.3.max(y + e));
        }
    }
    if !b.0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    if let Some(f) = panel.y_floor {
        b.2 = b.2.max(f);
    }
    let pad_y = ((b.3 - b.2) * 0.05).max(1e-6);
    let pad_x = ((b.1 - b.0) * 0.02).max(1e-6);
    (b.0 - pad_x, b.1 + pad_x, b.2 - pad_y, b.3 + pad_y)
}

/// A tick label with three significant digits (`0.001`, `0.0316`, `10`, `2000`).
fn tick(v: f64) -> String {
    if v.abs() < 1e-12 {
        return "0".into();
    }
    if !v.is_finite() {
        return format!("{v}");
    }
    let digits = (2 - v.abs().log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Draw panels on a grid of `cols` columns and write `path` (.svg) and the same name in .png.
pub fn line_panels(path: &Path, panels: &[Panel], cols: usize, panel_size: (u32, u32)) -> anyhow::Result<()> {
    let rows = panels.len().div_ceil(cols);
    let size = (panel_size.0 * cols as u32, panel_size.1 * rows as u32);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE)?;
        let areas = root.split_evenly((rows, cols));
        for (panel, area) in panels.iter().zip(areas) {
            let (x0, x1, mut y0, y1) = bounds(panel);
            if panel.legend_below {
                // The plotting area is the panel less caption, x labels and margins; lower y0
                // until the legend's share of that height lies under the data.
                let plot_height = f64::from(panel_size.1) - 75.0;
                let share = (legend_height(panel.series.len()) / plot_height).min(0.8);
                y0 -= (y1 - y0) * share / (1.0 - share);
            }
            let log_x = panel.log_x;
            let mut chart = ChartBuilder::on(&area)
                .caption(&panel.title, ("sans-serif", 16))
                .margin(8)
                .x_label_area_size(36)
                .y_label_area_size(52)
                .build_cartesian_2d(x0..x1, y0..y1)?;
            chart
                .configure_mesh()
                .x_desc(&panel.x_label)
                .y_desc(&panel.y_label)
                .x_label_formatter(&|x| if log_x { tick(10f64.powf(*x)) } else { tick(*x) })
                .y_label_formatter(&|y| tick(*y))
                .draw()?;
            for (i, s) in panel.series.iter().enumerate() {
                let c = COLOURS[i % COLOURS.len()];
                let tx = |x: f64| if log_x { x.log10() } else { x };
                if s.points.iter().any(|p| p.2 > 0.0) {
                    let mut band: Vec<(f64, f64)> = s.points.iter().map(|p| (tx(p.0), p.1 + p.2)).collect();
                    band.extend(s.points.iter().rev().map(|p| (tx(p.0), p.1 - p.2)));
                    chart.draw_series(std::iter::once(Polygon::new(band, c.mix(0.18))))?;
                }
                chart
                    .draw_series(LineSeries::new(
                        s.points.iter().map(|p| (tx(p.0), p.1)),
                        c.stroke_width(2),
                    ))?
                    .label(&s.label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2)));
                chart.draw_series(s.points.iter().map(|p| Circle::new((tx(p.0), p.1), 2, c.filled())))?;
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 11))
                .position(SeriesLabelPosition::LowerRight)
                .draw()?;
        }
        root.present()?;
    }
    write_svg_and_png(path, &svg)
}

/// A heat map of `values[row][col]` over the given axis ticks, with an optional marker.
#[allow(clippy::too_many_arguments)]
pub fn heat_map(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    xs: &[f64],
    ys: &[f64],
    values: &[Vec<f64>],
    markers: &[(f64, f64, &str)],
) -> anyhow::Result<()> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (560, 480)).into_drawing_area();
        root.fill(&WHITE)?;
        let (lo, hi) = values
            .iter()
            .flatten()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| (l.min(v), h.max(v)));
        let n_x = xs.len();
        let n_y = ys.len();
        let caption = format!("{title}; colour range {lo:.3} to {hi:.3}");
        let mut chart = ChartBuilder::on(&root)
            .caption(caption, ("sans-serif", 14))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..n_x as f64, 0f64..n_y as f64)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .x_label_formatter(&|x| xs.get(*x as usize).map_or(String::new(), |v| tick(*v)))
            .y_label_formatter(&|y| ys.get(*y as usize).map_or(String::new(), |v| tick(*v)))
            .draw()?;
        let span = (hi - lo).max(1e-12);
        chart.draw_series(values.iter().enumerate().flat_map(|(r, row)| {
            row.iter().enumerate().map(move |(c, &v)| {
                let t = ((v - lo) / span).clamp(0.0, 1.0);
                let colour = viridis(t);
                Rectangle::new(
                    [(c as f64, r as f64), (c as f64 + 1.0, r as f64 + 1.0)],
                    colour.filled(),
                )
            })
        }))?;
        for &(x, y, label) in markers {
            chart.draw_series(std::iter::once(Text::new(
                label.to_string(),
                (x, y),
                ("sans-serif", 18).into_font().color(&RED),
            )))?;
        }
        root.present()?;
    }
    write_svg_and_png(path, &svg)
}

fn viridis(t: f64) -> RGBColor {
    // A few stops of the viridis map, linearly interpolated.
    const STOPS: [(f64, f64, f64); 5] = [
        (68., 1., 84.),
        (59., 82., 139.),
        (33., 145., 140.),
        (94., 201., 98.),
        (253., 231., 37.),
    ];
    let x = t * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let mix = |p: f64, q: f64| (p + (q - p) * f).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Write the SVG text and a PNG rendering of it next to it.
pub fn write_svg_and_png(path: &Path, svg: &str) -> anyhow::Result<()> {
    std::fs::write(path.with_extension("svg"), svg)?;
    let mut opt = resvg::usvg::Options::default();
    let db = opt.fontdb_mut();
    db.load_system_fonts();
    // plotters writes the generic family `sans-serif`: map it to a font that is installed.
    let family = ["DejaVu Sans", "Liberation Sans", "Noto Sans", "Arial", "Helvetica"]
        .into_iter()
        .find(|f| db.faces().any(|face| face.families.iter().any(|(name, _)| name == f)))
        .map(str::to_string)
        .or_else(|| {
            db.faces()
                .next()
                .and_then(|face| face.families.first().map(|(n, _)| n.clone()))
        });
    if let Some(f) = family {
        db.set_sans_serif_family(f);
    }
    let tree = resvg::usvg::Tree::from_str(svg, &opt)?;
    let size = tree.size().to_int_size();
    let mut pixmap =
        resvg::tiny_skia::Pixmap::new(size.width(), size.height()).ok_or_else(|| anyhow::anyhow!("empty image"))?;
    resvg::render(&tree, resvg::tiny_skia::Transform::default(), &mut pixmap.as_mut());
    pixmap.save_png(path.with_extension("png"))?;
    Ok(())
}
