//! The bench's figures, drawn with `plotters` on its bitmap backend with an embedded TrueType font
//! (Ubuntu Light, from `epaint_default_fonts`; no system font is needed):
//!
//! - [`render`]: stacked time-series panels (the trace and compare figures), each panel's legend
//!   in a column to the right of its plot, never over the curves;
//! - [`plot_percentiles`]: the latency percentile plot of a realtime run, percentiles as "nines"
//!   with p50 .. p99.99 tick labels, microseconds on a log axis, the period and every budget limit
//!   drawn, one fixed colour per hop;
//! - [`trace_figure`]: a run's acceleration, machine torques and pedal, with the tip windows
//!   and their metrics marked.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use hil_runtime::latency::Hop;
use hil_runtime::trace::Table;

use crate::metrics::TipMetrics;

/// RGB colour.
pub type Rgb = [u8; 3];

/// A distinguishable palette (matplotlib's tab10).
pub const PALETTE: [Rgb; 7] = [
    [31, 119, 180],
    [214, 39, 40],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [90, 90, 90],
    [170, 200, 230],
];

/// One line.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// x values (increasing).
    pub x: Vec<f64>,
    /// y values.
    pub y: Vec<f64>,
    /// Colour.
    pub color: Rgb,
    /// Dashed line.
    pub dashed: bool,
}

/// A shaded x interval of a panel with a note (a tip window and its metrics).
#[derive(Debug, Clone)]
pub struct Mark {
    /// Start, x units.
    pub x0: f64,
    /// End, x units.
    pub x1: f64,
    /// Written at the top of the interval.
    pub note: String,
}

/// One panel (shared x axis label below the last one).
#[derive(Debug, Clone, Default)]
pub struct Panel {
    /// Title above the panel.
    pub title: String,
    /// Lines.
    pub series: Vec<Series>,
    /// Shaded intervals.
    pub marks: Vec<Mark>,
}

const FONT: &str = "sans-serif";

fn font_ready() -> std::io::Result<()> {
    static ONCE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *ONCE.get_or_init(|| {
        register_font(FONT, FontStyle::Normal, epaint_default_fonts::UBUNTU_LIGHT).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(std::io::Error::other("the embedded font did not load"))
    }
}

fn err<E: std::fmt::Display>(e: E) -> std::io::Error {
    std::io::Error::other(e.to_string())
}

fn rgb(c: Rgb) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// A dashed copy of a polyline: every other `dash`-long piece (in data units of x).
fn dashes(pts: &[(f64, f64)], dash: f64) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut cur = Vec::new();
    let mut on = true;
    let mut start = pts.first().map_or(0.0, |p| p.0);
    for &p in pts {
        if p.0 - start > dash {
            if on && !cur.is_empty() {
                cur.push(p);
                out.push(std::mem::take(&mut cur));
            }
            on = !on;
            start = p.0;
            cur.clear();
        }
        if on {
            cur.push(p);
        }
    }
    if on && cur.len() > 1 {
        out.push(cur);
    }
    out
}

/// A polyline of more points than `columns` pixel columns, reduced to each column's minimum and
/// maximum in the order they occur: every peak stays on the figure (a 9001-point trace in 950
/// pixels would otherwise be drawn point by point, its noise an unreadable mass). `None`: sparse
/// enough to draw as it is.
fn envelope(pts: &[(f64, f64)], x_lo: f64, x_hi: f64, columns: usize) -> Option<Vec<(f64, f64)>> {
    if pts.len() <= 2 * columns || columns == 0 || x_hi <= x_lo {
        return None;
    }
    let col = |x: f64| (((x - x_lo) * columns as f64 / (x_hi - x_lo)) as usize).min(columns - 1);
    let mut out = Vec::with_capacity(2 * columns + 2);
    let mut i = 0;
    while i < pts.len() {
        let c = col(pts[i].0);
        let (mut lo, mut hi) = (pts[i], pts[i]);
        let mut j = i + 1;
        while j < pts.len() && col(pts[j].0) == c {
            if pts[j].1 < lo.1 {
                lo = pts[j];
            }
            if pts[j].1 > hi.1 {
                hi = pts[j];
            }
            j += 1;
        }
        let (a, b) = if lo.0 <= hi.0 { (lo, hi) } else { (hi, lo) };
        out.push(a);
        if b != a {
            out.push(b);
        }
        i = j;
    }
    Some(out)
}

/// The legend column of one panel.
fn legend(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    entries: &[(String, Rgb, bool)],
) -> std::io::Result<()> {
    let style = (FONT, 14).into_font().color(&BLACK);
    for (i, (label, color, dashed)) in entries.iter().enumerate() {
        let y = 30 + 20 * i as i32;
        let c = rgb(*color).stroke_width(2);
        if *dashed {
            for x0 in [6, 18] {
                area.draw(&PathElement::new(vec![(x0, y), (x0 + 8, y)], c))
                    .map_err(err)?;
            }
        } else {
            area.draw(&PathElement::new(vec![(6, y), (32, y)], c))
                .map_err(err)?;
        }
        area.draw(&Text::new(label.clone(), (40, y - 8), style.clone()))
            .map_err(err)?;
    }
    Ok(())
}

/// The largest font size up to `max` at which `title` fits the width of `area` (a grid case's
/// title names its factors and design and can run past the figure's edge); 10 at least.
fn title_size<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    max: u32,
) -> u32 {
    let width = area.dim_in_pixel().0;
    (10..=max)
        .rev()
        .find(|&size| {
            area.estimate_text_size(title, &TextStyle::from((FONT, size).into_font()))
                .is_ok_and(|(w, _)| w + 60 <= width)
        })
        .unwrap_or(10)
}

/// Renders stacked panels to a PNG file; `width` in pixels.
pub fn render(
    path: &Path,
    title: &str,
    x_label: &str,
    panels: &[Panel],
    width: usize,
) -> std::io::Result<()> {
    font_ready()?;
    let panel_h = 280u32;
    let height = 40 + panels.len().max(1) as u32 * panel_h + 30;
    let root = BitMapBackend::new(path, (width as u32, height)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let size = title_size(&root, title, 20);
    let root = root.titled(title, (FONT, size).into_font()).map_err(err)?;
    let (body, foot) = root.split_vertically(root.dim_in_pixel().1 - 24);
    foot.draw(&Text::new(
        x_label.to_string(),
        ((width as i32) / 2 - 4 * x_label.len() as i32, 2),
        (FONT, 15).into_font(),
    ))
    .map_err(err)?;
    let rows = body.split_evenly((panels.len().max(1), 1));
    let legend_w = 250;
    for (panel, area) in panels.iter().zip(rows) {
        let (plot, side) = area.split_horizontally(width as u32 - legend_w);
        let finite = |v: &&f64| v.is_finite();
        let xs = panel.series.iter().flat_map(|s| s.x.iter()).filter(finite);
        let (x_lo, x_hi) = xs.fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        let ys = panel.series.iter().flat_map(|s| s.y.iter()).filter(finite);
        let (y_lo, y_hi) = ys.fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        if x_hi <= x_lo || y_lo > y_hi {
            continue;
        }
        let pad = 0.06 * (y_hi - y_lo).max(1e-6);
        let mut chart = ChartBuilder::on(&plot)
            .caption(&panel.title, (FONT, 15))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(64)
            .build_cartesian_2d(x_lo..x_hi, (y_lo - pad)..(y_hi + pad))
            .map_err(err)?;
        chart
            .configure_mesh()
            .light_line_style(RGBColor(238, 238, 238))
            .bold_line_style(RGBColor(215, 215, 215))
            .label_style((FONT, 13))
            .draw()
            .map_err(err)?;
        let (y0, y1) = (y_lo - pad, y_hi + pad);
        for m in &panel.marks {
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(m.x0.max(x_lo), y0), (m.x1.min(x_hi), y1)],
                    RGBColor(255, 236, 200).filled(),
                )))
                .map_err(err)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    m.note.clone(),
                    (m.x0.max(x_lo), y1 - 0.02 * (y1 - y0)),
                    (FONT, 13).into_font(),
                )))
                .map_err(err)?;
        }
        let dash = (x_hi - x_lo) / 120.0;
        for s in &panel.series {
            let pts: Vec<(f64, f64)> =
                s.x.iter()
                    .zip(&s.y)
                    .filter(|(x, y)| x.is_finite() && y.is_finite())
                    .map(|(x, y)| (*x, *y))
                    .collect();
            // A dense series as its envelope, one pixel wide: plotters draws a 2-pixel line
            // through steep, narrow peaks past its chart (plotters-rs/plotters#549).
            let columns = plot.dim_in_pixel().0.saturating_sub(80) as usize;
            let (pts, width) = match envelope(&pts, x_lo, x_hi, columns) {
                Some(e) => (e, 1),
                None => (pts, 2),
            };
            let style = rgb(s.color).stroke_width(width);
            if s.dashed {
                for piece in dashes(&pts, dash) {
                    chart
                        .draw_series(LineSeries::new(piece, style))
                        .map_err(err)?;
                }
            } else {
                chart
                    .draw_series(LineSeries::new(pts, style))
                    .map_err(err)?;
            }
        }
        let entries: Vec<(String, Rgb, bool)> = panel
            .series
            .iter()
            .map(|s| (s.label.clone(), s.color, s.dashed))
            .collect();
        legend(&side, &entries)?;
    }
    root.present().map_err(err)
}

/// The fixed colour of each hop (the same in every run's plot).
pub fn hop_color(h: Hop) -> Rgb {
    match h {
        Hop::WakeUp => [31, 119, 180],
        Hop::PeriodJitter => [127, 127, 127],
        Hop::PlantToController => [44, 160, 44],
        Hop::ControllerCompute => [188, 189, 34],
        Hop::ControllerToPlant => [23, 190, 207],
        Hop::RoundTrip => [214, 39, 40],
        Hop::PlantCompute => [148, 103, 189],
        Hop::CanRoundTrip => [255, 127, 14],
    }
}

/// A horizontal line of the percentile plot: a budget limit or the period, µs.
#[derive(Debug, Clone)]
pub struct Limit {
    /// What it is (`round_trip_p99_ns <= 20 us`, `period 1 ms`).
    pub label: String,
    /// The hop it limits (its colour), or None for the period.
    pub hop: Option<Hop>,
    /// Value, µs.
    pub us: f64,
}

/// Renders the percentile plot of several hops' `.hgrm` curves `(percentile 0..1, value µs)`:
/// x is the percentile as "nines", log10(1/(1-p)), labelled p50 .. p99.99; y is the latency in
/// µs on a log axis; `limits` are drawn as dashed lines in their hop's colour.
pub fn plot_percentiles(
    path: &Path,
    title: &str,
    curves: &[(Hop, Vec<(f64, f64)>)],
    limits: &[Limit],
) -> std::io::Result<()> {
    font_ready()?;
    let (w, h) = (1100u32, 620u32);
    let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let size = title_size(&root, title, 19);
    let root = root.titled(title, (FONT, size).into_font()).map_err(err)?;
    let (plot, side) = root.split_horizontally(w - 300);
    let nines = |q: f64| (1.0 / (1.0 - q)).log10();
    let pts: Vec<(Hop, Vec<(f64, f64)>)> = curves
        .iter()
        .map(|(hop, c)| {
            let p = c
                .iter()
                .filter(|(q, v)| *q < 1.0 && *v > 0.0)
                .map(|(q, v)| (nines(*q), *v))
                .collect();
            (*hop, p)
        })
        .collect();
    let all_y = pts.iter().flat_map(|(_, p)| p.iter().map(|x| x.1));
    let all_y = all_y.chain(limits.iter().map(|l| l.us));
    let (y_lo, y_hi) = all_y.fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    let (y_lo, y_hi) = if y_lo <= y_hi {
        (
            // Below 0.1 µs is clock resolution, not latency.
            10f64.powf(y_lo.max(0.1).log10().floor()),
            10f64.powf(y_hi.log10().ceil()),
        )
    } else {
        (0.1, 1e4)
    };
    let x_hi = pts
        .iter()
        .flat_map(|(_, p)| p.iter().map(|x| x.0))
        .fold(4.0f64, f64::max)
        .min(6.0)
        .ceil()
        + 0.3;
    let mut chart = ChartBuilder::on(&plot)
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(72)
        .build_cartesian_2d(0.0..x_hi, (y_lo..y_hi).log_scale())
        .map_err(err)?;
    let tick = |x: &f64| {
        let named = [
            (std::f64::consts::LOG10_2, "p50"),
            (1.0, "p90"),
            (2.0, "p99"),
            (3.0, "p99.9"),
            (4.0, "p99.99"),
            (5.0, "p99.999"),
        ];
        named
            .iter()
            .find(|(v, _)| (x - v).abs() < 0.02)
            .map_or(String::new(), |(_, s)| s.to_string())
    };
    chart
        .configure_mesh()
        .x_desc("percentile")
        .y_desc("latency (µs, log)")
        .x_labels(60)
        .x_label_formatter(&tick)
        .y_label_formatter(&|v| {
            if *v >= 1.0 {
                format!("{v:.0}")
            } else {
                format!("{v}")
            }
        })
        .light_line_style(RGBColor(240, 240, 240))
        .bold_line_style(RGBColor(215, 215, 215))
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .draw()
        .map_err(err)?;
    // Vertical guides at the named percentiles.
    for x in [std::f64::consts::LOG10_2, 1.0, 2.0, 3.0, 4.0, 5.0]
        .into_iter()
        .filter(|x| *x <= x_hi)
    {
        chart
            .draw_series(LineSeries::new(
                vec![(x, y_lo), (x, y_hi)],
                RGBColor(200, 200, 200),
            ))
            .map_err(err)?;
    }
    let mut entries = Vec::new();
    for (hop, p) in &pts {
        let c = hop_color(*hop);
        chart
            .draw_series(LineSeries::new(p.clone(), rgb(c).stroke_width(2)))
            .map_err(err)?;
        entries.push((hop.as_str().to_string(), c, false));
    }
    for l in limits {
        let c = l.hop.map_or([0, 0, 0], hop_color);
        let line: Vec<(f64, f64)> = (0..=240).map(|i| (x_hi * i as f64 / 240.0, l.us)).collect();
        for piece in dashes(&line, x_hi / 80.0) {
            chart
                .draw_series(LineSeries::new(piece, rgb(c).stroke_width(1)))
                .map_err(err)?;
        }
        entries.push((l.label.clone(), c, true));
    }
    legend(&side, &entries)?;
    root.present().map_err(err)
}

/// The intervals where `flags` is not zero, as marks noted `note` (none without the column).
fn intervals(t: &[f64], flags: Option<&[f64]>, note: &str) -> Vec<Mark> {
    let Some(f) = flags else {
        return Vec::new();
    };
    let mut out = Vec::new();
    let mut start: Option<usize> = None;
    for i in 0..=f.len() {
        let on = i < f.len() && f[i] != 0.0;
        match (on, start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                out.push(Mark {
                    x0: t[s],
                    x1: t[(i).min(t.len() - 1)],
                    note: note.to_string(),
                });
                start = None;
            }
            _ => {}
        }
    }
    out
}

/// A run's trace figure: vehicle acceleration (and the measured, the controller's desired and
/// reference acceleration where the trace has them), machine torques, pedal; the tip-in and tip-out
/// windows shaded, their kick and jerk written in.
pub fn trace_figure(
    path: &Path,
    title: &str,
    trace: &Table,
    tips: &[(&str, (f64, f64), Option<&TipMetrics>)],
) -> std::io::Result<()> {
    font_ready()?;
    let t = trace.column("t_s").map_err(err)?;
    let col = |name: &str| trace.column(name).ok();
    let series = |name: &str, color: Rgb, dashed: bool| {
        col(name).map(|y| Series {
            label: name.to_string(),
            x: t.to_vec(),
            y: y.to_vec(),
            color,
            dashed,
        })
    };
    // The measured acceleration (what the controller got) under the truth, where the run had
    // sensors or sensor faults.
    let accel: Vec<Series> = [
        series("accel_meas_mps2", PALETTE[6], false),
        series("accel_desired_mps2", PALETTE[5], true),
        series("accel_ref_mps2", PALETTE[3], true),
        series("accel_mps2", PALETTE[0], false),
    ]
    .into_iter()
    .flatten()
    .collect();
    let torques: Vec<Series> = ["ice", "fem", "rem"]
        .iter()
        .enumerate()
        .filter_map(|(i, m)| series(&format!("torque_{m}_nm"), PALETTE[i + 1], false))
        .filter(|s| s.y.iter().any(|v| *v != 0.0))
        .collect();
    let pedal: Vec<Series> = series("pedal_pct", PALETTE[4], false).into_iter().collect();
    let marks: Vec<Mark> = tips
        .iter()
        .map(|(name, (t0, t1), m)| {
            use crate::metrics::{Metric, NullReason};
            let cell =
                |m: &TipMetrics, metric: Metric, v: Option<f64>| match (v, m.why_null(metric)) {
                    (Some(x), _) => format!("{x:.3}"),
                    (None, Some(NullReason::BelowProminence { prominence_mps2 })) => {
                        format!("<{prominence_mps2}")
                    }
                    (None, _) => "-".into(),
                };
            Mark {
                x0: *t0,
                x1: *t1,
                note: match m {
                    Some(m)
                        if matches!(
                            m.why_null(Metric::KickMps2),
                            Some(NullReason::InvalidWindow { .. })
                        ) =>
                    {
                        format!("{name}: INVALID (the plant's fallback or a fault in the window)")
                    }
                    Some(m) => format!(
                        "{name}: kick {} jerk {} m/s2",
                        cell(m, Metric::KickMps2, m.kick_mps2),
                        cell(m, Metric::JerkMps2, m.jerk_mps2)
                    ),
                    None => format!("{name}: no metrics"),
                },
            }
        })
        .collect();
    // Where the plant did not apply the controller's command, and where faults were injected.
    let flagged: Option<Vec<f64>> = match (col("command_state"), col("faults")) {
        (None, None) => None,
        (a, b) => Some(
            (0..t.len())
                .map(|i| {
                    let on = |c: Option<&[f64]>| c.is_some_and(|c| c[i] != 0.0);
                    f64::from(u8::from(on(a) || on(b)))
                })
                .collect(),
        ),
    };
    let fallback = intervals(t, flagged.as_deref(), "fault / held / safe state / ramping");
    let panels = [
        Panel {
            title: "vehicle acceleration (m/s2)".into(),
            series: accel,
            marks,
        },
        Panel {
            title: "machine torques, applied (Nm)".into(),
            series: torques,
            marks: fallback,
        },
        Panel {
            title: "accelerator pedal (%)".into(),
            series: pedal,
            marks: Vec::new(),
        },
    ];
    render(path, title, "time (s)", &panels, 1200)
}

/// One transition's figure (`transition-N.png`): acceleration, machine torques, clutch torques,
/// slip speeds, and gear, mode and the control unit's phase, over the transition and its
/// settling, for each trace given (e.g. uncontrolled and controlled: solid, then dashed).
pub fn transition_figure(
    path: &Path,
    title: &str,
    traces: &[(&str, &Table)],
    window: (f64, f64),
) -> std::io::Result<()> {
    font_ready()?;
    let mut panels: Vec<Panel> = [
        "acceleration, m/s2",
        "machine torques (applied), Nm",
        "clutch torques, Nm at the clutch",
        "clutch slip speeds, rad/s",
        "gear, mode (0 cs-series, 1 cd, 2 cs-parallel), TCU phase",
    ]
    .iter()
    .map(|t| Panel {
        title: t.to_string(),
        ..Panel::default()
    })
    .collect();
    for (k, (label, trace)) in traces.iter().enumerate() {
        let t = trace.column("t_s").map_err(err)?;
        let lo = t.partition_point(|x| *x < window.0);
        let hi = t.partition_point(|x| *x <= window.1);
        let dashed = k > 0;
        let pre = |name: &str| {
            if traces.len() > 1 {
                format!("{label}: {name}")
            } else {
                name.to_string()
            }
        };
        let mut add = |panel: usize, name: &str, color: Rgb| {
            if let Ok(y) = trace.column(name) {
                panels[panel].series.push(Series {
                    label: pre(name),
                    x: t[lo..hi].to_vec(),
                    y: y[lo..hi].to_vec(),
                    color,
                    dashed,
                });
            }
        };
        add(0, "accel_mps2", PALETTE[0]);
        add(1, "torque_ice_nm", PALETTE[1]);
        add(1, "torque_fem_nm", PALETTE[2]);
        add(1, "torque_rem_nm", PALETTE[3]);
        add(2, "torque_cl1_nm", PALETTE[1]);
        add(2, "torque_cl2_nm", PALETTE[2]);
        add(3, "slip_cl1_rad_s", PALETTE[1]);
        add(3, "slip_cl2_rad_s", PALETTE[2]);
        add(4, "gear", PALETTE[0]);
        add(4, "mode", PALETTE[4]);
        add(4, "tcu_phase", PALETTE[5]);
    }
    render(path, title, "t, s", &panels, 1400)
}

#[cfg(test)]
mod tests {
    use super::envelope;

    #[test]
    fn a_dense_series_keeps_every_columns_extremes_in_time_order() {
        // 9001 samples of a noisy line with one narrow spike each way.
        let pts: Vec<(f64, f64)> = (0..9001)
            .map(|k| {
                let x = k as f64;
                let y = match k {
                    4321 => 50.0,
                    4322 => -50.0,
                    _ => ((k * 7919) % 101) as f64 / 100.0,
                };
                (x, y)
            })
            .collect();
        let e = envelope(&pts, 0.0, 9000.0, 900).unwrap();
        assert!(e.len() <= 1800, "{}", e.len());
        assert!(e.windows(2).all(|w| w[0].0 <= w[1].0));
        assert!(e.contains(&pts[4321]) && e.contains(&pts[4322]));
        // Each column's extremes are there.
        for c in 0..900 {
            let end = if c == 899 { 9001 } else { c * 10 + 10 };
            let col: Vec<&(f64, f64)> = pts[c * 10..end].iter().collect();
            let hi = col.iter().map(|p| p.1).fold(f64::MIN, f64::max);
            let lo = col.iter().map(|p| p.1).fold(f64::MAX, f64::min);
            let mine: Vec<f64> = e
                .iter()
                .filter(|p| p.0 >= col[0].0 && p.0 <= col[col.len() - 1].0)
                .map(|p| p.1)
                .collect();
            assert!(mine.contains(&hi) && mine.contains(&lo), "column {c}");
        }
        // Sparse series are drawn as they are.
        assert!(envelope(&pts[..1800], 0.0, 1799.0, 900).is_none());
        assert!(envelope(&pts[..1801], 0.0, 1800.0, 900).is_some());
    }
}
