//! The report's figures as plain SVG: a few rectangles, lines and labels,
//! written by hand so that the same numbers give the same bytes and no font
//! files are needed to draw them (viewers lay the text out).

use std::fmt::Write;

/// How a heatmap maps values to colours.
#[derive(Debug, Clone, Copy)]
pub enum ColorScale {
    /// 0 white to 1 dark blue (success rates).
    Unit,
    /// Red below 0, white at 0, blue above, symmetric in the largest |value|.
    Diverging,
}

const CELL: f64 = 64.0;
const LEFT: f64 = 150.0;
const TOP: f64 = 120.0;

/// Text for XML and HTML, in element content and in quoted attributes.
pub(super) fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn mix(a: (f64, f64, f64), b: (f64, f64, f64), t: f64) -> String {
    let t = t.clamp(0.0, 1.0);
    let c = |x: f64, y: f64| (x + (y - x) * t).round() as u8;
    format!("#{:02x}{:02x}{:02x}", c(a.0, b.0), c(a.1, b.1), c(a.2, b.2))
}

const WHITE: (f64, f64, f64) = (255.0, 255.0, 255.0);
const BLUE: (f64, f64, f64) = (33.0, 82.0, 160.0);
const RED: (f64, f64, f64) = (190.0, 45.0, 40.0);

/// A matrix of values, rows by columns, each cell labelled with its value.
#[derive(Debug, Clone)]
pub struct Heatmap<'a> {
    pub title: &'a str,
    pub row_title: &'a str,
    pub col_title: &'a str,
    pub rows: &'a [String],
    pub cols: &'a [String],
    /// `values[row][col]`; `None` is drawn as a missing cell.
    pub values: &'a [Vec<Option<f64>>],
    pub scale: ColorScale,
    /// Decimals of the cell labels.
    pub digits: usize,
}

pub fn heatmap(h: &Heatmap<'_>) -> String {
    let Heatmap {
        title,
        row_title,
        col_title,
        rows,
        cols,
        values,
        scale,
        digits,
    } = *h;
    let width = LEFT + CELL * cols.len() as f64 + 20.0;
    let height = TOP + CELL * rows.len() as f64 + 40.0;
    let extent = values
        .iter()
        .flatten()
        .flatten()
        .filter(|v| v.is_finite())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    let mut s = header(width, height);
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="24" font-size="15" text-anchor="middle">{}</text>"#,
        width / 2.0,
        escape(title)
    );
    // No rotated text (not every SVG renderer turns it): the axis names on
    // one line, column labels on two staggered lines so long names fit.
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="48" font-size="12" text-anchor="middle">rows: {}; columns: {}</text>"#,
        width / 2.0,
        escape(row_title),
        escape(col_title)
    );
    for (c, name) in cols.iter().enumerate() {
        let x = LEFT + CELL * (c as f64 + 0.5);
        let y = if c % 2 == 0 { TOP - 10.0 } else { TOP - 26.0 };
        centred(&mut s, x, y, 10, name);
    }
    for (r, name) in rows.iter().enumerate() {
        let y = TOP + CELL * r as f64;
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" font-size="10" text-anchor="end">{}</text>"#,
            LEFT - 6.0,
            y + CELL / 2.0 + 4.0,
            escape(name)
        );
        for c in 0..cols.len() {
            let x = LEFT + CELL * c as f64;
            let value = values.get(r).and_then(|row| row.get(c)).copied().flatten();
            let (fill, label, dark) = match value {
                Some(v) if v.is_finite() => {
                    let (fill, t) = match scale {
                        ColorScale::Unit => (mix(WHITE, BLUE, v), v),
                        ColorScale::Diverging => {
                            let t = if extent > 0.0 { v / extent } else { 0.0 };
                            if t >= 0.0 {
                                (mix(WHITE, BLUE, t), t)
                            } else {
                                (mix(WHITE, RED, -t), -t)
                            }
                        }
                    };
                    (fill, format!("{v:.digits$}"), t > 0.55)
                }
                Some(_) => ("#dddddd".to_owned(), "nan".to_owned(), false),
                None => ("#f2f2f2".to_owned(), "-".to_owned(), false),
            };
            let _ = writeln!(
                s,
                r##"<rect x="{x:.1}" y="{y:.1}" width="{CELL}" height="{CELL}" fill="{fill}" stroke="#ffffff"/>"##
            );
            let _ = writeln!(
                s,
                r#"<text x="{:.1}" y="{:.1}" font-size="11" text-anchor="middle" fill="{}">{}</text>"#,
                x + CELL / 2.0,
                y + CELL / 2.0 + 4.0,
                if dark { "#ffffff" } else { "#111111" },
                escape(&label)
            );
        }
    }
    s.push_str("</svg>\n");
    s
}

/// A horizontal reference line of a bar chart.
#[derive(Debug, Clone)]
pub struct Line {
    pub label: String,
    pub value: f64,
    pub color: &'static str,
}

/// Bars from 0 to 1 with dashed reference lines (the paper's figure 5).
pub fn bars(
    title: &str,
    x_title: &str,
    labels: &[String],
    values: &[Option<f64>],
    lines: &[Line],
) -> String {
    let plot_w = 60.0 * labels.len().max(1) as f64;
    let plot_h = 240.0;
    let (left, top) = (60.0, 50.0);
    let width = left + plot_w + 190.0;
    let height = top + plot_h + 60.0;
    let y_of = |v: f64| top + plot_h * (1.0 - v.clamp(0.0, 1.0));
    let mut s = header(width, height);
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="24" font-size="15" text-anchor="middle">{}</text>"#,
        width / 2.0,
        escape(title)
    );
    for tick in 0..=5 {
        let v = f64::from(tick) / 5.0;
        let y = y_of(v);
        let _ = writeln!(
            s,
            r##"<line x1="{left:.1}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#e5e5e5"/>"##,
            left + plot_w
        );
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" font-size="10" text-anchor="end">{v:.1}</text>"#,
            left - 6.0,
            y + 3.0
        );
    }
    for (i, (label, value)) in labels.iter().zip(values).enumerate() {
        let x = left + 60.0 * i as f64 + 12.0;
        if let Some(v) = value {
            let y = y_of(*v);
            let _ = writeln!(
                s,
                r##"<rect x="{x:.1}" y="{y:.1}" width="36" height="{:.1}" fill="#5b84c4"/>"##,
                top + plot_h - y
            );
            let _ = writeln!(
                s,
                r#"<text x="{:.1}" y="{:.1}" font-size="10" text-anchor="middle">{v:.2}</text>"#,
                x + 18.0,
                y - 4.0
            );
        }
        centred(&mut s, x + 18.0, top + plot_h + 16.0, 11, label);
    }
    centred(
        &mut s,
        left + plot_w / 2.0,
        top + plot_h + 40.0,
        12,
        x_title,
    );
    for (i, line) in lines.iter().enumerate() {
        let y = y_of(line.value);
        let _ = writeln!(
            s,
            r#"<line x1="{left:.1}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="{}" stroke-width="2" stroke-dasharray="6,4"/>"#,
            left + plot_w,
            line.color
        );
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" font-size="11" fill="{}">{} {:.2}</text>"#,
            left + plot_w + 10.0,
            top + 16.0 * (i as f64 + 1.0),
            line.color,
            escape(&line.label),
            line.value
        );
    }
    s.push_str("</svg>\n");
    s
}

/// A label centred on (x, y).
fn centred(s: &mut String, x: f64, y: f64, size: u32, text: &str) {
    let _ = writeln!(
        s,
        r#"<text x="{x:.1}" y="{y:.1}" font-size="{size}" text-anchor="middle">{}</text>"#,
        escape(text)
    );
}

fn header(width: f64, height: f64) -> String {
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width:.0}\" height=\"{height:.0}\" viewBox=\"0 0 {width:.0} {height:.0}\" font-family=\"sans-serif\">\n<rect width=\"100%\" height=\"100%\" fill=\"#ffffff\"/>\n"
    )
}

/// One line of a line chart.
#[derive(Debug, Clone)]
pub struct Series {
    pub points: Vec<(f64, f64)>,
    pub color: &'static str,
    pub width: f64,
    /// Shown in the legend when given.
    pub label: Option<String>,
}

/// Lines over a shared x and y range, with ticks at round values.
pub fn lines(title: &str, x_title: &str, y_title: &str, series: &[Series]) -> String {
    let (plot_w, plot_h) = (420.0, 240.0);
    let (left, top) = (70.0, 50.0);
    let width = left + plot_w + 180.0;
    let height = top + plot_h + 60.0;
    let all = || series.iter().flat_map(|s| s.points.iter());
    let (x_lo, x_hi) = span(all().map(|p| p.0));
    let (y_lo, y_hi) = span(all().map(|p| p.1));
    let x_of = |x: f64| left + plot_w * (x - x_lo) / (x_hi - x_lo);
    let y_of = |y: f64| top + plot_h * (1.0 - (y - y_lo) / (y_hi - y_lo));
    let mut s = header(width, height);
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="24" font-size="15" text-anchor="middle">{}</text>"#,
        left + plot_w / 2.0,
        escape(title)
    );
    for v in ticks(y_lo, y_hi) {
        let y = y_of(v);
        let _ = writeln!(
            s,
            r##"<line x1="{left:.1}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#e5e5e5"/>"##,
            left + plot_w
        );
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" font-size="10" text-anchor="end">{}</text>"#,
            left - 6.0,
            y + 3.0,
            tick_label(v)
        );
    }
    for v in ticks(x_lo, x_hi) {
        let x = x_of(v);
        let _ = writeln!(
            s,
            r#"<text x="{x:.1}" y="{:.1}" font-size="10" text-anchor="middle">{}</text>"#,
            top + plot_h + 14.0,
            tick_label(v)
        );
    }
    let _ = writeln!(
        s,
        r##"<rect x="{left:.1}" y="{top:.1}" width="{plot_w:.1}" height="{plot_h:.1}" fill="none" stroke="#999999"/>"##
    );
    for line in series {
        let path: Vec<String> = line
            .points
            .iter()
            .map(|&(x, y)| format!("{:.1},{:.1}", x_of(x), y_of(y)))
            .collect();
        let _ = writeln!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{}" stroke-width="{:.1}"/>"#,
            path.join(" "),
            line.color,
            line.width
        );
    }
    for (i, (label, color)) in series
        .iter()
        .filter_map(|l| l.label.as_ref().map(|t| (t, l.color)))
        .enumerate()
    {
        let y = top + 16.0 * (i as f64 + 1.0);
        let _ = writeln!(
            s,
            r#"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{color}" stroke-width="2"/><text x="{:.1}" y="{:.1}" font-size="11">{}</text>"#,
            left + plot_w + 10.0,
            y - 4.0,
            left + plot_w + 28.0,
            y - 4.0,
            left + plot_w + 34.0,
            y,
            escape(label)
        );
    }
    centred(
        &mut s,
        left + plot_w / 2.0,
        top + plot_h + 40.0,
        12,
        x_title,
    );
    let _ = writeln!(
        s,
        r#"<text x="16" y="{:.1}" font-size="12" text-anchor="middle" transform="rotate(-90 16 {:.1})">{}</text>"#,
        top + plot_h / 2.0,
        top + plot_h / 2.0,
        escape(y_title)
    );
    s.push_str("</svg>\n");
    s
}

/// The range of `values`, widened when they are all equal.
fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        (0.0, 1.0)
    } else if hi - lo < 1e-12 {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo, hi)
    }
}

/// About five round tick values within [lo, hi].
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let raw = (hi - lo) / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

fn tick_label(v: f64) -> String {
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".to_owned()
    } else {
        s.to_owned()
    }
}
