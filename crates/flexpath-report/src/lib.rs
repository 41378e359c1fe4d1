//! # flexpath-report
//!
//! Figures for flexpath, as PNG and SVG, drawn with plotters and an embedded DejaVu Sans
//! font (no system fonts needed): the feasibility maps of the paper's Figs. 3 and 4.

pub mod force;
pub mod html;
pub mod map;
pub mod overview;
pub mod run;
pub mod view;

use std::path::PathBuf;
use std::sync::Once;

/// Why a figure could not be written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The output file or directory could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The plotting library failed.
    #[error("cannot draw {path}: {message}")]
    Draw {
        /// The file.
        path: PathBuf,
        /// The plotting library's message.
        message: String,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

static FONT: Once = Once::new();

/// Registers the embedded font under the family name plotters uses by default.
pub(crate) fn ensure_font() {
    FONT.call_once(|| {
        // The embedded DejaVu Sans is a valid TrueType font; a failure would only lose text.
        let _ = plotters::style::register_font(
            "sans-serif",
            plotters::style::FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}
