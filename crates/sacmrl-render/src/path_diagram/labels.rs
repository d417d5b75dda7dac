//! Labels that do not overlap: each one placed at the first free spot around its anchor.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};

use crate::style::{anchor_away, anchored, px};

/// A label waiting for a place: candidate pixel offsets from its anchor point, best first.
pub(super) struct PendingLabel {
    pub(super) text: String,
    pub(super) at: (i32, i32),
    pub(super) candidates: Vec<(f64, f64)>,
    pub(super) style: TextStyle<'static>,
    /// Required labels go at their first candidate when every candidate collides; optional
    /// ones (time labels) are then left out.
    pub(super) required: bool,
}

/// An axis-aligned pixel rectangle, edges inclusive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct PixelBox {
    pub(super) left: i32,
    pub(super) top: i32,
    pub(super) right: i32,
    pub(super) bottom: i32,
}

impl PixelBox {
    pub(super) fn around(centre: (i32, i32), half_px: i32) -> Self {
        Self {
            left: centre.0 - half_px,
            top: centre.1 - half_px,
            right: centre.0 + half_px,
            bottom: centre.1 + half_px,
        }
    }

    pub(super) fn overlaps(&self, other: &PixelBox) -> bool {
        self.left <= other.right
            && other.left <= self.right
            && self.top <= other.bottom
            && other.top <= self.bottom
    }

    fn inside(&self, outer: &PixelBox) -> bool {
        self.left >= outer.left
            && self.right <= outer.right
            && self.top >= outer.top
            && self.bottom <= outer.bottom
    }
}

/// The preferred offset, then the same distance turned by ±45°, ±90°, ±135° and 180°.
pub(super) fn directions_around(preferred: (f64, f64)) -> Vec<(f64, f64)> {
    [0.0f64, 45.0, -45.0, 90.0, -90.0, 135.0, -135.0, 180.0]
        .iter()
        .map(|turn_deg| {
            let (sin, cos) = turn_deg.to_radians().sin_cos();
            (
                preferred.0 * cos - preferred.1 * sin,
                preferred.0 * sin + preferred.1 * cos,
            )
        })
        .collect()
}

/// Where a label of `size` goes for one candidate offset: its anchor, text position and the
/// box its halo covers.
pub(super) fn label_placement(
    at: (i32, i32),
    offset: (f64, f64),
    size: (u32, u32),
    pad_px: i32,
) -> (HPos, VPos, (i32, i32), PixelBox) {
    let (h, v) = if offset == (0.0, 0.0) {
        (HPos::Center, VPos::Center)
    } else {
        anchor_away(offset.0, offset.1)
    };
    let pos = (
        at.0 + offset.0.round() as i32,
        at.1 + offset.1.round() as i32,
    );
    let (w, ht) = (size.0 as i32, size.1 as i32);
    let left = match h {
        HPos::Left => pos.0,
        HPos::Center => pos.0 - w / 2,
        HPos::Right => pos.0 - w,
    };
    let top = match v {
        VPos::Top => pos.1,
        VPos::Center => pos.1 - ht / 2,
        VPos::Bottom => pos.1 - ht,
    };
    let halo = PixelBox {
        left: left - pad_px,
        top: top - pad_px / 2,
        right: left + w + pad_px,
        bottom: top + ht + pad_px / 2,
    };
    (h, v, pos, halo)
}

/// Draws each label at its first candidate that stays inside the plot and clear of everything
/// placed so far, on a translucent white halo so it stays legible over tracks and grid lines.
pub(super) fn place_and_draw_labels<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    labels: impl IntoIterator<Item = PendingLabel>,
    plot_box: PixelBox,
    occupied: &mut Vec<PixelBox>,
    s: f64,
) -> DrawResult<(), DB> {
    let pad_px = px(2.0, s);
    for label in labels {
        let size = root.estimate_text_size(&label.text, &label.style)?;
        let placements = label
            .candidates
            .iter()
            .map(|&offset| label_placement(label.at, offset, size, pad_px));
        let free = placements.clone().find(|(_, _, _, halo)| {
            halo.inside(&plot_box) && !occupied.iter().any(|o| o.overlaps(halo))
        });
        let chosen = match free {
            Some(placement) => placement,
            None if label.required => match placements.clone().next() {
                Some(placement) => placement,
                None => continue,
            },
            None => continue,
        };
        let (h, v, pos, halo) = chosen;
        occupied.push(halo);
        root.draw(&Rectangle::new(
            [(halo.left, halo.top), (halo.right, halo.bottom)],
            WHITE.mix(0.72).filled(),
        ))?;
        root.draw(&Text::new(label.text, pos, anchored(label.style, h, v)))?;
    }
    Ok(())
}
