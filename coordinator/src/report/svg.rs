//! The report's figures as plain SVG: a few rectangles, lines and labels,
//! written by hand so that the same numbers give the same bytes and no font
//! files are needed to draw them (viewers lay the text out).
//!
//! One file past 500 lines on purpose: the four figure kinds share the
//! primitives (header, text, grid, ticks, colour scales), and the same
//! numbers giving the same bytes is easiest to keep in one place.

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
    let plot_right = LEFT + CELL * cols.len() as f64;
    // Wide enough for the colour bar and for the title.
    let width = (plot_right + 90.0).max(text_width(title, 15.0) + 40.0);
    let height = TOP + CELL * rows.len().max(2) as f64 + 40.0;
    let extent = values
        .iter()
        .flatten()
        .flatten()
        .filter(|v| v.is_finite())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    let mut s = header(width, height);
    color_bar(
        &mut s,
        plot_right + 24.0,
        TOP,
        CELL * rows.len().max(2) as f64,
        scale,
        extent,
        digits,
    );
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
                    let (fill, t) = fill_of(scale, extent, v);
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

/// The colour of `v` under `scale` (diverging around 0 within `extent`), and
/// how far it is from white (0 to 1), which decides the label's colour.
fn fill_of(scale: ColorScale, extent: f64, v: f64) -> (String, f64) {
    match scale {
        ColorScale::Unit => (mix(WHITE, BLUE, v), v),
        ColorScale::Diverging => {
            let t = if extent > 0.0 { v / extent } else { 0.0 };
            if t >= 0.0 {
                (mix(WHITE, BLUE, t), t)
            } else {
                (mix(WHITE, RED, -t), -t)
            }
        }
    }
}

/// Steps of a colour bar.
const BAR_STEPS: usize = 20;

/// A vertical colour bar `height` tall at (x, top), the largest value on
/// top, labelled at its ends and middle.
fn color_bar(
    s: &mut String,
    x: f64,
    top: f64,
    height: f64,
    scale: ColorScale,
    extent: f64,
    digits: usize,
) {
    let (lo, hi) = match scale {
        ColorScale::Unit => (0.0, 1.0),
        ColorScale::Diverging => (-extent, extent),
    };
    let step = height / BAR_STEPS as f64;
    for k in 0..BAR_STEPS {
        // The step's middle value, from the top down.
        let v = hi - (hi - lo) * (k as f64 + 0.5) / BAR_STEPS as f64;
        let (fill, _) = fill_of(scale, extent, v);
        let _ = writeln!(
            s,
            r#"<rect x="{x:.1}" y="{:.1}" width="14" height="{:.1}" fill="{fill}"/>"#,
            top + step * k as f64,
            step + 0.5
        );
    }
    let _ = writeln!(
        s,
        r##"<rect x="{x:.1}" y="{top:.1}" width="14" height="{height:.1}" fill="none" stroke="#999999"/>"##
    );
    for (v, y) in [
        (hi, top),
        ((hi + lo) / 2.0, top + height / 2.0),
        (lo, top + height),
    ] {
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" font-size="10">{v:.digits$}</text>"#,
            x + 18.0,
            y + 3.5
        );
    }
}

/// A horizontal reference line of a bar chart.
#[derive(Debug, Clone)]
pub struct Line {
    pub label: String,
    pub value: f64,
    pub color: &'static str,
}

/// Bars from 0 to 1 with dashed reference lines (the paper's figure 5), each
/// with its interval as a whisker where `intervals` gives one.
pub fn bars(
    title: &str,
    x_title: &str,
    labels: &[String],
    values: &[Option<f64>],
    intervals: &[Option<(f64, f64)>],
    lines: &[Line],
) -> String {
    // Labels alternate between two lines, so each may take two slots.
    let longest = labels
        .iter()
        .map(|l| text_width(l, 11.0))
        .fold(0.0, f64::max);
    let slot = (longest / 2.0 + 8.0).clamp(60.0, 200.0);
    let plot_w = slot * labels.len().max(1) as f64;
    let plot_h = 240.0;
    let (left, top) = (60.0, 50.0);
    let width = (left + plot_w + 190.0).max(text_width(title, 15.0) + 40.0);
    let height = top + plot_h + 76.0;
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
        grid_line(&mut s, left, plot_w, y_of(v), &format!("{v:.1}"));
    }
    for (i, (label, value)) in labels.iter().zip(values).enumerate() {
        let x = left + slot * i as f64 + (slot - 36.0) / 2.0;
        if let Some(v) = value {
            let y = y_of(*v);
            let _ = writeln!(
                s,
                r##"<rect x="{x:.1}" y="{y:.1}" width="36" height="{:.1}" fill="#5b84c4"/>"##,
                top + plot_h - y
            );
            let whisker = intervals.get(i).copied().flatten();
            if let Some((lo, hi)) = whisker {
                let (y_lo, y_hi, mid) = (y_of(lo), y_of(hi), x + 18.0);
                let _ = writeln!(
                    s,
                    r##"<path d="M{:.1},{y_hi:.1}H{:.1}M{mid:.1},{y_hi:.1}V{y_lo:.1}M{:.1},{y_lo:.1}H{:.1}" stroke="#1b1b1f" stroke-width="1.5" fill="none"/>"##,
                    mid - 7.0,
                    mid + 7.0,
                    mid - 7.0,
                    mid + 7.0
                );
            }
            // The value above the bar, or above its whisker.
            let label_y = whisker.map_or(y, |(_, hi)| y_of(hi).min(y)) - 4.0;
            let _ = writeln!(
                s,
                r#"<text x="{:.1}" y="{label_y:.1}" font-size="10" text-anchor="middle">{v:.2}</text>"#,
                x + 18.0
            );
        }
        let stagger = if i % 2 == 0 { 16.0 } else { 31.0 };
        centred(&mut s, x + 18.0, top + plot_h + stagger, 11, label);
    }
    centred(
        &mut s,
        left + plot_w / 2.0,
        top + plot_h + 56.0,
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

/// About how wide `text` is at `size` pixels in a sans-serif font: the
/// figure's width is set before any viewer lays the text out.
fn text_width(text: &str, size: f64) -> f64 {
    text.chars().count() as f64 * size * 0.55
}

/// A label centred on (x, y).
fn centred(s: &mut String, x: f64, y: f64, size: u32, text: &str) {
    let _ = writeln!(
        s,
        r#"<text x="{x:.1}" y="{y:.1}" font-size="{size}" text-anchor="middle">{}</text>"#,
        escape(text)
    );
}

/// A horizontal grid line across a plot `width` wide from `left`, at `y`,
/// labelled on its left.
fn grid_line(s: &mut String, left: f64, width: f64, y: f64, label: &str) {
    let _ = writeln!(
        s,
        r##"<line x1="{left:.1}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#e5e5e5"/>"##,
        left + width
    );
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" font-size="10" text-anchor="end">{label}</text>"#,
        left - 6.0,
        y + 3.0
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
    let all = || series.iter().flat_map(|s| s.points.iter());
    let (x_lo, x_hi) = span(all().map(|p| p.0));
    let (y_lo, y_hi) = span(all().map(|p| p.1));
    let plot = Plot::new((x_lo, x_hi), (y_lo, y_hi));
    let (left, top, plot_w) = (plot.left, plot.top, plot.w);
    let (x_of, y_of) = (|x| plot.x_of(x), |y| plot.y_of(y));
    let mut s = plot.open(title, (y_lo, y_hi));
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
    plot.close(&mut s, x_title, y_title);
    s
}

/// Points of one group of a scatter plot, drawn in one colour.
#[derive(Debug, Clone)]
pub struct Group {
    pub label: String,
    pub color: &'static str,
    pub points: Vec<(f64, f64)>,
}

/// Colours of groups, in order (Tableau's ten).
pub const PALETTE: [&str; 10] = [
    "#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1", "#ff9da7",
    "#9c755f", "#bab0ac",
];

/// Points over a shared x range and y from 0 to 1, a legend of the groups.
pub fn scatter(title: &str, x_title: &str, y_title: &str, groups: &[Group]) -> String {
    let all = || groups.iter().flat_map(|g| g.points.iter());
    let (x_lo, x_hi) = span(all().map(|p| p.0));
    // A margin, so no point sits on the frame.
    let pad = (x_hi - x_lo) * 0.05;
    let plot = Plot::new((x_lo - pad, x_hi + pad), (-0.05, 1.05));
    let (left, top, plot_w) = (plot.left, plot.top, plot.w);
    let (x_of, y_of) = (|x| plot.x_of(x), |y| plot.y_of(y));
    let mut s = plot.open(title, (0.0, 1.0));
    for (i, g) in groups.iter().enumerate() {
        for &(x, y) in g
            .points
            .iter()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
        {
            let _ = writeln!(
                s,
                r##"<circle cx="{:.1}" cy="{:.1}" r="4" fill="{}" fill-opacity="0.85" stroke="#ffffff"/>"##,
                x_of(x),
                y_of(y),
                g.color
            );
        }
        let y = top + 16.0 * (i as f64 + 1.0);
        let _ = writeln!(
            s,
            r#"<circle cx="{:.1}" cy="{:.1}" r="4" fill="{}"/><text x="{:.1}" y="{y:.1}" font-size="11">{}</text>"#,
            left + plot_w + 18.0,
            y - 4.0,
            g.color,
            left + plot_w + 28.0,
            escape(&g.label)
        );
    }
    plot.close(&mut s, x_title, y_title);
    s
}

/// The frame of a line chart or scatter plot: a 420 x 240 plot area at
/// (70, 50), 180 pixels on its right for the legend, mapping data ranges
/// `x` and `y` onto it.
struct Plot {
    left: f64,
    top: f64,
    w: f64,
    h: f64,
    x: (f64, f64),
    y: (f64, f64),
}

impl Plot {
    fn new(x: (f64, f64), y: (f64, f64)) -> Self {
        Self {
            left: 70.0,
            top: 50.0,
            w: 420.0,
            h: 240.0,
            x,
            y,
        }
    }

    fn x_of(&self, x: f64) -> f64 {
        self.left + self.w * (x - self.x.0) / (self.x.1 - self.x.0)
    }

    fn y_of(&self, y: f64) -> f64 {
        self.top + self.h * (1.0 - (y - self.y.0) / (self.y.1 - self.y.0))
    }

    /// The figure up to its data: the title, grid lines and labels at the
    /// round values of `y_ticks`, the x axis's labels, the frame.
    fn open(&self, title: &str, y_ticks: (f64, f64)) -> String {
        let Self {
            left, top, w, h, ..
        } = *self;
        let mut s = header(left + w + 180.0, top + h + 60.0);
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="24" font-size="15" text-anchor="middle">{}</text>"#,
            left + w / 2.0,
            escape(title)
        );
        for v in ticks(y_ticks.0, y_ticks.1) {
            grid_line(&mut s, left, w, self.y_of(v), &tick_label(v));
        }
        for v in ticks(self.x.0, self.x.1) {
            let _ = writeln!(
                s,
                r#"<text x="{:.1}" y="{:.1}" font-size="10" text-anchor="middle">{}</text>"#,
                self.x_of(v),
                top + h + 14.0,
                tick_label(v)
            );
        }
        let _ = writeln!(
            s,
            r##"<rect x="{left:.1}" y="{top:.1}" width="{w:.1}" height="{h:.1}" fill="none" stroke="#999999"/>"##
        );
        s
    }

    /// The axis titles and the end of the figure.
    fn close(&self, s: &mut String, x_title: &str, y_title: &str) {
        let (top, h) = (self.top, self.h);
        centred(s, self.left + self.w / 2.0, top + h + 40.0, 12, x_title);
        let _ = writeln!(
            s,
            r#"<text x="16" y="{:.1}" font-size="12" text-anchor="middle" transform="rotate(-90 16 {:.1})">{}</text>"#,
            top + h / 2.0,
            top + h / 2.0,
            escape(y_title)
        );
        s.push_str("</svg>\n");
    }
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
