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

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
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
        let _ = writeln!(
            s,
            r#"<text x="{x:.1}" y="{y:.1}" font-size="10" text-anchor="middle">{}</text>"#,
            escape(name)
        );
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
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" font-size="11" text-anchor="middle">{}</text>"#,
            x + 18.0,
            top + plot_h + 16.0,
            escape(label)
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" font-size="12" text-anchor="middle">{}</text>"#,
        left + plot_w / 2.0,
        top + plot_h + 40.0,
        escape(x_title)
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

fn header(width: f64, height: f64) -> String {
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width:.0}\" height=\"{height:.0}\" viewBox=\"0 0 {width:.0} {height:.0}\" font-family=\"sans-serif\">\n<rect width=\"100%\" height=\"100%\" fill=\"#ffffff\"/>\n"
    )
}
