//! Figures for sacmrl: path diagrams (the paper's Fig. 7), training curves (Fig. 4) and bar
//! charts of collision counts (Figs. 6 and 8), written
//! as PNG or SVG with plotters.
//!
//! Design decisions:
//! - Plain data in, file out. The crate defines its own input structs ([`PathDiagram`],
//!   [`LineChart`], ...) and depends on no other sacmrl crate; the simulator and the CLI map
//!   their types into these. This keeps plotters out of the simulator's dependency tree.
//! - PNG and SVG share one drawing routine per figure, generic over the plotters backend, so the
//!   two formats always show the same thing.
//! - Text uses one TTF registered at run time through plotters' `ab_glyph` backend (no
//!   fontconfig): `$SACMRL_FONT`, else a short list of standard paths (see [`font`]). A missing
//!   font is an error naming every path tried, for SVG as well, because plotters measures text
//!   with the font to lay out ticks and legends. PNG text is rasterised by our own wrapper
//!   around plotters' bitmap backend (`bitmap_text`), since plotters 0.3.7 misplaces glyphs.
//! - Path diagrams keep an equal aspect ratio: the caller picks the width, the height follows
//!   from the area. Sizes of text and strokes are designed at 1000 px and scale with the width.
//! - Labels are placed greedily, clear of markers and of each other, on a translucent halo:
//!   vessel, goal, obstacle and event labels are always drawn; hull-marker time labels only
//!   where they fit.
//! - Invalid data (non-finite coordinates, an empty area, time going backwards) is an error, not
//!   something silently skipped.
//!
//! To look at the output: `cargo run -p sacmrl-render --example render_demo -- /tmp`.
//!
//! Non-goals: interactive or animated figures, styling options beyond what the paper's figures
//! need, and statistics beyond the moving-window smoothing used for reward curves.

mod bar_chart;
mod bitmap_text;
mod error;
pub mod font;
mod line_chart;
mod path_diagram;
mod style;

pub use bar_chart::{Bar, BarChart, BarSeries, write_bar_chart_png, write_bar_chart_svg};
pub use error::{FontLoadError, RenderError};
pub use font::ensure_font_registered;
pub use line_chart::{
    LineChart, Series, moving_average, moving_std_band, write_line_chart_png, write_line_chart_svg,
};
pub use path_diagram::{
    AreaRect, EventMark, MarkKind, ObstacleCircle, PathDiagram, TrackPoint, VesselTrack,
    write_path_diagram_png, write_path_diagram_svg,
};
