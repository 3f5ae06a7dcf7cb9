//! The areas of the generic head the fitting diagnostics report by
//! (docs/fitting-ablation.md), shared by the examples that use them.

use nalgebra::Point3;

/// Above this height (mm, generic frame: the eyes are near 0) the head is the crown.
const CROWN_ABOVE_MM: f64 = 90.0;
/// Azimuths from the front (degrees) that split the rest of the head into the front
/// (the face and the front of the neck), the sides and the back.
const SIDES_FROM_DEG: f64 = 60.0;
const BACK_FROM_DEG: f64 = 120.0;

/// The area of the generic head a vertex lies in.
pub fn area(p: &Point3<f64>) -> &'static str {
    let azimuth = p.x.atan2(p.z).to_degrees().abs();
    if p.y > CROWN_ABOVE_MM {
        "crown"
    } else if azimuth > BACK_FROM_DEG {
        "back"
    } else if azimuth > SIDES_FROM_DEG {
        "sides"
    } else {
        "front"
    }
}
