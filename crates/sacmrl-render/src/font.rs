//! Finding, loading and registering the one TTF font that all figure text uses.
//!
//! plotters is built with its `ab_glyph` font backend (no fontconfig, no system font crate), so a
//! font file must be registered at run time. Both PNG and SVG need it: plotters measures text to
//! lay out tick labels and legends even when the SVG itself only names the font family.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::style::FontStyle;

use crate::error::{FontLoadError, RenderError};

/// Environment variable naming a .ttf file; when set (and non-empty) it is the only place looked at.
pub const FONT_ENV_VAR: &str = "SACMRL_FONT";

/// Family name every text style in this crate asks for; the loaded font is registered under it.
pub(crate) const FONT_FAMILY: &str = "sans-serif";

/// Standard locations of a plain sans-serif TTF on common Linux distributions and macOS.
pub const STANDARD_FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/System/Library/Fonts/Supplemental/Arial.ttf",
];

/// The font file used and its bytes, leaked once because plotters keeps `FontRef<'static>` in a
/// global table for the rest of the process.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LoadedFont {
    pub(crate) path: &'static Path,
    pub(crate) bytes: &'static [u8],
}

static REGISTERED_FONT: OnceLock<Result<LoadedFont, FontLoadError>> = OnceLock::new();

/// Loads and registers the figure font on first use and returns the file it came from.
///
/// The outcome (success or failure) is decided once per process: `SACMRL_FONT` is read on the
/// first call only.
pub fn ensure_font_registered() -> Result<&'static Path, RenderError> {
    Ok(loaded_font()?.path)
}

pub(crate) fn loaded_font() -> Result<LoadedFont, RenderError> {
    let outcome = REGISTERED_FONT.get_or_init(|| {
        let env_value = std::env::var_os(FONT_ENV_VAR);
        let candidates: Vec<PathBuf> = STANDARD_FONT_PATHS.iter().map(PathBuf::from).collect();
        let (path, bytes) = locate_font(env_value, &candidates)?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font(FONT_FAMILY, FontStyle::Normal, bytes)
            .map_err(|_| FontLoadError::Invalid { path: path.clone() })?;
        let path: &'static Path = Box::leak(path.into_boxed_path());
        Ok(LoadedFont { path, bytes })
    });
    match outcome {
        Ok(font) => Ok(*font),
        Err(error) => Err(error.clone().into()),
    }
}

/// Picks the font file: the environment value when set and non-empty (an unreadable one is an
/// error, not a reason to look elsewhere), otherwise the first candidate that exists.
fn locate_font(
    env_value: Option<OsString>,
    candidates: &[PathBuf],
) -> Result<(PathBuf, Vec<u8>), FontLoadError> {
    if let Some(value) = env_value.filter(|v| !v.is_empty()) {
        let path = PathBuf::from(value);
        return match std::fs::read(&path) {
            Ok(bytes) => Ok((path, bytes)),
            Err(error) => Err(FontLoadError::EnvFontUnreadable {
                path,
                reason: error.to_string(),
            }),
        };
    }
    for path in candidates {
        if !path.is_file() {
            continue;
        }
        return match std::fs::read(path) {
            Ok(bytes) => Ok((path.clone(), bytes)),
            Err(error) => Err(FontLoadError::Unreadable {
                path: path.clone(),
                reason: error.to_string(),
            }),
        };
    }
    let mut tried = vec![PathBuf::from(format!("${FONT_ENV_VAR} (unset)"))];
    tried.extend(candidates.iter().cloned());
    Err(FontLoadError::NotFound { tried })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_font_that_does_not_exist_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nope.ttf");
        let existing = dir.path().join("other.ttf");
        std::fs::write(&existing, b"bytes").unwrap();
        let error = locate_font(Some(missing.clone().into_os_string()), &[existing]).unwrap_err();
        assert!(
            matches!(&error, FontLoadError::EnvFontUnreadable { path, .. } if *path == missing)
        );
        assert!(error.to_string().contains("nope.ttf"), "{error}");
    }

    #[test]
    fn empty_env_value_falls_through_to_the_first_existing_candidate() {
        let dir = tempfile::tempdir().unwrap();
        let absent = dir.path().join("absent.ttf");
        let present = dir.path().join("present.ttf");
        std::fs::write(&present, b"font bytes").unwrap();
        let (path, bytes) = locate_font(Some(OsString::new()), &[absent, present.clone()]).unwrap();
        assert_eq!(path, present);
        assert_eq!(bytes, b"font bytes");
    }

    #[test]
    fn no_font_anywhere_lists_every_path_tried() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.ttf");
        let b = dir.path().join("b.ttf");
        let error = locate_font(None, &[a.clone(), b.clone()]).unwrap_err();
        let message = error.to_string();
        assert!(message.contains("SACMRL_FONT"), "{message}");
        assert!(message.contains(&a.display().to_string()), "{message}");
        assert!(message.contains(&b.display().to_string()), "{message}");
    }

    #[test]
    fn installed_font_registers() {
        // The project's setup script installs fonts-dejavu-core; this fails when it is missing.
        let path = ensure_font_registered().unwrap();
        assert!(path.is_file());
    }
}
