//! Loss curves as PNG: a small RGB canvas and a 3×5 digit font for the axis labels, written
//! with ql-mesh's PNG encoder (the one library function the xtask links: ql-mesh is light).

use std::path::Path;

use anyhow::{Context, Result, ensure};

/// An RGB image, row-major.
pub(crate) struct Canvas {
    width: usize,
    height: usize,
    pixels: Vec<[u8; 3]>,
}

impl Canvas {
    pub(crate) fn new(width: usize, height: usize) -> Self {
        Self { width, height, pixels: vec![[255; 3]; width * height] }
    }

    fn set(&mut self, x: i64, y: i64, color: [u8; 3]) {
        if (0..self.width as i64).contains(&x) && (0..self.height as i64).contains(&y) {
            self.pixels[y as usize * self.width + x as usize] = color;
        }
    }

    /// A line from `a` to `b` (Bresenham), `thick` pixels wide.
    pub(crate) fn line(&mut self, a: (f64, f64), b: (f64, f64), color: [u8; 3], thick: i64) {
        let (mut x0, mut y0, x1, y1) = (a.0.round() as i64, a.1.round() as i64, b.0.round() as i64, b.1.round() as i64);
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let mut err = dx + dy;
        loop {
            for ox in 0..thick {
                for oy in 0..thick {
                    self.set(x0 + ox - thick / 2, y0 + oy - thick / 2, color);
                }
            }
            if x0 == x1 && y0 == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x0 += sx;
            }
            if e2 <= dx {
                err += dx;
                y0 += sy;
            }
        }
    }

    /// `text` (digits, `.`, `-`, `e`, space) at `(x, y)`, each glyph 3×5 cells of `scale` pixels.
    pub(crate) fn text(&mut self, x: i64, y: i64, text: &str, scale: i64, color: [u8; 3]) {
        for (i, c) in text.chars().enumerate() {
            let rows = glyph(c);
            for (r, bits) in rows.iter().enumerate() {
                for col in 0..3 {
                    if bits >> (2 - col) & 1 == 1 {
                        for sx in 0..scale {
                            for sy in 0..scale {
                                self.set(x + (i as i64 * 4 + col) * scale + sx, y + r as i64 * scale + sy, color);
                            }
                        }
                    }
                }
            }
        }
    }

    /// The image as a PNG file (8-bit RGB), written atomically.
    pub(crate) fn write_png(&self, path: &Path) -> Result<()> {
        let rgb: Vec<u8> = self.pixels.iter().flatten().copied().collect();
        ql_mesh::io::write_atomic(path, |w| ql_mesh::io::write_png(w, self.width, self.height, &rgb)).with_context(|| format!("writing {}", path.display()))
    }
}

fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        'e' => [0, 7, 7, 4, 7],
        _ => [0; 5],
    }
}

/// A curve to plot: its `(x, y)` points and its colour.
pub(crate) type Series<'a> = (&'a [(f64, f64)], [u8; 3]);

/// Plots `(x, y)` series on a log-10 y axis with decade grid lines, each series in its colour,
/// into a `width`×`height` PNG.
pub(crate) fn log_plot(series: &[Series<'_>], width: usize, height: usize, path: &Path) -> Result<()> {
    let points: Vec<(f64, f64)> = series.iter().flat_map(|(s, _)| s.iter().copied()).filter(|p| p.1 > 0.0 && p.1.is_finite()).collect();
    ensure!(!points.is_empty(), "nothing to plot for {}", path.display());
    let (x_max, _) = points.iter().fold((f64::MIN, 0.0), |acc, p| (acc.0.max(p.0), 0.0));
    let x_max = x_max.max(1.0);
    let lo = points.iter().map(|p| p.1.log10()).fold(f64::INFINITY, f64::min).floor();
    let hi = points.iter().map(|p| p.1.log10()).fold(f64::NEG_INFINITY, f64::max).ceil().max(lo + 1.0);
    let mut c = Canvas::new(width, height);
    let (left, right, top, bottom) = (70.0, 20.0, 20.0, 40.0);
    let px = |x: f64| left + x / x_max * (width as f64 - left - right);
    let py = |ly: f64| top + (hi - ly) / (hi - lo) * (height as f64 - top - bottom);
    let grey = [210, 210, 210];
    let mut decade = lo;
    while decade <= hi + 1e-9 {
        c.line((left, py(decade)), (width as f64 - right, py(decade)), grey, 1);
        let label = if decade >= 0.0 { format!("{}", 10f64.powf(decade).round()) } else { format!("1e{decade}") };
        c.text(8, py(decade) as i64 - 5, &label, 2, [60, 60, 60]);
        decade += 1.0;
    }
    c.line((left, top), (left, height as f64 - bottom), [0, 0, 0], 1);
    c.line((left, height as f64 - bottom), (width as f64 - right, height as f64 - bottom), [0, 0, 0], 1);
    for i in 0..=4 {
        let x = x_max * f64::from(i) / 4.0;
        c.text(px(x) as i64 - 6, height as i64 - 30, &format!("{}", x.round()), 2, [60, 60, 60]);
    }
    for (s, color) in series {
        let pts: Vec<(f64, f64)> = s.iter().filter(|p| p.1 > 0.0 && p.1.is_finite()).map(|p| (px(p.0), py(p.1.log10()))).collect();
        for w in pts.windows(2) {
            c.line(w[0], w[1], *color, 2);
        }
    }
    c.write_png(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_structure() {
        let dir = std::env::temp_dir().join(format!("xtask-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("loss.png");
        let curve: Vec<(f64, f64)> = (0..100).map(|i| (f64::from(i), 5.0 * (-f64::from(i) / 30.0).exp())).collect();
        log_plot(&[(&curve, [200, 30, 30])], 320, 200, &path).unwrap();
        let png = std::fs::read(&path).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        assert_eq!(&png[12..16], b"IHDR");
        assert_eq!(u32::from_be_bytes(png[16..20].try_into().unwrap()), 320);
        // A curve was drawn: the plot is not a blank canvas (which would compress to almost nothing).
        let blank = dir.join("blank.png");
        Canvas::new(320, 200).write_png(&blank).unwrap();
        assert!(png.len() > std::fs::metadata(&blank).unwrap().len() as usize);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
