//! PNG copies of the report's figures (`ata report --png`), for slides and
//! papers: each SVG rasterised by resvg at twice its size, its text set in
//! a sans-serif face of this machine's fonts. The SVGs stay the report's
//! figures: a PNG depends on the fonts installed, so PNGs are written only
//! when asked for and are not part of the bytes a rebuilt report matches.

use anyhow::{Context, bail};
use resvg::tiny_skia;
use resvg::usvg::{self, fontdb};

/// Faces tried, in order, for the figures' `font-family="sans-serif"`.
const SANS: [&str; 4] = ["DejaVu Sans", "Liberation Sans", "Noto Sans", "FreeSans"];

/// Pixels per SVG unit.
const SCALE: f32 = 2.0;

/// Renders SVG figures with one set of fonts.
#[derive(Debug)]
pub struct Rasteriser {
    fonts: usvg::FontdbResolver,
}

impl Rasteriser {
    /// With the system's fonts; an error (not blank labels) without any.
    pub fn with_system_fonts() -> anyhow::Result<Self> {
        let mut db = fontdb::Database::new();
        db.load_system_fonts();
        if db.is_empty() {
            bail!(
                "no fonts found for the PNG figures' labels: install a font package (Debian: fonts-dejavu-core)"
            );
        }
        let families: Vec<String> = db
            .faces()
            .flat_map(|f| f.families.iter().map(|(name, _)| name.clone()))
            .collect();
        let sans = SANS
            .iter()
            .find(|want| families.iter().any(|f| f == *want))
            .map(|s| (*s).to_owned())
            .or_else(|| families.first().cloned());
        if let Some(sans) = sans {
            db.set_sans_serif_family(sans);
        }
        Ok(Self {
            fonts: usvg::FontdbResolver::new(move || db),
        })
    }

    /// `svg` as PNG bytes.
    pub fn png(&self, svg: &str) -> anyhow::Result<Vec<u8>> {
        let resolvers = usvg::Resolvers {
            font: &self.fonts,
            ..usvg::Resolvers::default()
        };
        let tree = usvg::Tree::from_str(svg, &usvg::Options::default(), &resolvers)
            .context("a figure is not valid SVG")?;
        let size = tree
            .size()
            .to_int_size()
            .scale_by(SCALE)
            .context("a figure has no size")?;
        let mut pixmap = tiny_skia::Pixmap::new(size.width(), size.height())
            .context("a figure is too large to rasterise")?;
        resvg::render(
            &tree,
            tiny_skia::Transform::from_scale(SCALE, SCALE),
            &mut pixmap.as_mut(),
        );
        pixmap.encode_png().context("while encoding a PNG")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bar chart comes out at twice its size, white where the SVG paints
    /// white, dark where its bars and labels are, and its title's text is
    /// drawn (the title band is not blank).
    #[test]
    fn a_figure_rasterises_with_its_labels() {
        let svg = crate::report::svg::bars(
            "Title of the figure",
            "arm",
            &["one".to_owned(), "two".to_owned()],
            &[Some(0.25), Some(0.75)],
            &[Some((0.2, 0.3)), Some((0.7, 0.8))],
            &[],
        );
        let raster = Rasteriser::with_system_fonts().unwrap();
        let bytes = raster.png(&svg).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        let pixmap = tiny_skia::Pixmap::decode_png(&bytes).unwrap();
        let tree =
            usvg::Tree::from_str(&svg, &usvg::Options::default(), &Default::default()).unwrap();
        assert_eq!(pixmap.width(), (tree.size().width() * SCALE).round() as u32);
        let dark = |y0: u32, y1: u32| {
            (y0..y1)
                .flat_map(|y| (0..pixmap.width()).map(move |x| (x, y)))
                .filter(|&(x, y)| {
                    let p = pixmap.pixel(x, y).unwrap();
                    u32::from(p.red()) + u32::from(p.green()) + u32::from(p.blue()) < 300
                })
                .count()
        };
        // The title sits at y = 24 (SVG units): its glyphs are dark pixels.
        assert!(dark(8 * 2, 30 * 2) > 100, "the title was not drawn");
        assert!(dark(0, pixmap.height()) < (pixmap.width() * pixmap.height()) as usize / 2);
        // Rendering is deterministic on one machine.
        assert_eq!(raster.png(&svg).unwrap(), bytes);
    }
}
