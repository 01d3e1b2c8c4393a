//! Line plots to PNG with no system dependency: a small rasteriser, an embedded 8x8 bitmap font
//! (`font8x8`, public domain) and the `png` encoder. Enough for the bench's trace figures (time
//! series in stacked panels with axes, ticks, legends); not a general plotting library.

use std::path::Path;

use font8x8::UnicodeFonts;

/// RGB colour.
pub type Rgb = [u8; 3];

/// A distinguishable palette.
pub const PALETTE: [Rgb; 6] = [
    [31, 119, 180],
    [214, 39, 40],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [90, 90, 90],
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

/// One panel (shared x axis label below the last one).
#[derive(Debug, Clone)]
pub struct Panel {
    /// Title above the panel.
    pub title: String,
    /// Lines.
    pub series: Vec<Series>,
}

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    fn new(w: usize, h: usize) -> Canvas {
        Canvas {
            w,
            h,
            px: vec![255; w * h * 3],
        }
    }
    fn set(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = (y as usize * self.w + x as usize) * 3;
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }
    #[allow(clippy::too_many_arguments)] // two points, a colour and a style: all needed
    fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: Rgb, thick: i64, dashed: bool) {
        let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as i64).max(1);
        for i in 0..=n {
            if dashed && (i / 6) % 2 == 1 {
                continue;
            }
            let f = i as f64 / n as f64;
            let x = (x0 + f * (x1 - x0)).round() as i64;
            let y = (y0 + f * (y1 - y0)).round() as i64;
            for dx in 0..thick {
                for dy in 0..thick {
                    self.set(x + dx, y + dy, c);
                }
            }
        }
    }
    fn text(&mut self, x: i64, y: i64, s: &str, c: Rgb) {
        for (i, ch) in s.chars().enumerate() {
            if let Some(glyph) = font8x8::BASIC_FONTS.get(ch) {
                for (row, bits) in glyph.iter().enumerate() {
                    for col in 0..8 {
                        if bits & (1 << col) != 0 {
                            self.set(x + 8 * i as i64 + col, y + row as i64, c);
                        }
                    }
                }
            }
        }
    }
}

/// "Nice" tick values covering `[lo, hi]`.
fn ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / target as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| span / s <= target as f64)
        .unwrap_or(10.0 * mag);
    let mut v = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while v <= hi + 1e-9 * step {
        out.push(if v.abs() < 1e-12 * step { 0.0 } else { v });
        v += step;
    }
    out
}

fn fmt_tick(v: f64) -> String {
    if v.abs() >= 1000.0 || v == v.round() {
        format!("{v:.0}")
    } else if (v * 10.0).round() == v * 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// Renders stacked panels to a PNG file.
pub fn render(
    path: &Path,
    title: &str,
    x_label: &str,
    panels: &[Panel],
    width: usize,
) -> std::io::Result<()> {
    let panel_h = 260;
    let top = 28;
    let height = top + panels.len() * panel_h + 30;
    let mut cv = Canvas::new(width, height);
    cv.text(10, 8, title, [0, 0, 0]);
    let (left, right) = (70.0, width as f64 - 20.0);
    for (pi, panel) in panels.iter().enumerate() {
        let y_top = (top + pi * panel_h) as f64 + 22.0;
        let y_bot = (top + (pi + 1) * panel_h) as f64 - 24.0;
        cv.text(left as i64, y_top as i64 - 16, &panel.title, [0, 0, 0]);
        let finite = |v: &&f64| v.is_finite();
        let xs = panel.series.iter().flat_map(|s| s.x.iter()).filter(finite);
        let (x_lo, x_hi) = xs.fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        let ys = panel.series.iter().flat_map(|s| s.y.iter()).filter(finite);
        let (mut y_lo, mut y_hi) = ys.fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        if x_hi.partial_cmp(&x_lo) != Some(std::cmp::Ordering::Greater) || y_lo > y_hi {
            continue;
        }
        let pad = 0.05 * (y_hi - y_lo).max(1e-6);
        y_lo -= pad;
        y_hi += pad;
        let sx = |x: f64| left + (x - x_lo) / (x_hi - x_lo) * (right - left);
        let sy = |y: f64| y_bot - (y - y_lo) / (y_hi - y_lo) * (y_bot - y_top);
        for t in ticks(y_lo, y_hi, 5) {
            let y = sy(t);
            cv.line(left, y, right, y, [225, 225, 225], 1, false);
            let s = fmt_tick(t);
            cv.text(
                left as i64 - 6 - 8 * s.len() as i64,
                y as i64 - 4,
                &s,
                [60, 60, 60],
            );
        }
        for t in ticks(x_lo, x_hi, 8) {
            let x = sx(t);
            cv.line(x, y_top, x, y_bot, [235, 235, 235], 1, false);
            let s = fmt_tick(t);
            cv.text(
                x as i64 - 4 * s.len() as i64,
                y_bot as i64 + 6,
                &s,
                [60, 60, 60],
            );
        }
        cv.line(left, y_top, left, y_bot, [0, 0, 0], 1, false);
        cv.line(left, y_bot, right, y_bot, [0, 0, 0], 1, false);
        cv.line(right, y_top, right, y_bot, [0, 0, 0], 1, false);
        cv.line(left, y_top, right, y_top, [0, 0, 0], 1, false);
        for s in &panel.series {
            let mut prev: Option<(f64, f64)> = None;
            for (x, y) in s.x.iter().zip(&s.y) {
                if !(x.is_finite() && y.is_finite()) {
                    prev = None;
                    continue;
                }
                let p = (sx(*x), sy(*y));
                if let Some(q) = prev {
                    cv.line(q.0, q.1, p.0, p.1, s.color, 2, s.dashed);
                }
                prev = Some(p);
            }
        }
        // Legend, top right.
        let lw = panel
            .series
            .iter()
            .map(|s| s.label.len())
            .max()
            .unwrap_or(0) as f64
            * 8.0
            + 40.0;
        let lx = right - lw - 6.0;
        for (i, s) in panel.series.iter().enumerate() {
            let ly = y_top + 8.0 + 12.0 * i as f64;
            cv.line(lx, ly + 3.0, lx + 24.0, ly + 3.0, s.color, 2, s.dashed);
            cv.text(lx as i64 + 30, ly as i64 - 1, &s.label, [0, 0, 0]);
        }
    }
    cv.text(
        (width as i64) / 2 - 4 * x_label.len() as i64,
        height as i64 - 14,
        x_label,
        [0, 0, 0],
    );
    let file = std::fs::File::create(path)?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width as u32, height as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(std::io::Error::other)?;
    writer
        .write_image_data(&cv.px)
        .map_err(std::io::Error::other)?;
    Ok(())
}

/// Renders the percentile plot of several hops' `.hgrm` curves (x: percentile as "nines",
/// log10(1/(1-p)): 1 = p90, 2 = p99, 3 = p99.9; y: log10 of the latency in µs) to a PNG.
pub fn plot_percentiles(
    path: &Path,
    title: &str,
    curves: &[(String, Vec<(f64, f64)>)],
) -> std::io::Result<()> {
    let series = curves
        .iter()
        .enumerate()
        .filter(|(_, (_, c))| !c.is_empty())
        .map(|(i, (name, c))| {
            let pts: Vec<(f64, f64)> = c
                .iter()
                .filter(|(q, v)| *q < 1.0 && *v > 0.0)
                .map(|(q, v)| ((1.0 / (1.0 - q)).log10(), v.log10()))
                .collect();
            Series {
                label: name.clone(),
                x: pts.iter().map(|p| p.0).collect(),
                y: pts.iter().map(|p| p.1).collect(),
                color: PALETTE[i % PALETTE.len()],
                dashed: i >= PALETTE.len(),
            }
        })
        .collect();
    render(
        path,
        title,
        "percentile as nines: log10(1/(1-p)); 1 = p90, 2 = p99, 3 = p99.9, 4 = p99.99",
        &[Panel {
            title: "latency: log10(us) (0 = 1 us, 1 = 10 us, 2 = 100 us, 3 = 1 ms)".into(),
            series,
        }],
        900,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_nice_and_cover_the_range() {
        assert_eq!(
            ticks(0.0, 1.0, 5),
            vec![0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]
        );
        let t = ticks(-1234.0, 5678.0, 5);
        assert!(t.windows(2).all(|w| (w[1] - w[0] - 2000.0).abs() < 1e-9));
    }

    #[test]
    fn renders_a_png_with_lines_where_the_data_is() {
        let dir = std::env::temp_dir().join(format!("plot-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.png");
        let x: Vec<f64> = (0..100).map(|i| i as f64 * 0.01).collect();
        let y: Vec<f64> = x.iter().map(|v| v * 2.0).collect();
        let panel = Panel {
            title: "ramp".into(),
            series: vec![Series {
                label: "y".into(),
                x,
                y,
                color: [255, 0, 0],
                dashed: false,
            }],
        };
        render(&path, "test", "t (s)", &[panel], 400).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = dec.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!(info.width, 400);
        let red = buf.chunks(3).filter(|p| p == &[255, 0, 0]).count();
        assert!(red > 200, "the red line is drawn: {red} pixels");
        std::fs::remove_dir_all(&dir).ok();
    }
}
