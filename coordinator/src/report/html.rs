//! `report.html`: the report's Markdown as one self-contained page. Tables
//! and text through pulldown-cmark's CommonMark writer, every figure's SVG
//! inlined where the Markdown links it, a fixed style sheet: no scripts,
//! nothing fetched, and the same bytes from the same report.

use pulldown_cmark::{Event, Options, Parser, Tag, TagEnd, html};

use super::svg::escape;

/// The style sheet, inlined.
const STYLE: &str = "body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;max-width:72rem;margin:2rem auto;padding:0 1rem;color:#1b1b1f;line-height:1.45}\
table{border-collapse:collapse;margin:0.8rem 0;font-size:0.9rem}\
th,td{border:1px solid #c8c8d0;padding:0.25rem 0.55rem;text-align:left}\
th{background:#eef0f4}\
tr:nth-child(even) td{background:#f8f9fb}\
figure{margin:1rem 0}\
figure svg{max-width:100%;height:auto}\
figcaption{font-size:0.85rem;color:#55555f}\
code{background:#f2f2f5;padding:0 0.2rem}\
h1{border-bottom:2px solid #c8c8d0}";

/// The page of a report whose Markdown is `markdown` and whose figures are
/// `figures` (file name, SVG text). A figure the Markdown links is inlined
/// in a `<figure>` with its alt text as the caption; a link to a file that
/// is not a figure stays a link.
pub fn page(title: &str, markdown: &str, figures: &[(String, String)]) -> String {
    let mut events = Vec::new();
    let mut parser = Parser::new_ext(markdown, Options::ENABLE_TABLES);
    while let Some(event) = parser.next() {
        let figure = match &event {
            Event::Start(Tag::Image { dest_url, .. }) => {
                figures.iter().find(|(name, _)| *name == **dest_url)
            }
            _ => None,
        };
        let Some((name, svg)) = figure else {
            events.push(event);
            continue;
        };
        // The alt text is the events up to the image's end.
        let mut alt = String::new();
        for inner in parser.by_ref() {
            match inner {
                Event::End(TagEnd::Image) => break,
                Event::Text(t) | Event::Code(t) => alt.push_str(&t),
                _ => {}
            }
        }
        events.push(Event::Html(
            format!(
                "<figure id=\"{}\">{}<figcaption>{}</figcaption></figure>",
                escape(name),
                svg_element(svg),
                escape(&alt)
            )
            .into(),
        ));
    }
    let mut body = String::new();
    html::push_html(&mut body, events.into_iter());
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n<title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n{body}</body>\n</html>\n",
        escape(title)
    )
}

/// An SVG document as an element to inline: without its XML declaration.
fn svg_element(svg: &str) -> &str {
    let svg = svg.trim();
    match svg.strip_prefix("<?xml") {
        Some(rest) => rest
            .find("?>")
            .map_or(svg, |end| rest[end + 2..].trim_start()),
        None => svg,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_are_inlined_tables_rendered_and_nothing_is_fetched() {
        let md = "# T & co\n\n| a | b |\n| --- | --- |\n| 1 | 2 |\n\n![the heat & map](h.svg)\n\n![elsewhere](other.png)\n";
        let figures = vec![(
            "h.svg".to_owned(),
            "<?xml version=\"1.0\"?>\n<svg xmlns=\"http://www.w3.org/2000/svg\"><rect/></svg>\n"
                .to_owned(),
        )];
        let page = page("r", md, &figures);
        assert!(page.starts_with("<!DOCTYPE html>"));
        assert!(page.contains("<table>") && page.contains("<td>2</td>"));
        assert!(page.contains("<h1>T &amp; co</h1>"));
        assert!(page.contains(
            "<figure id=\"h.svg\"><svg xmlns=\"http://www.w3.org/2000/svg\"><rect/></svg><figcaption>the heat &amp; map</figcaption></figure>"
        ));
        assert!(!page.contains("<?xml"));
        // What is not a figure stays a plain image link; no scripts.
        assert!(page.contains("<img src=\"other.png\""));
        assert!(!page.contains("<script"));
        assert_eq!(page, super::page("r", md, &figures));
    }
}
