//! # flexpath-report
//!
//! Figures for flexpath, as PNG and SVG, drawn with plotters and an embedded DejaVu Sans
//! font (no system fonts needed): the feasibility maps of the paper's Figs. 3 and 4.

/// Draws one figure twice, as `DIR/NAME.png` and `DIR/NAME.svg` (`$draw` takes the drawing
/// area of either backend), and pushes both paths to `$files`; returns from the enclosing
/// function with [`Error::Draw`] on failure.
macro_rules! png_and_svg {
    ($files:expr, $dir:expr, $name:expr, $size:expr, $draw:expr) => {{
        use plotters::prelude::{BitMapBackend, IntoDrawingArea, SVGBackend};
        let png = $dir.join(format!("{}.png", $name));
        $draw(BitMapBackend::new(&png, $size).into_drawing_area()).map_err(|e| {
            $crate::Error::Draw {
                path: png.clone(),
                message: format!("{e:?}"),
            }
        })?;
        let svg = $dir.join(format!("{}.svg", $name));
        $draw(SVGBackend::new(&svg, $size).into_drawing_area()).map_err(|e| {
            $crate::Error::Draw {
                path: svg.clone(),
                message: format!("{e:?}"),
            }
        })?;
        $files.push(png);
        $files.push(svg);
    }};
}

pub mod force;
pub mod html;
pub mod map;
pub mod mcap;
pub mod overview;
pub mod rows;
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
    /// A run could not be set up (the message names the option).
    #[error(transparent)]
    Setup(#[from] flexpath_rt::setup::SetupError),
    /// The plotting library failed.
    #[error("cannot draw {path}: {message}")]
    Draw {
        /// The file.
        path: PathBuf,
        /// The plotting library's message.
        message: String,
    },
    /// The MCAP writer failed.
    #[error("cannot write the MCAP file {path}: {message}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The writer's message.
        message: String,
    },
    /// A run's log could not be read back from the temporary file it was spilled to
    /// ([`rows::Spill`]).
    #[error("cannot read back the run's log from its temporary file: {0}")]
    Spill(std::io::Error),
    /// An input (a run's log) cannot be read: the message names the line and the column.
    #[error("{path}: {message}")]
    Input {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl From<std::convert::Infallible> for Error {
    fn from(never: std::convert::Infallible) -> Self {
        match never {}
    }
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
