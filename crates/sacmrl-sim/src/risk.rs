//! Collision-risk measures for evaluation: DCPA/TCPA, relative bearing and the COLREGs
//! encounter class (`../shared/reference/colregs.md`, the common sector convention).

use serde::{Deserialize, Serialize};

use crate::units::{rad_to_deg, wrap_360_deg};

/// Position (x east, y north, m), compass heading and speed of one vessel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    pub x_m: f64,
    pub y_m: f64,
    pub heading_deg: f64,
    pub speed_mps: f64,
}

impl Kinematics {
    pub fn velocity_mps(&self) -> (f64, f64) {
        let (s, c) = self.heading_deg.to_radians().sin_cos();
        (self.speed_mps * s, self.speed_mps * c)
    }
}

/// Closest point of approach of two vessels on straight courses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Cpa {
    /// Time to the closest approach; negative when the vessels are already opening.
    pub tcpa_s: f64,
    /// Distance at the closest approach (at TCPA, even when TCPA is negative).
    pub dcpa_m: f64,
}

/// DCPA/TCPA from relative position p = p_other − p_own and relative velocity
/// v = v_other − v_own: TCPA = −(p·v)/|v|² (0 when |v| = 0), DCPA = |p + v·TCPA|.
#[inline]
pub fn cpa_relative(px: f64, py: f64, vx: f64, vy: f64) -> Cpa {
    let vv = vx * vx + vy * vy;
    let tcpa_s = if vv > 1e-12 {
        -(px * vx + py * vy) / vv
    } else {
        0.0
    };
    let (dx, dy) = (px + vx * tcpa_s, py + vy * tcpa_s);
    Cpa {
        tcpa_s,
        dcpa_m: (dx * dx + dy * dy).sqrt(),
    }
}

pub fn cpa(own: &Kinematics, other: &Kinematics) -> Cpa {
    let (vox, voy) = own.velocity_mps();
    let (vtx, vty) = other.velocity_mps();
    cpa_relative(
        other.x_m - own.x_m,
        other.y_m - own.y_m,
        vtx - vox,
        vty - voy,
    )
}

/// Relative bearing of `other` from `own`, clockwise from own heading, in [0, 360).
pub fn relative_bearing_deg(own: &Kinematics, other: &Kinematics) -> f64 {
    let bearing = rad_to_deg((other.x_m - own.x_m).atan2(other.y_m - own.y_m));
    wrap_360_deg(bearing - own.heading_deg)
}

/// The COLREGs situation of `own` with respect to `other`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EncounterClass {
    /// Rule 14: reciprocal courses; both alter to starboard.
    HeadOn,
    /// Rule 15: the other is on own starboard side; own ship gives way.
    CrossingGiveWay,
    /// Rule 15/17: the other is on own port side; own ship stands on.
    CrossingStandOn,
    /// Rule 13: own ship comes up from abaft the other's beam and is faster; own keeps clear.
    Overtaking,
    /// Rule 13 seen from the other side: own ship is being overtaken (stands on).
    BeingOvertaken,
    /// None of the above (e.g. diverging or parallel).
    NoEncounter,
}

/// Sector widths of the classification (degrees); defaults are the common convention of
/// `colregs.md`. Only Rule 13's 22.5° abaft the beam is fixed by the treaty.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColregsSectors {
    /// |β| ≤ this for head-on. Default 5°.
    pub head_on_bearing_deg: f64,
    /// C_T within 180° ± this for head-on. Default 5°.
    pub head_on_course_deg: f64,
    /// |C_T| ≤ this for overtaking. Default 67.5°.
    pub overtaking_course_deg: f64,
}

impl Default for ColregsSectors {
    fn default() -> Self {
        Self {
            head_on_bearing_deg: 5.0,
            head_on_course_deg: 5.0,
            overtaking_course_deg: 67.5,
        }
    }
}

/// Classifies the encounter of `own` with `other` by the sector table of `colregs.md`:
/// β = relative bearing own → other, C_T = other heading − own heading (both in [0, 360)).
pub fn classify_encounter(
    own: &Kinematics,
    other: &Kinematics,
    s: &ColregsSectors,
) -> EncounterClass {
    let beta = relative_bearing_deg(own, other);
    let ct = wrap_360_deg(other.heading_deg - own.heading_deg);
    let beta_signed = if beta > 180.0 { beta - 360.0 } else { beta };
    let ct_signed = if ct > 180.0 { ct - 360.0 } else { ct };
    if beta_signed.abs() <= s.head_on_bearing_deg && (ct - 180.0).abs() <= s.head_on_course_deg {
        return EncounterClass::HeadOn;
    }
    // Overtaking: own is abaft the other's beam (bearing other → own in [112.5, 247.5]),
    // nearly the same course, and faster.
    let beta_other = relative_bearing_deg(other, own);
    if (112.5..=247.5).contains(&beta_other)
        && ct_signed.abs() <= s.overtaking_course_deg
        && own.speed_mps > other.speed_mps
    {
        return EncounterClass::Overtaking;
    }
    if (112.5..=247.5).contains(&beta)
        && ct_signed.abs() <= s.overtaking_course_deg
        && other.speed_mps > own.speed_mps
    {
        return EncounterClass::BeingOvertaken;
    }
    let crossing_lo = s.head_on_bearing_deg;
    if (crossing_lo..=112.5).contains(&beta) && (180.0 + s.head_on_course_deg..=292.5).contains(&ct)
    {
        return EncounterClass::CrossingGiveWay;
    }
    if (247.5..=360.0 - crossing_lo).contains(&beta)
        && (67.5..=180.0 - s.head_on_course_deg).contains(&ct)
    {
        return EncounterClass::CrossingStandOn;
    }
    EncounterClass::NoEncounter
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k(x: f64, y: f64, h: f64, u: f64) -> Kinematics {
        Kinematics {
            x_m: x,
            y_m: y,
            heading_deg: h,
            speed_mps: u,
        }
    }

    /// Own at origin heading north at 5 m/s; other 1000 m east heading west at 5 m/s.
    /// p = (1000, 0), v = (−5, 0) − (0, 5) = (−5, −5); p·v = −5000, |v|² = 50 → TCPA = 100 s;
    /// p + v·100 = (500, −500) → DCPA = 707.107 m.
    #[test]
    fn dcpa_tcpa_hand_case() {
        let c = cpa(&k(0.0, 0.0, 0.0, 5.0), &k(1000.0, 0.0, 270.0, 5.0));
        assert!((c.tcpa_s - 100.0).abs() < 1e-9, "{c:?}");
        assert!((c.dcpa_m - 707.10678).abs() < 1e-4, "{c:?}");
    }

    /// Collision course: other 1000 m east, 1000 m north heading west at 5 m/s, own north at 5.
    /// Both reach (0, 1000) at t = 200 s: DCPA = 0, TCPA = 200.
    #[test]
    fn collision_course_has_zero_dcpa() {
        let c = cpa(&k(0.0, 0.0, 0.0, 5.0), &k(1000.0, 1000.0, 270.0, 5.0));
        assert!((c.tcpa_s - 200.0).abs() < 1e-9 && c.dcpa_m < 1e-9, "{c:?}");
    }

    #[test]
    fn opening_vessels_have_negative_tcpa_and_equal_speeds_none() {
        let c = cpa(&k(0.0, 0.0, 0.0, 5.0), &k(0.0, -100.0, 180.0, 5.0));
        assert!(c.tcpa_s < 0.0);
        let same = cpa(&k(0.0, 0.0, 0.0, 5.0), &k(300.0, 400.0, 0.0, 5.0));
        assert_eq!(same.tcpa_s, 0.0);
        assert!((same.dcpa_m - 500.0).abs() < 1e-9);
    }

    #[test]
    fn colregs_classes_on_hand_made_encounters() {
        let s = ColregsSectors::default();
        let own = k(0.0, 0.0, 0.0, 6.0);
        // Dead ahead, reciprocal course.
        assert_eq!(
            classify_encounter(&own, &k(0.0, 2000.0, 180.0, 6.0), &s),
            EncounterClass::HeadOn
        );
        // On the starboard bow heading west: crossing, own gives way.
        assert_eq!(
            classify_encounter(&own, &k(1500.0, 1500.0, 270.0, 6.0), &s),
            EncounterClass::CrossingGiveWay
        );
        // On the port bow heading east: crossing, own stands on.
        assert_eq!(
            classify_encounter(&own, &k(-1500.0, 1500.0, 90.0, 6.0), &s),
            EncounterClass::CrossingStandOn
        );
        // Slower ship ahead on the same course: own overtakes.
        assert_eq!(
            classify_encounter(&own, &k(0.0, 1000.0, 5.0, 3.0), &s),
            EncounterClass::Overtaking
        );
        // Faster ship astern on the same course: own is being overtaken.
        assert_eq!(
            classify_encounter(&own, &k(50.0, -1000.0, 0.0, 9.0), &s),
            EncounterClass::BeingOvertaken
        );
        // Diverging: other astern on the port quarter heading away.
        assert_eq!(
            classify_encounter(&own, &k(-1000.0, -1000.0, 225.0, 6.0), &s),
            EncounterClass::NoEncounter
        );
        // Each side of a crossing sees the other role.
        let give = k(0.0, 0.0, 0.0, 6.0);
        let stand = k(1500.0, 1500.0, 270.0, 6.0);
        assert_eq!(
            classify_encounter(&stand, &give, &s),
            EncounterClass::CrossingStandOn
        );
    }

    #[test]
    fn relative_bearing_is_clockwise_from_heading() {
        let own = k(0.0, 0.0, 90.0, 5.0); // heading east
        assert!((relative_bearing_deg(&own, &k(0.0, -100.0, 0.0, 1.0)) - 90.0).abs() < 1e-9); // south = starboard beam
        assert!((relative_bearing_deg(&own, &k(0.0, 100.0, 0.0, 1.0)) - 270.0).abs() < 1e-9);
    }
}
