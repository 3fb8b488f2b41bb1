//! The run folder's figures, as PNG, from the [`Record`] (either run mode) and the
//! scenario: the paper's Fig. 9/10 (trajectory), Fig. 7 (minimum range), Fig. 4 (blind-spot
//! range error), Fig. 10 right (v and ω), plus the latency histogram and NMPC solve times.
//!
//! Drawn with plotters' bitmap backend; text through ab_glyph with a bundled DejaVu Sans
//! subset (`assets/`), so nothing is needed from the system (no fontconfig, no freetype);
//! PNG through the `png` crate. A figure without data is skipped (logged, and `render`
//! leaves it out of its list), never a panic: an interrupted run still gets the rest.
//!
//! Time axes are seconds since the first ground truth (the first message of any kind if
//! there is none).

use crate::record::Record;
use ipc_types::{SolverStatus, stale};
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use safenav_sim::scenario::{Scenario, ShapeKind};
use std::f64::consts::{FRAC_PI_2, TAU};
use std::ops::Range;
use std::path::{Path, PathBuf};

/// The figures, in report order: file name and caption.
pub const FIGURES: &[(&str, &str)] = &[
    ("trajectory.png", "Trajectory with obstacles, d_safe and NMPC predictions (paper Fig. 9/10)"),
    ("min_range.png", "Minimum range over time: truth, sector-filtered LiDAR, fused (paper Fig. 7)"),
    ("blind_spot_error.png", "Range error while the nearest obstacle is in the LiDAR's blind sector (paper Fig. 4)"),
    ("velocity.png", "Speed v and yaw rate ω, commanded and applied (paper Fig. 10 right)"),
    ("latency_hist.png", "Sensor → command latency"),
    ("solve_times.png", "NMPC solve time per command"),
];

/// The paper's safety distance from an obstacle's surface (m).
pub const D_SAFE_M: f64 = 0.5;

/// Why the figures could not be written.
#[derive(Debug)]
pub enum PlotError {
    /// The bundled font did not load.
    Font,
    /// Drawing one figure failed.
    Draw { file: &'static str, what: String },
    /// Writing one figure failed.
    Io { path: PathBuf, source: std::io::Error },
}

impl std::fmt::Display for PlotError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Font => write!(f, "the bundled plot font is not a valid font"),
            Self::Draw { file, what } => write!(f, "drawing {file}: {what}"),
            Self::Io { path, source } => write!(f, "{}: {source}", path.display()),
        }
    }
}

impl std::error::Error for PlotError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

const FONT: &[u8] = include_bytes!("../assets/DejaVuSans-subset.ttf");
const FAMILY: &str = "sans-serif";

fn register_font() -> Result<(), PlotError> {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *DONE.get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok { Ok(()) } else { Err(PlotError::Font) }
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type Chart<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;
type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// What a figure function says about its data.
enum Drawn {
    Yes,
    /// Nothing to draw: why.
    Skipped(&'static str),
}

/// Draws the figures into `dir`; returns the files written. Figures without data are
/// skipped (see [`FIGURES`] for the full list).
pub fn render(sc: &Scenario, rec: &Record, dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    register_font()?;
    let data = Data::of(sc, rec);
    let mut written = Vec::new();
    type Figure = fn(&Data, &Area<'_>) -> Result<Drawn, Box<dyn std::error::Error>>;
    let figures: [(&'static str, (u32, u32), Figure); 6] = [
        ("trajectory.png", (1200, 800), trajectory),
        ("min_range.png", (1100, 550), min_range),
        ("blind_spot_error.png", (1100, 550), blind_spot_error),
        ("velocity.png", (1100, 750), velocity),
        ("latency_hist.png", (900, 550), latency_hist),
        ("solve_times.png", (1100, 550), solve_times),
    ];
    for (file, (w, h), draw) in figures {
        let mut buf = vec![0u8; w as usize * h as usize * 3];
        let drawn = {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            let drawn = root
                .fill(&WHITE)
                .map_err(|e| e.to_string())
                .and_then(|()| draw(&data, &root).map_err(|e| e.to_string()))
                .and_then(|d| root.present().map(|()| d).map_err(|e| e.to_string()));
            drawn.map_err(|what| PlotError::Draw { file, what })?
        };
        match drawn {
            Drawn::Yes => {
                let path = dir.join(file);
                write_png(&path, &buf, (w, h))?;
                written.push(path);
            }
            Drawn::Skipped(why) => tracing::info!("{file} not drawn: {why}"),
        }
    }
    Ok(written)
}

/// Renders into `dir` and describes the outcome for report.json: the figures drawn, those
/// skipped (no data), the render time, or the error.
pub fn for_report(sc: &Scenario, rec: &Record, dir: &Path) -> serde_json::Value {
    let start = std::time::Instant::now();
    let result = render(sc, rec, dir);
    let render_ms = start.elapsed().as_secs_f64() * 1e3;
    match result {
        Ok(files) => {
            let names: Vec<&str> = files.iter().filter_map(|p| p.file_name()?.to_str()).collect();
            let skipped: Vec<&str> = FIGURES.iter().map(|f| f.0).filter(|f| !names.contains(f)).collect();
            serde_json::json!({"files": names, "skipped": skipped, "render_ms": render_ms})
        }
        Err(e) => {
            tracing::warn!("plots: {e}");
            serde_json::json!({"files": [], "error": e.to_string(), "render_ms": render_ms})
        }
    }
}

/// The figures section of report.md, from [`for_report`]'s value.
pub fn markdown(plots: &serde_json::Value) -> String {
    let mut s = String::from("\n## Figures\n\n");
    if let Some(e) = plots["error"].as_str() {
        s += &format!(
            "_not drawn: {e}_
"
        );
        return s;
    }
    let has = |key: &str, f: &str| plots[key].as_array().is_some_and(|a| a.iter().any(|v| v == f));
    for (file, caption) in FIGURES {
        if has("files", file) {
            s += &format!("{caption}\n\n![{}]({file})\n\n", file.trim_end_matches(".png"));
        } else if has("skipped", file) {
            s += &format!("{caption}: _not drawn, no data in this run_\n\n");
        }
    }
    s
}

fn write_png(path: &Path, rgb: &[u8], (w, h): (u32, u32)) -> Result<(), PlotError> {
    let io = |source| PlotError::Io { path: path.to_path_buf(), source };
    let file = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    let mut enc = png::Encoder::new(file, w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Fast);
    let to_io = |e: png::EncodingError| PlotError::Io { path: path.to_path_buf(), source: std::io::Error::other(e) };
    let mut w = enc.write_header().map_err(to_io)?;
    w.write_image_data(rgb).map_err(to_io)?;
    w.finish().map_err(to_io)
}

/// The series the figures draw, in seconds and SI units.
struct Data<'a> {
    sc: &'a Scenario,
    rec: &'a Record,
    t0: u64,
    /// Last time of any series (s), at least 1.
    t_end: f64,
}

impl<'a> Data<'a> {
    fn of(sc: &'a Scenario, rec: &'a Record) -> Self {
        let firsts = [
            rec.truth.first().map(|t| t.header.stamp_ns),
            rec.states.first().map(|s| s.header.stamp_ns),
            rec.commands.first().map(|c| c.header.stamp_ns),
            rec.applied.first().map(|a| a.header.stamp_ns),
            rec.lidar_min.first().map(|l| l.stamp_ns),
        ];
        let t0 = firsts[0].or_else(|| firsts.iter().flatten().min().copied()).unwrap_or(0);
        let lasts = [
            rec.truth.last().map(|t| t.header.stamp_ns),
            rec.states.last().map(|s| s.header.stamp_ns),
            rec.commands.last().map(|c| c.header.stamp_ns),
            rec.applied.last().map(|a| a.header.stamp_ns),
            rec.lidar_min.last().map(|l| l.stamp_ns),
        ];
        let mut d = Self { sc, rec, t0, t_end: 1.0 };
        d.t_end = lasts.iter().flatten().map(|&s| d.t(s)).fold(1.0, f64::max);
        d
    }

    fn t(&self, stamp_ns: u64) -> f64 {
        if self.rec.truth.is_empty() { (stamp_ns as f64 - self.t0 as f64) / 1e9 } else { self.rec.secs(stamp_ns) }
    }
}

/// Least and greatest finite value, padded by `pad` of the span (a flat series gets ±0.5).
fn bounds(values: impl IntoIterator<Item = f64>, pad: f64) -> Option<Range<f64>> {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if lo > hi {
        return None;
    }
    if hi - lo < 1e-9 {
        return Some(lo - 0.5..hi + 0.5);
    }
    let p = (hi - lo) * pad;
    Some(lo - p..hi + p)
}

/// Runs of consecutive finite points: a line breaks where a value is infinite (nothing
/// seen) instead of jumping off the chart.
fn segments(points: impl IntoIterator<Item = (f64, f64)>) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
    for (x, y) in points {
        if x.is_finite() && y.is_finite() {
            out.last_mut().expect("never empty").push((x, y));
        } else if !out.last().expect("never empty").is_empty() {
            out.push(Vec::new());
        }
    }
    out.retain(|s| !s.is_empty());
    out
}

/// A tick label: no trailing zeros, no "-0".
fn tick(v: &f64) -> String {
    let s = format!("{:.3}", if v.abs() < 1e-9 { 0.0 } else { *v });
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

/// Room above the data for the legend: `frac` of the span added on top.
fn headroom(y: Range<f64>, frac: f64) -> Range<f64> {
    y.start..y.end + (y.end - y.start) * frac
}

fn font(size: u32) -> TextStyle<'static> {
    (FAMILY, size).into_font().color(&BLACK)
}

const TRUTH: RGBColor = RGBColor(31, 119, 180);
const EKF: RGBColor = RGBColor(255, 127, 14);
const LIDAR: RGBColor = RGBColor(44, 160, 44);
const PREDICTION: RGBColor = RGBColor(148, 103, 189);
const OBSTACLE: RGBColor = RGBColor(90, 90, 90);
const PERSON: RGBColor = RGBColor(214, 39, 40);
const REFERENCE: RGBColor = RGBColor(120, 120, 120);

/// A chart over `area` with time on x, the caption on top and the mesh drawn.
fn time_chart<'a, 'b>(
    area: &'a Area<'b>,
    caption: &str,
    t_end: f64,
    y: Range<f64>,
    y_desc: &str,
) -> Result<Chart<'a, 'b>, Box<dyn std::error::Error>> {
    let mut chart = ChartBuilder::on(area)
        .caption(caption, font(22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_end, y)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc(y_desc)
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .label_style(font(15))
        .axis_desc_style(font(17))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    Ok(chart)
}

fn legend<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>, pos: SeriesLabelPosition) -> DrawResult {
    chart
        .configure_series_labels()
        .position(pos)
        .label_font(font(15))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .draw()?;
    Ok(())
}

/// A legend entry: a short line in the series' style.
fn key(style: ShapeStyle) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], style)
}

/// Draws `points` as lines broken at non-finite values, labelled once. A line wider than
/// one pixel is drawn as parallel one-pixel lines: plotters outlines wide lines as
/// polygons, whose joins shoot spikes across the figure at the sharp corners of a
/// step-shaped series (seen on v and ω).
fn line(
    chart: &mut Chart<'_, '_>,
    points: impl IntoIterator<Item = (f64, f64)>,
    style: ShapeStyle,
    label: &str,
) -> DrawResult {
    let w = style.stroke_width.max(1) as i32;
    let thin = ShapeStyle { stroke_width: 1, ..style };
    // Data units per pixel on each axis.
    let (x, y) = (chart.x_range(), chart.y_range());
    let (p0, p1) = (chart.backend_coord(&(x.start, y.start)), chart.backend_coord(&(x.end, y.end)));
    let per_px =
        ((x.end - x.start) / f64::from((p1.0 - p0.0).max(1)), (y.end - y.start) / f64::from((p0.1 - p1.1).max(1)));
    let mut offsets = vec![(0, 0)];
    for k in 1..=(w - 1) / 2 + (w - 1) % 2 {
        offsets.extend([(k, 0), (0, k)]);
        if k <= (w - 1) / 2 {
            offsets.extend([(-k, 0), (0, -k)]);
        }
    }
    for (i, seg) in segments(points).into_iter().enumerate() {
        for &(dx, dy) in &offsets {
            let (ox, oy) = (f64::from(dx) * per_px.0, f64::from(dy) * per_px.1);
            let s = chart.draw_series(LineSeries::new(seg.iter().map(|&(a, b)| (a + ox, b + oy)), thin))?;
            if i == 0 && (dx, dy) == (0, 0) {
                s.label(label).legend(key(style));
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Trajectory (Fig. 9/10)
// ---------------------------------------------------------------------------------------

fn circle(c: [f64; 2], r: f64) -> Vec<(f64, f64)> {
    (0..=96).map(|k| k as f64 * TAU / 96.0).map(|a| (c[0] + r * a.cos(), c[1] + r * a.sin())).collect()
}

/// The outline of a box (`size` = width, depth; `yaw` rad) grown by `grow` (rounded
/// corners): the set of points within `grow` of the box.
fn box_outline(c: [f64; 2], size: [f64; 2], yaw: f64, grow: f64) -> Vec<(f64, f64)> {
    let (hx, hy) = (size[0] / 2.0, size[1] / 2.0);
    let corners = [(hx, hy, 0.0), (-hx, hy, FRAC_PI_2), (-hx, -hy, 2.0 * FRAC_PI_2), (hx, -hy, 3.0 * FRAC_PI_2)];
    let mut local = Vec::new();
    for (x, y, a0) in corners {
        if grow > 0.0 {
            for k in 0..=12 {
                let a = a0 + FRAC_PI_2 * k as f64 / 12.0;
                local.push((x + grow * a.cos(), y + grow * a.sin()));
            }
        } else {
            local.push((x, y));
        }
    }
    local.push(local[0]);
    let (s, co) = yaw.sin_cos();
    local.into_iter().map(|(x, y)| (c[0] + co * x - s * y, c[1] + s * x + co * y)).collect()
}

fn trajectory(d: &Data, root: &Area<'_>) -> Result<Drawn, Box<dyn std::error::Error>> {
    let (sc, rec) = (d.sc, d.rec);
    let start = [sc.robot.start[0], sc.robot.start[1]];
    let reference: Vec<(f64, f64)> =
        std::iter::once(start).chain(sc.goal.waypoints.iter().copied()).map(|p| (p[0], p[1])).collect();
    let truth: Vec<(f64, f64)> = rec.truth.iter().map(|t| (t.pose.x, t.pose.y)).collect();
    let ekf: Vec<(f64, f64)> =
        rec.states.iter().filter(|s| s.stale & stale::ESTIMATE == 0).map(|s| (s.pose.x, s.pose.y)).collect();
    // One NMPC prediction every ~2 s.
    let mut predictions: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut next = f64::NEG_INFINITY;
    for c in &rec.commands {
        let t = d.t(c.header.stamp_ns);
        let solved = matches!(SolverStatus::from_u32(c.status), Some(SolverStatus::Solved | SolverStatus::Acceptable));
        if solved && c.predicted().len() >= 2 && t >= next {
            predictions.push(c.predicted().iter().map(|p| (p.x, p.y)).collect());
            next = t + 2.0;
        }
    }

    // The view: everything drawn, within the arena's walls, with equal scales on x and y.
    let mut xs: Vec<f64> = Vec::new();
    let mut ys: Vec<f64> = Vec::new();
    let mut take = |x: f64, y: f64, r: f64| {
        xs.extend([x - r, x + r]);
        ys.extend([y - r, y + r]);
    };
    for &(x, y) in reference.iter().chain(&truth).chain(&ekf).chain(predictions.iter().flatten()) {
        take(x, y, 0.0);
    }
    for o in &sc.obstacles {
        let r = match o.shape {
            ShapeKind::Circle => o.radius_m,
            ShapeKind::Box => o.size[0].hypot(o.size[1]) / 2.0,
        };
        take(o.center[0], o.center[1], r + D_SAFE_M);
    }
    for p in &sc.people {
        for w in &p.path {
            take(w[0], w[1], p.radius_m + D_SAFE_M);
        }
    }
    let (a0, a1) = (sc.arena.min, sc.arena.max);
    let clamp = |r: Range<f64>, lo: f64, hi: f64| r.start.max(lo - 0.1)..r.end.min(hi + 0.1);
    let x = clamp(bounds(xs, 0.04).unwrap_or(a0[0]..a1[0]), a0[0], a1[0]);
    let y = clamp(bounds(ys, 0.04).unwrap_or(a0[1]..a1[1]), a0[1], a1[1]);

    let caption = if truth.is_empty() && ekf.is_empty() {
        "Trajectory (paper Fig. 9/10): no motion recorded".to_string()
    } else {
        format!("Trajectory, {} (paper Fig. 9/10)", sc.name)
    };
    let area = root.titled(&caption, font(22))?;
    let (margin, x_label, y_label) = (12u32, 45u32, 60u32);
    let (aw, ah) = area.dim_in_pixel();
    let (pw, ph) = ((aw - 2 * margin - y_label) as f64, (ah - 2 * margin - x_label) as f64);
    let scale = ((x.end - x.start) / pw).max((y.end - y.start) / ph);
    let (cx, cy) = ((x.start + x.end) / 2.0, (y.start + y.end) / 2.0);
    let x = cx - scale * pw / 2.0..cx + scale * pw / 2.0;
    let y = cy - scale * ph / 2.0..cy + scale * ph / 2.0;
    let mut chart = ChartBuilder::on(&area)
        .margin(margin)
        .x_label_area_size(x_label)
        .y_label_area_size(y_label)
        .build_cartesian_2d(x, y)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .label_style(font(15))
        .axis_desc_style(font(17))
        .light_line_style(RGBColor(238, 238, 238))
        .draw()?;

    // Walls.
    let walls = vec![(a0[0], a0[1]), (a1[0], a0[1]), (a1[0], a1[1]), (a0[0], a1[1]), (a0[0], a0[1])];
    chart.draw_series(std::iter::once(PathElement::new(walls, BLACK.stroke_width(2))))?;

    // Static obstacles, filled, with their d_safe outline.
    let dsafe = RGBColor(200, 60, 60).stroke_width(1);
    let mut first = true;
    for o in &sc.obstacles {
        let (body, margin) = match o.shape {
            ShapeKind::Circle => (circle(o.center, o.radius_m), circle(o.center, o.radius_m + D_SAFE_M)),
            ShapeKind::Box => {
                let yaw = o.yaw_deg.to_radians();
                (box_outline(o.center, o.size, yaw, 0.0), box_outline(o.center, o.size, yaw, D_SAFE_M))
            }
        };
        let s = chart.draw_series(std::iter::once(Polygon::new(body, OBSTACLE.filled())))?;
        if first {
            s.label("static obstacle")
                .legend(|(x, y)| Rectangle::new([(x, y - 6), (x + 22, y + 6)], OBSTACLE.filled()));
        }
        let s = chart.draw_series(DashedLineSeries::new(margin, 6, 4, dsafe))?;
        if first {
            s.label(format!("d_safe = {D_SAFE_M} m from the surface")).legend(key(dsafe));
        }
        first = false;
    }
    // People: their walk, and where it ends (the report's obstacle) with d_safe.
    for (i, p) in sc.people.iter().enumerate() {
        let walk: Vec<(f64, f64)> = p.path.iter().map(|w| (w[0], w[1])).collect();
        let style = PERSON.stroke_width(2);
        let s = chart.draw_series(DashedLineSeries::new(walk, 3, 5, style))?;
        if i == 0 {
            s.label("person's walk (ends at the disc)").legend(key(style));
        }
        let end = *p.path.last().unwrap_or(&start);
        chart.draw_series(std::iter::once(Polygon::new(circle(end, p.radius_m), PERSON.mix(0.5).filled())))?;
        chart.draw_series(DashedLineSeries::new(circle(end, p.radius_m + D_SAFE_M), 6, 4, dsafe))?;
    }

    // Reference and goal.
    let style = REFERENCE.stroke_width(2);
    chart.draw_series(DashedLineSeries::new(reference.clone(), 10, 6, style))?.label("reference").legend(key(style));
    if let Some(&(gx, gy)) = reference.last() {
        chart.draw_series(std::iter::once(PathElement::new(
            circle([gx, gy], sc.goal.tolerance_m),
            REFERENCE.stroke_width(1),
        )))?;
        chart.draw_series(std::iter::once(Cross::new((gx, gy), 6, REFERENCE.stroke_width(2))))?;
    }

    // NMPC predictions, thin.
    let style = PREDICTION.mix(0.8).stroke_width(1);
    for (i, p) in predictions.into_iter().enumerate() {
        let s = chart.draw_series(LineSeries::new(p, style))?;
        if i == 0 {
            s.label("NMPC prediction (every 2 s)").legend(key(style));
        }
    }
    if !ekf.is_empty() {
        line(&mut chart, ekf, EKF.stroke_width(2), "EKF estimate")?;
    }
    if let Some(&last) = truth.last() {
        line(&mut chart, truth, TRUTH.stroke_width(3), "true path")?;
        chart.draw_series(std::iter::once(Circle::new(last, 5, TRUTH.filled())))?;
    }
    chart.draw_series(std::iter::once(TriangleMarker::new((start[0], start[1]), 7, BLACK.filled())))?;
    legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    Ok(Drawn::Yes)
}

// ---------------------------------------------------------------------------------------
// Time series
// ---------------------------------------------------------------------------------------

fn min_range(d: &Data, root: &Area<'_>) -> Result<Drawn, Box<dyn std::error::Error>> {
    let rec = d.rec;
    let truth: Vec<(f64, f64)> = rec.truth.iter().map(|t| (d.t(t.header.stamp_ns), t.min_range_m)).collect();
    let lidar: Vec<(f64, f64)> = rec.lidar_min.iter().map(|l| (d.t(l.stamp_ns), l.range_m)).collect();
    let ekf: Vec<(f64, f64)> = rec
        .states
        .iter()
        .filter(|s| s.stale & stale::ESTIMATE == 0)
        .map(|s| (d.t(s.header.stamp_ns), s.min_range_m))
        .collect();
    if !truth.iter().chain(&lidar).chain(&ekf).any(|p| p.1.is_finite()) {
        return Ok(Drawn::Skipped("no finite range in the record"));
    }
    let y =
        bounds(truth.iter().chain(&lidar).chain(&ekf).map(|p| p.1).chain([0.0, D_SAFE_M]), 0.05).unwrap_or(0.0..1.0);
    // Walls far away would flatten what matters: the view ends at 4 m.
    let y = headroom(0.0..y.end.min(4.0), 0.35);
    let mut chart = time_chart(root, "Minimum range (paper Fig. 7)", d.t_end, y, "range (m)")?;
    let r = d.sc.robot.radius_m;
    let style = PERSON.stroke_width(1);
    chart
        .draw_series(DashedLineSeries::new([(0.0, D_SAFE_M), (d.t_end, D_SAFE_M)], 8, 5, style))?
        .label(format!("d_safe {D_SAFE_M} m"))
        .legend(key(style));
    let style = BLACK.stroke_width(1);
    chart
        .draw_series(DashedLineSeries::new([(0.0, r), (d.t_end, r)], 3, 4, style))?
        .label(format!("robot radius {r} m (contact)"))
        .legend(key(style));
    line(&mut chart, lidar, LIDAR.stroke_width(2), "LiDAR nearest return, sector-filtered (any surface)")?;
    line(&mut chart, ekf, EKF.stroke_width(2), "EKF fused range to nearest obstacle")?;
    line(&mut chart, truth, TRUTH.stroke_width(2), "ground truth (centre to obstacle surface)")?;
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    Ok(Drawn::Yes)
}

fn blind_spot_error(d: &Data, root: &Area<'_>) -> Result<Drawn, Box<dyn std::error::Error>> {
    let rec = d.rec;
    // Every 0.1 s an obstacle is in the sector within 2 m, what the estimate represented
    // there (misses drawn at 2 m, never left out), and the LiDAR's nearest return then.
    let steps = crate::run::blind_steps(d.sc, rec, |ns| d.t(ns));
    let lidar: Vec<(f64, f64)> = rec
        .lidar_min
        .iter()
        .filter(|l| l.range_m.is_finite())
        .filter_map(|l| {
            let t = rec.truth_at(l.stamp_ns)?;
            (d.sc.in_blind_sector(t.min_range_bearing_rad) && t.min_range_m.is_finite())
                .then(|| (d.t(l.stamp_ns), (l.range_m - t.min_range_m).abs()))
        })
        .collect();
    if steps.is_empty() && lidar.is_empty() {
        return Ok(Drawn::Skipped("no obstacle was ever in the blind sector"));
    }
    let panels = root.split_evenly((2, 1));
    let truth: Vec<(f64, f64)> = steps.iter().map(|b| (b.t_s, b.truth_m)).collect();
    let held: Vec<(f64, f64)> = steps.iter().map(|b| (b.t_s, b.represented_m)).collect();
    let covered = steps.iter().filter(|b| b.covered()).count();
    let y = headroom(0.0..crate::evaluate::BLIND_WITHIN_M, 0.25);
    let caption = "Blind sector: nearest obstacle represented vs truth (paper Fig. 4)";
    let mut chart = time_chart(&panels[0], caption, d.t_end, y, "range (m)")?;
    let label = format!(
        "EKF represented (tracks, radar arcs, structure): {covered} of {} steps within {} m",
        steps.len(),
        crate::evaluate::BLIND_HIT_M
    );
    chart
        .draw_series(held.iter().map(|&p| Circle::new(p, 3, EKF.filled())))?
        .label(label)
        .legend(move |(x, y)| Circle::new((x + 11, y), 4, EKF.filled()));
    chart
        .draw_series(truth.iter().map(|&p| Circle::new(p, 2, TRUTH.filled())))?
        .label("ground truth (centre to nearest surface in the sector)")
        .legend(move |(x, y)| Circle::new((x + 11, y), 3, TRUTH.filled()));
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    let ekf: Vec<(f64, f64)> = steps.iter().map(|b| (b.t_s, b.error_m())).collect();
    let Some(y) = bounds(ekf.iter().chain(&lidar).map(|p| p.1).chain([0.0]), 0.05) else {
        return Ok(Drawn::Yes);
    };
    let caption = "Blind-spot range error |estimate − truth|, misses included";
    let mut chart = time_chart(&panels[1], caption, d.t_end, headroom(0.0..y.end, 0.2), "range error (m)")?;
    let mean = |v: &[(f64, f64)]| v.iter().map(|p| p.1).sum::<f64>() / v.len().max(1) as f64;
    for (pts, colour, what) in
        [(&lidar, LIDAR, "LiDAR nearest return (any surface)"), (&ekf, EKF, "EKF represented, every step")]
    {
        if pts.is_empty() {
            continue;
        }
        let label = format!("{what}: mean {:.3} m, n = {}", mean(pts), pts.len());
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 3, colour.filled())))?
            .label(label)
            .legend(move |(x, y)| Circle::new((x + 11, y), 4, colour.filled()));
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    Ok(Drawn::Yes)
}

fn velocity(d: &Data, root: &Area<'_>) -> Result<Drawn, Box<dyn std::error::Error>> {
    let rec = d.rec;
    if rec.applied.is_empty() && rec.commands.is_empty() {
        return Ok(Drawn::Skipped("no command and no applied motion recorded"));
    }
    let panels = root.split_evenly((2, 1));
    type Get = fn(f64, f64) -> f64;
    let rows: [(&str, &str, Get); 2] = [
        ("Speed v (paper Fig. 10 right)", "v (m/s)", |v, _| v),
        ("Yaw rate ω (paper Fig. 10 right)", "ω (rad/s)", |_, w| w),
    ];
    for (panel, (caption, unit, get)) in panels.iter().zip(rows) {
        let applied: Vec<(f64, f64)> =
            rec.applied.iter().map(|a| (d.t(a.header.stamp_ns), get(a.v_mps, a.omega_radps))).collect();
        let commanded: Vec<(f64, f64)> =
            rec.commands.iter().map(|c| (d.t(c.header.stamp_ns), get(c.v_mps, c.omega_radps))).collect();
        let y = bounds(applied.iter().chain(&commanded).map(|p| p.1).chain([0.0]), 0.08).unwrap_or(-1.0..1.0);
        let mut chart = time_chart(panel, caption, d.t_end, headroom(y, 0.3), unit)?;
        line(&mut chart, applied, TRUTH.stroke_width(2), "applied (base, after the watchdog's gate)")?;
        line(&mut chart, commanded, EKF.stroke_width(1), "commanded (NMPC), on top")?;
        legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    }
    Ok(Drawn::Yes)
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn latency_hist(d: &Data, root: &Area<'_>) -> Result<Drawn, Box<dyn std::error::Error>> {
    // As the report computes it: command stamp − source (oldest sensor sample) stamp.
    let mut ms: Vec<f64> = d
        .rec
        .commands
        .iter()
        .map(|c| c.header.stamp_ns.saturating_sub(c.header.source_stamp_ns) as f64 / 1e6)
        .collect();
    if ms.is_empty() {
        return Ok(Drawn::Skipped("no command recorded"));
    }
    ms.sort_by(f64::total_cmp);
    let (p50, p99) = (percentile(&ms, 0.5), percentile(&ms, 0.99));
    // Bins up to the 99.5th percentile, the rest counted in the last bin.
    let hi = percentile(&ms, 0.995).max(ms[0] + 1e-3) * 1.05;
    let bins = 40;
    let width = hi / bins as f64;
    let mut counts = vec![0u32; bins];
    for &v in &ms {
        counts[((v / width) as usize).min(bins - 1)] += 1;
    }
    let top = *counts.iter().max().unwrap_or(&1) as f64 * 1.3;
    let mut chart = ChartBuilder::on(root)
        .caption(format!("Sensor → command latency, n = {}", ms.len()), font(22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..hi, 0.0..top)?;
    chart
        .configure_mesh()
        .x_desc("command stamp − oldest sensor sample (ms)")
        .y_desc("commands")
        .x_label_formatter(&tick)
        .y_label_formatter(&|v| format!("{v:.0}"))
        .label_style(font(15))
        .axis_desc_style(font(17))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    chart
        .draw_series(counts.iter().enumerate().map(|(i, &n)| {
            Rectangle::new([(i as f64 * width, 0.0), ((i + 1) as f64 * width, n as f64)], TRUTH.mix(0.7).filled())
        }))?
        .label("commands per bin")
        .legend(|(x, y)| Rectangle::new([(x, y - 6), (x + 22, y + 6)], TRUTH.mix(0.7).filled()));
    for (v, what, colour) in [(p50, "p50", EKF), (p99, "p99", PERSON)] {
        let style = colour.stroke_width(2);
        chart
            .draw_series(DashedLineSeries::new([(v, 0.0), (v, top)], 8, 5, style))?
            .label(format!("{what} {v:.1} ms"))
            .legend(key(style));
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    Ok(Drawn::Yes)
}

fn solve_times(d: &Data, root: &Area<'_>) -> Result<Drawn, Box<dyn std::error::Error>> {
    let pts: Vec<(f64, f64, bool)> = d
        .rec
        .commands
        .iter()
        .filter(|c| c.solve_time_us > 0)
        .map(|c| {
            let ok = matches!(SolverStatus::from_u32(c.status), Some(SolverStatus::Solved | SolverStatus::Acceptable));
            (d.t(c.header.stamp_ns), c.solve_time_us as f64 / 1e3, ok)
        })
        .collect();
    if pts.is_empty() {
        return Ok(Drawn::Skipped("no NMPC solve recorded"));
    }
    let mut sorted: Vec<f64> = pts.iter().map(|p| p.1).collect();
    sorted.sort_by(f64::total_cmp);
    let (p50, p99, max) = (percentile(&sorted, 0.5), percentile(&sorted, 0.99), sorted[sorted.len() - 1]);
    let deadline = 100.0;
    let top = if max > 0.6 * deadline { deadline * 1.1 } else { max * 1.15 };
    let caption = if top > deadline {
        "NMPC solve time (watchdog deadline 100 ms)".to_string()
    } else {
        format!("NMPC solve time (watchdog deadline 100 ms, off the scale; max {max:.1} ms)")
    };
    let mut chart = time_chart(root, &caption, d.t_end, headroom(0.0..top, 0.25), "solve time (ms)")?;
    for (ok, colour, what) in [(true, TRUTH, "solved / acceptable"), (false, PERSON, "failed, halted or stop")] {
        let sel: Vec<(f64, f64)> = pts.iter().filter(|p| p.2 == ok).map(|p| (p.0, p.1)).collect();
        if sel.is_empty() {
            continue;
        }
        chart
            .draw_series(sel.iter().map(|&p| Circle::new(p, 2, colour.filled())))?
            .label(format!("{what} (n = {})", sel.len()))
            .legend(move |(x, y)| Circle::new((x + 11, y), 3, colour.filled()));
    }
    for (v, what, colour) in [(p50, "p50", EKF), (p99, "p99", LIDAR)] {
        let style = colour.stroke_width(1);
        chart
            .draw_series(DashedLineSeries::new([(0.0, v), (d.t_end, v)], 8, 5, style))?
            .label(format!("{what} {v:.1} ms"))
            .legend(key(style));
    }
    if top > deadline {
        let style = BLACK.stroke_width(2);
        chart
            .draw_series(LineSeries::new([(0.0, deadline), (d.t_end, deadline)], style))?
            .label("deadline")
            .legend(key(style));
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    Ok(Drawn::Yes)
}

// ---------------------------------------------------------------------------------------
// Monte-Carlo consistency (`safenav consistency`)
// ---------------------------------------------------------------------------------------

/// The run-averaged NEES over time, pose above and whole state below, each with its 95 %
/// band and its expected value (the dof).
pub fn monte_carlo_nees(mc: &crate::consistency::MonteCarlo, step_s: f64, path: &Path) -> Result<(), PlotError> {
    register_font()?;
    let (w, h) = (1100u32, 800u32);
    let file = "nees_mc.png";
    let mut buf = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let draw = || -> DrawResult {
            root.fill(&WHITE)?;
            let panels = root.split_evenly((2, 1));
            let t: Vec<f64> = mc.steps.iter().map(|&k| f64::from(k) * step_s).collect();
            let t_end = t.last().copied().unwrap_or(1.0).max(1.0);
            for (area, (name, v)) in
                panels.iter().zip([("pose (x, y, yaw)", &mc.pose), ("state (x, y, yaw, v, ω)", &mc.state)])
            {
                let y = bounds(v.series.iter().copied().chain([0.0, v.band[1] * 1.2]), 0.05).unwrap_or(0.0..10.0);
                let caption = format!("NEES of the {name}, mean of {} runs: {}", mc.runs, v.word());
                let mut chart = time_chart(area, &caption, t_end, headroom(0.0..y.end, 0.25), "NEES")?;
                let style = REFERENCE.stroke_width(1);
                for (i, b) in v.band.iter().enumerate() {
                    let s = chart.draw_series(DashedLineSeries::new([(0.0, *b), (t_end, *b)], 8, 5, style))?;
                    if i == 0 {
                        s.label(format!("95 % band {:.2} – {:.2}", v.band[0], v.band[1])).legend(key(style));
                    }
                }
                let style = BLACK.stroke_width(1);
                chart
                    .draw_series(DashedLineSeries::new([(0.0, v.dof as f64), (t_end, v.dof as f64)], 3, 4, style))?
                    .label(format!("expected: {} dof", v.dof))
                    .legend(key(style));
                let label = format!("run-averaged NEES (mean {:.2}, {:.0} % inside)", v.mean, 100.0 * v.inside);
                line(&mut chart, t.iter().copied().zip(v.series.iter().copied()), EKF.stroke_width(2), &label)?;
                legend(&mut chart, SeriesLabelPosition::UpperRight)?;
            }
            root.present()?;
            Ok(())
        };
        draw().map_err(|e| PlotError::Draw { file, what: e.to_string() })?;
    }
    write_png(path, &buf, (w, h))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::LidarMin;
    use ipc_types::{
        AppliedMotion, ControlCommand, GroundTruth, Header, ObstacleTrack, Pose2D, StateEstimate, TruthObstacle,
    };
    use safenav_sim::scenario::ObstacleSection;

    fn scenario() -> Scenario {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios/experiment.toml");
        let mut sc: Scenario = safenav_runtime::config::load(Some(&path)).unwrap();
        sc.obstacles.push(ObstacleSection {
            shape: ShapeKind::Box,
            center: [3.5, -1.0],
            radius_m: 0.0,
            size: [0.6, 0.3],
            yaw_deg: 30.0,
        });
        sc
    }

    /// `secs` of a run along the experiment's line with a detour, at the stack's rates.
    fn record(secs: f64) -> Record {
        let ns = |t: f64| 5_000_000_000 + (t * 1e9) as u64;
        let pose = |t: f64| {
            let x = 4.0 * t / secs;
            Pose2D { x, y: 0.4 * (x * std::f64::consts::PI / 2.0).sin().powi(2), yaw: 0.1 }
        };
        let header = |t: f64, src: f64| Header { stamp_ns: ns(t), source_stamp_ns: ns(src), ..Header::default() };
        let mut rec = Record::default();
        let post = TruthObstacle {
            id: 1,
            shape: ipc_types::ShapeKind::Circle.code(),
            position: [2.0, 0.9],
            size: [0.2, 0.0],
            active: 1,
            ..TruthObstacle::default()
        };
        let steps = (secs * 50.0) as usize;
        for k in 0..steps {
            let t = k as f64 / 50.0;
            let range = 0.3 + (t * 0.7).sin().abs();
            rec.truth.push(GroundTruth {
                header: header(t, t),
                sim_time_s: t,
                pose: pose(t),
                speed_mps: 4.0 / secs,
                min_range_m: range,
                min_range_bearing_rad: if (t as u64) % 4 < 2 { 0.6 } else { 3.0 },
                obstacle_count: 1,
                ..GroundTruth::default()
            });
            rec.truth.last_mut().expect("just pushed").obstacles[0] = post;
            // Bang-bang steps, as the stack drives now (they made plotters' wide lines spike).
            let step = |period: f64| if ((t / period) as u64).is_multiple_of(2) { 1.0 } else { -1.0 };
            rec.applied.push(AppliedMotion {
                header: header(t, t),
                v_mps: if t > 1.0 { 0.15 * step(0.3) } else { 0.0 },
                omega_radps: 0.8 * step(0.42),
                ..AppliedMotion::default()
            });
            // A decision and a re-send with one stamp, a little apart (seen live).
            if k % 15 == 7 {
                let last = *rec.applied.last().expect("just pushed");
                rec.applied.push(AppliedMotion {
                    v_mps: last.v_mps * 0.8,
                    omega_radps: -last.omega_radps * 0.97,
                    ..last
                });
            }
            if k % 5 == 0 {
                let mut p = pose(t);
                p.x += 0.02;
                let mut est = StateEstimate {
                    header: header(t + 0.003, t),
                    pose: p,
                    min_range_m: if k % 50 == 0 { f64::INFINITY } else { range + 0.05 },
                    ..StateEstimate::default()
                };
                // The post, held with a little error, lost now and then.
                if k % 45 != 0 {
                    est.track_count = 1;
                    est.tracks[0] = ObstacleTrack { position: [2.05, 0.9], radius_m: 0.2, ..ObstacleTrack::default() };
                }
                rec.states.push(est);
            }
            if k % 5 == 2 {
                let mut c = ControlCommand {
                    header: header(t + 0.004, t - 0.01 - 0.002 * (k % 7) as f64),
                    v_mps: 0.15,
                    omega_radps: 0.3 * (t * 0.5).sin(),
                    solve_time_us: 3000 + (k % 13) as u32 * 250,
                    status: if k % 97 == 2 { SolverStatus::Failed.code() } else { SolverStatus::Solved.code() },
                    predicted_len: 21,
                    ..ControlCommand::default()
                };
                for i in 0..21 {
                    c.predicted[i] = pose((t + i as f64 * 0.1).min(secs));
                }
                rec.commands.push(c);
            }
            if k % 7 == 0 {
                rec.lidar_min.push(LidarMin { stamp_ns: ns(t), range_m: range + 0.3 });
            }
        }
        rec
    }

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("safenav-plots-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// (width, height, RGB pixels) of a PNG file.
    fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
        let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
        let mut reader = dec.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    fn has(rgb: &[u8], c: RGBColor) -> bool {
        rgb.chunks_exact(3).any(|p| p == [c.0, c.1, c.2])
    }

    #[test]
    fn a_run_gets_every_figure_as_a_real_png() {
        let dir = temp("full");
        let t = std::time::Instant::now();
        let files = render(&scenario(), &record(30.0), &dir).unwrap();
        eprintln!("render of a 30 s record: {:?}", t.elapsed());
        let names: Vec<_> = files.iter().map(|p| p.file_name().unwrap().to_str().unwrap()).collect();
        let all: Vec<_> = FIGURES.iter().map(|f| f.0).collect();
        assert_eq!(names, all);
        let sizes = [(1200, 800), (1100, 550), (1100, 550), (1100, 750), (900, 550), (1100, 550)];
        for (path, size) in files.iter().zip(sizes) {
            let (w, h, rgb) = decode(path);
            assert_eq!((w, h), size, "{}", path.display());
            let first = &rgb[..3];
            assert!(rgb.chunks_exact(3).any(|p| p != first), "{} is blank", path.display());
        }
        // The data is on the canvas, not only axes: each figure's own series colours.
        let rgb = |name: &str| decode(&dir.join(name)).2;
        let traj = rgb("trajectory.png");
        for c in [TRUTH, EKF, OBSTACLE, REFERENCE] {
            assert!(has(&traj, c), "trajectory.png lacks {c:?}");
        }
        let ranges = rgb("min_range.png");
        assert!(has(&ranges, TRUTH) && has(&ranges, LIDAR) && has(&ranges, EKF));
        let blind = rgb("blind_spot_error.png");
        assert!(has(&blind, LIDAR) && has(&blind, EKF) && has(&blind, TRUTH));
        let vel = rgb("velocity.png");
        assert!(has(&vel, TRUTH));
        // Nothing of the applied series below either panel's plotting area (the x-axis
        // labels), where wide-line spikes went.
        let (w, panel) = (1100usize, 375usize);
        for p in 0..2 {
            for row in (p + 1) * panel - 50..(p + 1) * panel - 5 {
                let line = &vel[row * w * 3..(row + 1) * w * 3];
                assert!(!has(line, TRUTH), "velocity.png: applied series at row {row}, below panel {p}");
            }
        }
        assert!(has(&rgb("solve_times.png"), PERSON), "the failed solves are drawn apart");
        // SAFENAV_KEEP_PLOTS=1 keeps them to look at.
        if std::env::var_os("SAFENAV_KEEP_PLOTS").is_none() {
            let _ = std::fs::remove_dir_all(&dir);
        } else {
            eprintln!("figures in {}", dir.display());
        }
    }

    #[test]
    fn an_empty_or_cut_record_draws_what_it_can() {
        let dir = temp("empty");
        let files = render(&scenario(), &Record::default(), &dir).unwrap();
        assert_eq!(files, [dir.join("trajectory.png")], "only the scenario can be drawn");

        let mut one = Record::default();
        one.truth.push(GroundTruth { min_range_m: f64::INFINITY, ..GroundTruth::default() });
        one.commands.push(ControlCommand { predicted_len: 1, ..ControlCommand::default() });
        one.lidar_min.push(LidarMin { stamp_ns: 0, range_m: f64::INFINITY });
        let files = render(&scenario(), &one, &dir).unwrap();
        assert!(files.contains(&dir.join("velocity.png")) && files.contains(&dir.join("latency_hist.png")));
        assert!(!files.contains(&dir.join("min_range.png")), "no finite range: skipped");
        assert!(!files.contains(&dir.join("solve_times.png")), "no solve time: skipped");
        for f in &files {
            decode(f);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
