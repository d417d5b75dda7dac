//! The crate's error type and the output-path check shared by every figure writer.

use std::path::{Path, PathBuf};

/// Everything that can go wrong while rendering a figure to a file.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// No usable font could be loaded; text cannot be laid out without one.
    #[error(transparent)]
    Font(#[from] FontLoadError),
    /// The directory the figure should be written into does not exist.
    #[error("cannot write `{}`: output directory `{}` does not exist", .path.display(), .dir.display())]
    OutputDirMissing { path: PathBuf, dir: PathBuf },
    /// The figure's data cannot be drawn (non-finite coordinates, empty area, bad interval, ...).
    #[error("invalid {figure}: {reason}")]
    InvalidInput {
        figure: &'static str,
        reason: String,
    },
    /// The requested image size is outside what the layout supports.
    #[error("{what} {value_px} px is outside the supported range {min_px}..={max_px} px")]
    ImageSize {
        what: &'static str,
        value_px: u32,
        min_px: u32,
        max_px: u32,
    },
    /// Measuring a label's size with the loaded font failed.
    #[error("measuring the text `{text}` failed: {message}")]
    TextLayout { text: String, message: String },
    /// plotters failed while drawing or while encoding/writing the file.
    #[error("drawing `{}` failed: {message}", .path.display())]
    Draw { path: PathBuf, message: String },
}

/// Why the font needed for text layout could not be loaded. `Clone` because the outcome of the
/// one-time font lookup is cached and handed to every later caller.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FontLoadError {
    #[error(
        "no TTF font found for figure text; tried {}; install fonts-dejavu-core or set SACMRL_FONT to a .ttf file",
        display_paths(.tried)
    )]
    NotFound { tried: Vec<PathBuf> },
    #[error("SACMRL_FONT is `{}` but it cannot be read: {reason}", .path.display())]
    EnvFontUnreadable { path: PathBuf, reason: String },
    #[error("font file `{}` could not be read: {reason}", .path.display())]
    Unreadable { path: PathBuf, reason: String },
    #[error("font file `{}` is not a valid TrueType/OpenType font", .path.display())]
    Invalid { path: PathBuf },
}

fn display_paths(paths: &[PathBuf]) -> String {
    let shown: Vec<String> = paths.iter().map(|p| format!("`{}`", p.display())).collect();
    shown.join(", ")
}

/// Fails early, with the path in the message, when the file's directory is missing; plotters
/// would only report a bare io error after all the drawing work.
pub(crate) fn check_output_dir(path: &Path) -> Result<(), RenderError> {
    let dir = match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir,
        // A bare file name goes into the current directory, which exists.
        _ => return Ok(()),
    };
    if dir.is_dir() {
        Ok(())
    } else {
        Err(RenderError::OutputDirMissing {
            path: path.to_path_buf(),
            dir: dir.to_path_buf(),
        })
    }
}

/// Wraps a plotters error (whose type depends on the backend) with the file it concerns.
pub(crate) fn draw_error(path: &Path, error: impl std::fmt::Display) -> RenderError {
    RenderError::Draw {
        path: path.to_path_buf(),
        message: error.to_string(),
    }
}
