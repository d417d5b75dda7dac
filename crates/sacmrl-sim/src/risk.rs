//! Collision-risk measures: DCPA/TCPA, relative bearing and the COLREGs encounter class of
//! Rules 13–15 (International Regulations for Preventing Collisions at Sea, IMO 1972), which
//! is given only where a risk of collision exists by DCPA/TCPA thresholds.

use serde::{Deserialize, Serialize};

use crate::units::{bearing_rad, rad_to_deg, wrap_360_deg, wrap_pi};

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
    /// Rule 14: reciprocal or nearly reciprocal courses, each ahead of the other; both alter to
    /// starboard and pass port to port.
    HeadOn,
    /// Rule 15: crossing with the other on own starboard side; own ship gives way and avoids
    /// crossing ahead of the other.
    CrossingGiveWay,
    /// Rule 15/17: crossing with the other on own port side; own ship stands on.
    CrossingStandOn,
    /// Rule 13: own ship comes up from more than 22.5° abaft the other's beam; own keeps clear.
    Overtaking,
    /// Rule 13 seen from the other side: own ship is being overtaken (stands on).
    BeingOvertaken,
    /// No risk of collision by the DCPA/TCPA thresholds (opening, passing clear, or too far off
    /// in time).
    NoEncounter,
}

impl EncounterClass {
    /// The classes in which own ship must keep out of the way (Rules 13, 14, 15, 16).
    pub fn gives_way(self) -> bool {
        matches!(
            self,
            Self::HeadOn | Self::CrossingGiveWay | Self::Overtaking
        )
    }

    /// The classes in which own ship stands on (Rule 17).
    pub fn stands_on(self) -> bool {
        matches!(self, Self::CrossingStandOn | Self::BeingOvertaken)
    }

    /// The class the other vessel sees (give-way ↔ stand-on, overtaking ↔ being overtaken).
    pub fn seen_by_other(self) -> Self {
        match self {
            Self::HeadOn => Self::HeadOn,
            Self::CrossingGiveWay => Self::CrossingStandOn,
            Self::CrossingStandOn => Self::CrossingGiveWay,
            Self::Overtaking => Self::BeingOvertaken,
            Self::BeingOvertaken => Self::Overtaking,
            Self::NoEncounter => Self::NoEncounter,
        }
    }
}

/// Thresholds of the classification. Rule 13's 22.5° abaft the beam is fixed by the treaty
/// and not a parameter; the head-on widths and the risk thresholds are conventions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColregsThresholds {
    /// Head-on: each vessel sees the other within ± this of dead ahead (Rule 14(b), "ahead or
    /// nearly ahead"). Default 6°.
    pub head_on_bearing_deg: f64,
    /// Head-on: the other's course within ± this of the reciprocal of own course (Rule 14(a),
    /// "reciprocal or nearly reciprocal"). Default 10°.
    pub head_on_course_deg: f64,
    /// Risk of collision exists only when the DCPA is at most this. Default 926 m (0.5 NM).
    pub risk_dcpa_m: f64,
    /// ... and the closest approach lies ahead in time, within this. Default 1800 s (30 min).
    pub risk_tcpa_s: f64,
}

impl Default for ColregsThresholds {
    fn default() -> Self {
        Self {
            head_on_bearing_deg: 6.0,
            head_on_course_deg: 10.0,
            risk_dcpa_m: 926.0,
            risk_tcpa_s: 1800.0,
        }
    }
}

/// Bearing more than 22.5° abaft the beam (Rule 13): in (112.5°, 247.5°) from the bow.
const ABAFT_BEAM_LO_DEG: f64 = 112.5;
const ABAFT_BEAM_HI_DEG: f64 = 247.5;

/// Classifies the encounter of `own` with `other` by Rules 13–15 (see [`classify_geometry`]).
pub fn classify_encounter(
    own: &Kinematics,
    other: &Kinematics,
    t: &ColregsThresholds,
) -> EncounterClass {
    classify_geometry(
        relative_bearing_deg(own, other),
        relative_bearing_deg(other, own),
        other.heading_deg - own.heading_deg,
        cpa(own, other),
        t,
    )
}

/// The angles [`classify_geometry`] takes, from the other vessel's position relative to own ship
/// (`dx_m` east, `dy_m` north) and both compass headings (rad): the relative bearing own → other,
/// the relative bearing other → own (both clockwise from the bow, in (−180°, 180°]) and the
/// course difference other − own, in degrees.
pub fn relative_geometry_deg(
    dx_m: f64,
    dy_m: f64,
    own_heading_rad: f64,
    other_heading_rad: f64,
) -> (f64, f64, f64) {
    let bearing = bearing_rad(dx_m, dy_m);
    (
        rad_to_deg(wrap_pi(bearing - own_heading_rad)),
        rad_to_deg(wrap_pi(bearing + std::f64::consts::PI - other_heading_rad)),
        rad_to_deg(wrap_pi(other_heading_rad - own_heading_rad)),
    )
}

/// The classification from the geometry: `bearing_own_deg` = relative bearing own → other and
/// `bearing_other_deg` = relative bearing other → own (clockwise from each bow, any range of
/// degrees), `course_difference_deg` = other's course − own course, and the CPA of the pair.
///
/// 1. No risk of collision (TCPA ≤ 0, TCPA > `risk_tcpa_s` or DCPA > `risk_dcpa_m`):
///    no encounter.
/// 2. Rule 13: own ship more than 22.5° abaft the other's beam (bearing other → own strictly
///    inside (112.5°, 247.5°)) is overtaking; the other abaft own beam is overtaking own ship.
///    With the vessels closing (TCPA > 0) at most one of the two holds.
/// 3. Rule 14: each sees the other within ± `head_on_bearing_deg` of dead ahead and the courses
///    are within ± `head_on_course_deg` of reciprocal: head-on. (Both bearings, so that the
///    class is the same seen from either vessel.)
/// 4. Rule 15, crossing: the vessel that has the other on her starboard side (bearing in
///    (0°, 180°)) gives way, the other stands on. When both have each other on the same side
///    (both to starboard, e.g. one coming up from just less than 22.5° abaft the other's
///    beam, or both to port), the one that has the other nearer her bow gives way: she is the
///    one that approaches the other's side, and it keeps the two roles complementary. An
///    exact tie keeps the literal rule (both to starboard: both give way; both to port or
///    dead ahead: both stand on).
pub fn classify_geometry(
    bearing_own_deg: f64,
    bearing_other_deg: f64,
    course_difference_deg: f64,
    cpa: Cpa,
    t: &ColregsThresholds,
) -> EncounterClass {
    // Written so that NaN inputs give no encounter.
    let at_risk = cpa.tcpa_s > 0.0 && cpa.tcpa_s <= t.risk_tcpa_s && cpa.dcpa_m <= t.risk_dcpa_m;
    if !at_risk {
        return EncounterClass::NoEncounter;
    }
    let beta_own = wrap_360_deg(bearing_own_deg);
    let beta_other = wrap_360_deg(bearing_other_deg);
    let abaft = |b: f64| b > ABAFT_BEAM_LO_DEG && b < ABAFT_BEAM_HI_DEG;
    if abaft(beta_other) {
        return EncounterClass::Overtaking;
    }
    if abaft(beta_own) {
        return EncounterClass::BeingOvertaken;
    }
    let signed = |b: f64| if b > 180.0 { b - 360.0 } else { b };
    let (s_own, s_other) = (signed(beta_own), signed(beta_other));
    // How far the courses are from reciprocal: 180° − |course difference in (−180°, 180°]|.
    let reciprocal_error = 180.0 - signed(wrap_360_deg(course_difference_deg)).abs();
    if s_own.abs() <= t.head_on_bearing_deg
        && s_other.abs() <= t.head_on_bearing_deg
        && reciprocal_error <= t.head_on_course_deg
    {
        return EncounterClass::HeadOn;
    }
    let starboard = |s: f64| s > 0.0 && s < 180.0;
    match (starboard(s_own), starboard(s_other)) {
        (true, false) => EncounterClass::CrossingGiveWay,
        (false, true) => EncounterClass::CrossingStandOn,
        (true, true) => {
            if s_own <= s_other {
                EncounterClass::CrossingGiveWay
            } else {
                EncounterClass::CrossingStandOn
            }
        }
        (false, false) => {
            if s_own.abs() < s_other.abs() {
                EncounterClass::CrossingGiveWay
            } else {
                EncounterClass::CrossingStandOn
            }
        }
    }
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
        let t = ColregsThresholds::default();
        let own = k(0.0, 0.0, 0.0, 6.0);
        // Dead ahead, reciprocal course: p = (0, 2000), v = (0, −12): TCPA 166.7 s, DCPA 0.
        assert_eq!(
            classify_encounter(&own, &k(0.0, 2000.0, 180.0, 6.0), &t),
            EncounterClass::HeadOn
        );
        // On the starboard bow heading west: p = (1500, 1500), v = (−6, −6): TCPA 250 s,
        // DCPA 0; own sees it at 45° (starboard), it sees own at 225° − 270° = −45° (port).
        assert_eq!(
            classify_encounter(&own, &k(1500.0, 1500.0, 270.0, 6.0), &t),
            EncounterClass::CrossingGiveWay
        );
        // On the port bow heading east: the mirror image, own stands on.
        assert_eq!(
            classify_encounter(&own, &k(-1500.0, 1500.0, 90.0, 6.0), &t),
            EncounterClass::CrossingStandOn
        );
        // Slower ship 1 km ahead on nearly the same course: own is at 180° − 5° = 175° from its
        // bow (abaft its beam); v = (0.26, −3.01): TCPA 330 s, DCPA 86 m.
        assert_eq!(
            classify_encounter(&own, &k(0.0, 1000.0, 5.0, 3.0), &t),
            EncounterClass::Overtaking
        );
        // Faster ship 1 km astern on the same course: own is being overtaken.
        assert_eq!(
            classify_encounter(&own, &k(50.0, -1000.0, 0.0, 9.0), &t),
            EncounterClass::BeingOvertaken
        );
        // Diverging: other astern on the port quarter heading away (TCPA < 0).
        assert_eq!(
            classify_encounter(&own, &k(-1000.0, -1000.0, 225.0, 6.0), &t),
            EncounterClass::NoEncounter
        );
        // Each side of a crossing sees the other role.
        let give = k(0.0, 0.0, 0.0, 6.0);
        let stand = k(1500.0, 1500.0, 270.0, 6.0);
        assert_eq!(
            classify_encounter(&stand, &give, &t),
            EncounterClass::CrossingStandOn
        );
    }

    /// A 45° crossing at DCPA 0, both at 6 m/s, meeting at C = (0, 3000) after 500 s. The other
    /// steers 315° (crossing from starboard) and starts at C − 3000·(sin 315°, cos 315°) =
    /// (2121.3, 878.7): own sees it at atan2(2121.3, 878.7) = 67.5° (starboard) and it sees own
    /// at 247.5° − 315° = −67.5° (port). Own gives way, the other stands on; the mirror image
    /// (steering 45° from port) swaps the roles. The old sector table (course difference
    /// outside [185°, 292.5°]) called this no encounter.
    #[test]
    fn crossing_at_45_degrees_and_zero_dcpa_is_a_crossing() {
        let t = ColregsThresholds::default();
        let own = k(0.0, 0.0, 0.0, 6.0);
        let h = std::f64::consts::FRAC_1_SQRT_2 * 3000.0;
        let starboard = k(h, 3000.0 - h, 315.0, 6.0);
        let c = cpa(&own, &starboard);
        assert!((c.tcpa_s - 500.0).abs() < 1e-9 && c.dcpa_m < 1e-6, "{c:?}");
        assert!((relative_bearing_deg(&own, &starboard) - 67.5).abs() < 1e-9);
        assert!((relative_bearing_deg(&starboard, &own) - 292.5).abs() < 1e-9);
        assert_eq!(
            classify_encounter(&own, &starboard, &t),
            EncounterClass::CrossingGiveWay
        );
        assert_eq!(
            classify_encounter(&starboard, &own, &t),
            EncounterClass::CrossingStandOn
        );
        let port = k(-h, 3000.0 - h, 45.0, 6.0);
        assert_eq!(
            classify_encounter(&own, &port, &t),
            EncounterClass::CrossingStandOn
        );
        assert_eq!(
            classify_encounter(&port, &own, &t),
            EncounterClass::CrossingGiveWay
        );
        // The same geometry without a risk of collision is no encounter: the other started
        // 2 km farther along its course crosses well ahead (p = (707, 2293), v = (−4.24, −1.76):
        // TCPA 333 s, DCPA |(−707, 1707)| = 1848 m > 926 m); and with the risk horizon
        // shortened below the TCPA of 500 s nothing is classified.
        let far = k(
            h - 2000.0 * h / 3000.0,
            3000.0 - h + 2000.0 * h / 3000.0,
            315.0,
            6.0,
        );
        assert!(cpa(&own, &far).dcpa_m > 926.0, "{:?}", cpa(&own, &far));
        assert_eq!(
            classify_encounter(&own, &far, &t),
            EncounterClass::NoEncounter
        );
        let short = ColregsThresholds {
            risk_tcpa_s: 400.0,
            ..t
        };
        assert_eq!(
            classify_encounter(&own, &starboard, &short),
            EncounterClass::NoEncounter
        );
    }

    /// Own ship (6 m/s) comes up with a ship heading north at 3 m/s from a bearing of 113° or
    /// 112° from that ship's bow (23° or 22° abaft her starboard beam), 1 km off, on a collision
    /// course: it reaches C = (0, 3T) when she does, |C − P| = 6T with
    /// P = 1000·(sin β, cos β), i.e. 27T² + 6000·cos β·T − 10⁶ = 0 (hand-solved: T ≈ 240.7 s at
    /// 113°). More than 22.5° abaft the beam is overtaking (Rule 13); less is a crossing in
    /// which own ship has the other on her port side and stands on, and the other (who has own
    /// ship on her starboard side, forward of the overtaking sector) gives way.
    #[test]
    fn overtaking_starts_22_5_degrees_abaft_the_beam() {
        let t = ColregsThresholds::default();
        let target = k(0.0, 0.0, 0.0, 3.0);
        let own_at = |bearing_deg: f64| {
            let (s, c) = bearing_deg.to_radians().sin_cos();
            let p = (1000.0 * s, 1000.0 * c);
            let b = 6000.0 * c;
            let time = (-b + (b * b + 4.0 * 27.0 * 1e6).sqrt()) / (2.0 * 27.0);
            let heading = rad_to_deg((0.0 - p.0).atan2(3.0 * time - p.1));
            (k(p.0, p.1, heading, 6.0), time)
        };
        let (over, time) = own_at(113.0);
        assert!((time - 240.7).abs() < 0.1, "{time}");
        let c = cpa(&over, &target);
        assert!(c.dcpa_m < 1e-6 && (c.tcpa_s - time).abs() < 1e-6, "{c:?}");
        assert!((relative_bearing_deg(&target, &over) - 113.0).abs() < 1e-9);
        assert_eq!(
            classify_encounter(&over, &target, &t),
            EncounterClass::Overtaking
        );
        assert_eq!(
            classify_encounter(&target, &over, &t),
            EncounterClass::BeingOvertaken
        );
        let (crossing, _) = own_at(112.0);
        assert!(cpa(&crossing, &target).dcpa_m < 1e-6);
        assert_eq!(
            classify_encounter(&crossing, &target, &t),
            EncounterClass::CrossingStandOn
        );
        assert_eq!(
            classify_encounter(&target, &crossing, &t),
            EncounterClass::CrossingGiveWay
        );
        // Exactly 112.5° is not "more than" 22.5° abaft the beam.
        assert_eq!(
            classify_geometry(
                0.0,
                112.5,
                0.0,
                Cpa {
                    tcpa_s: 100.0,
                    dcpa_m: 0.0
                },
                &t
            ),
            EncounterClass::CrossingStandOn
        );
        assert_eq!(
            classify_geometry(
                0.0,
                112.6,
                0.0,
                Cpa {
                    tcpa_s: 100.0,
                    dcpa_m: 0.0
                },
                &t
            ),
            EncounterClass::Overtaking
        );
    }

    /// Head-on needs each vessel within ±6° of the other's bow and courses within ±10° of
    /// reciprocal. With β_own, β_other the two relative bearings and C the course difference,
    /// β_other = β_own + 180° − C.
    #[test]
    fn head_on_is_nearly_reciprocal_and_nearly_ahead() {
        let t = ColregsThresholds::default();
        let own = k(0.0, 0.0, 0.0, 6.0);
        // Other 100 m to starboard of the course line 2 km ahead (β_own = atan(100/2000) =
        // 2.86°), steering 183°: β_other = 2.86° + 180° − 183° = −0.14°; DCPA ≈ 48 m.
        let near = k(100.0, 2000.0, 183.0, 6.0);
        assert!(cpa(&own, &near).dcpa_m < 60.0);
        assert_eq!(classify_encounter(&own, &near, &t), EncounterClass::HeadOn);
        assert_eq!(classify_encounter(&near, &own, &t), EncounterClass::HeadOn);
        let c = Cpa {
            tcpa_s: 200.0,
            dcpa_m: 100.0,
        };
        // β_own = 4°, β_other = −4°: C = 188°, 8° from reciprocal: head-on.
        assert_eq!(
            classify_geometry(4.0, -4.0, 188.0, c, &t),
            EncounterClass::HeadOn
        );
        // β_own = 5.5°, β_other = −5.5°: C = 191°, 11° from reciprocal: a crossing in which
        // each has the other on the side it would pass her: own (other to starboard) gives way.
        assert_eq!(
            classify_geometry(5.5, -5.5, 191.0, c, &t),
            EncounterClass::CrossingGiveWay
        );
        assert_eq!(
            classify_geometry(-5.5, 5.5, 169.0, c, &t),
            EncounterClass::CrossingStandOn
        );
        // Reciprocal courses but the other 8° off the bow (e.g. 280 m abeam at 2 km): not
        // head-on; both see each other 8° to starboard, so the literal Rule 15 (both give way)
        // is kept for the exact tie, and the one with the other nearer her bow gives way
        // otherwise.
        assert_eq!(
            classify_geometry(8.0, 8.0, 180.0, c, &t),
            EncounterClass::CrossingGiveWay
        );
        assert_eq!(
            classify_geometry(7.0, 8.0, 179.0, c, &t),
            EncounterClass::CrossingGiveWay
        );
        assert_eq!(
            classify_geometry(8.0, 7.0, 181.0, c, &t),
            EncounterClass::CrossingStandOn
        );
    }

    /// Seen from either vessel, the classes are complementary (give-way ↔ stand-on, overtaking
    /// ↔ being overtaken, head-on ↔ head-on) over random geometries.
    #[test]
    fn the_two_vessels_see_complementary_classes() {
        let t = ColregsThresholds::default();
        let mut unit = crate::fixtures::uniform_draws(0x5eed_c01e);
        let mut counts = std::collections::BTreeMap::new();
        for _ in 0..20_000 {
            let own = k(0.0, 0.0, unit() * 360.0, 2.0 + 8.0 * unit());
            let other = k(
                (unit() - 0.5) * 6000.0,
                (unit() - 0.5) * 6000.0,
                unit() * 360.0,
                2.0 + 8.0 * unit(),
            );
            let a = classify_encounter(&own, &other, &t);
            let b = classify_encounter(&other, &own, &t);
            assert_eq!(b, a.seen_by_other(), "{own:?} {other:?}");
            *counts.entry(format!("{a:?}")).or_insert(0) += 1;
        }
        // Every class occurs.
        assert_eq!(counts.len(), 6, "{counts:?}");
    }

    #[test]
    fn relative_bearing_is_clockwise_from_heading() {
        let own = k(0.0, 0.0, 90.0, 5.0); // heading east
        assert!((relative_bearing_deg(&own, &k(0.0, -100.0, 0.0, 1.0)) - 90.0).abs() < 1e-9); // south = starboard beam
        assert!((relative_bearing_deg(&own, &k(0.0, 100.0, 0.0, 1.0)) - 270.0).abs() < 1e-9);
    }
}
