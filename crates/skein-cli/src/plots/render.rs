//! The figures' file formats: the SVG document the figures are drawn as, or that document
//! rendered to PNG (resvg, at twice its pixel size, for print) or converted to PDF (svg2pdf,
//! vector, text embedded).
//!
//! Text is set in DejaVu Sans, vendored under `assets/fonts/` with its licence and built into
//! the binary: every generic family the figures name (`sans-serif`, `serif`, `monospace`)
//! resolves to it, so a PNG or PDF never depends on the fonts of the machine that draws it
//! (a fresh CI machine may have none).

use anyhow::{anyhow, Result};
use resvg::tiny_skia;
use resvg::usvg;
use std::sync::{Arc, OnceLock};

/// A figure's file format (`--format`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Format {
    /// SVG, as drawn.
    #[default]
    Svg,
    /// PNG at twice the SVG's pixel size (e.g. 1800 × 1000 for a 900 × 500 figure).
    Png,
    /// PDF, vector, one page the SVG's size at 96 px per inch, text embedded.
    Pdf,
}

impl Format {
    /// The file name extension, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            Format::Svg => "svg",
            Format::Png => "png",
            Format::Pdf => "pdf",
        }
    }
}

/// PNG pixels per SVG pixel.
pub const PNG_SCALE: f32 = 2.0;

/// The one font the figures are set in.
const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
const FONT_FAMILY: &str = "DejaVu Sans";

/// The font database: the vendored font alone, under every generic family name.
fn fonts() -> Arc<usvg::fontdb::Database> {
    static DB: OnceLock<Arc<usvg::fontdb::Database>> = OnceLock::new();
    DB.get_or_init(|| {
        let mut db = usvg::fontdb::Database::new();
        db.load_font_data(FONT.to_vec());
        db.set_sans_serif_family(FONT_FAMILY);
        db.set_serif_family(FONT_FAMILY);
        db.set_monospace_family(FONT_FAMILY);
        db.set_cursive_family(FONT_FAMILY);
        db.set_fantasy_family(FONT_FAMILY);
        Arc::new(db)
    })
    .clone()
}

fn parse(svg: &str) -> Result<usvg::Tree> {
    let options = usvg::Options { font_family: FONT_FAMILY.into(), fontdb: fonts(), ..usvg::Options::default() };
    usvg::Tree::from_str(svg, &options).map_err(|e| anyhow!("cannot read the figure's SVG: {e}"))
}

/// The SVG document `svg` in `format`, as the bytes of the file.
pub fn encode(svg: String, format: Format) -> Result<Vec<u8>> {
    match format {
        Format::Svg => Ok(svg.into_bytes()),
        Format::Png => png(&svg),
        Format::Pdf => pdf(&svg),
    }
}

/// Renders `svg` on white at [`PNG_SCALE`] times its size.
fn png(svg: &str) -> Result<Vec<u8>> {
    let tree = parse(svg)?;
    let size = tree.size().to_int_size().scale_by(PNG_SCALE).ok_or_else(|| anyhow!("figure too large to render"))?;
    let mut pixmap = tiny_skia::Pixmap::new(size.width(), size.height())
        .ok_or_else(|| anyhow!("cannot allocate a {}×{} image", size.width(), size.height()))?;
    pixmap.fill(tiny_skia::Color::WHITE);
    resvg::render(&tree, tiny_skia::Transform::from_scale(PNG_SCALE, PNG_SCALE), &mut pixmap.as_mut());
    pixmap.encode_png().map_err(|e| anyhow!("cannot encode the PNG: {e}"))
}

/// Converts `svg` to a one-page PDF, the page the figure's size at 96 px per inch (the CSS
/// pixel: a 900 px wide figure is 9.375 in wide).
fn pdf(svg: &str) -> Result<Vec<u8>> {
    let tree = parse(svg)?;
    let page = svg2pdf::PageOptions { dpi: 96.0 };
    svg2pdf::to_pdf(&tree, svg2pdf::ConversionOptions::default(), page)
        .map_err(|e| anyhow!("cannot convert the figure to PDF: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    const SVG: &str = r##"<svg width="120" height="60" viewBox="0 0 120 60" xmlns="http://www.w3.org/2000/svg">
<rect x="0" y="0" width="120" height="60" fill="#FFFFFF"/>
<text x="10" y="40" font-family="sans-serif" font-size="24" fill="#000000">σ m</text>
</svg>"##;

    /// The text renders with the vendored font (dark pixels where the text is, none without
    /// it), at twice the size.
    #[test]
    fn png_text_renders_with_the_vendored_font() {
        let bytes = encode(SVG.into(), Format::Png).unwrap();
        let img = tiny_skia::Pixmap::decode_png(&bytes).unwrap();
        assert_eq!((img.width(), img.height()), (240, 120));
        let dark = img.pixels().iter().filter(|p| p.red() < 128).count();
        assert!(dark > 200, "text drawn: {dark} dark pixels");
        let blank = SVG.replace("σ m", "");
        let img = tiny_skia::Pixmap::decode_png(&encode(blank, Format::Png).unwrap()).unwrap();
        assert_eq!(img.pixels().iter().filter(|p| p.red() < 128).count(), 0);
    }

    /// The PDF is one page of the figure's size, with the font embedded.
    #[test]
    fn pdf_is_one_page_with_the_font() {
        let bytes = encode(SVG.into(), Format::Pdf).unwrap();
        assert!(bytes.starts_with(b"%PDF-"));
        let text = String::from_utf8_lossy(&bytes);
        assert!(text.trim_end().ends_with("%%EOF"));
        assert_eq!(text.matches("/Type /Page\n").count() + text.matches("/Type /Page ").count(), 1, "{text}");
        assert!(text.contains("DejaVu"), "font embedded");
        assert!(text.contains("/MediaBox [0 0 90 45]"), "120 × 60 px at 96 px/in: {text}");
    }

    #[test]
    fn bad_svg_is_an_error() {
        let e = encode("<svg".into(), Format::Png).unwrap_err();
        assert!(e.to_string().starts_with("cannot read the figure's SVG"), "{e}");
    }
}
