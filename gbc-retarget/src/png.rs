//! What the crate's PNG plots share: the font and writing without leaving half a file.

use std::path::Path;

/// Monospace: plotters clips glyphs with a negative left bearing (the `j` of DejaVu Sans).
pub(crate) const FONT: &str = "monospace";

pub type PlotResult<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// Runs `draw` on a temporary file beside `path` (`NAME.partial.png`), then renames it to
/// `path`: never half a PNG.
pub(crate) fn write_atomically(
    path: &Path,
    draw: impl FnOnce(&Path) -> PlotResult<()>,
) -> PlotResult<()> {
    let tmp = path.with_extension("partial.png");
    draw(&tmp)?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}
