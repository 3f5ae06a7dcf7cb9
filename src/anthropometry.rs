//! Anthropometric measurements: the 52 shape control parameters of the local feature
//! models (paper §6.2): 13 for the eyes, 20 for the nose (exactly Table 1), 12 for the
//! mouth and 7 for the chin, defined after Farkas on the appendix A landmarks.
//!
//! Every measurement is taken on a face in the standard posture (mm, +Y up, face towards
//! +Z, subject's left = +X) from the Euclidean coordinates of its landmarks; tangential
//! distances also need the skin surface (the level-2 mesh). Five kinds (§6.2):
//!
//! * shortest — straight-line distance;
//! * axial — |Δ| along one axis of the standard posture (x, y or z);
//! * tangential — length along the skin: the polyline where the surface meets the plane
//!   through both landmarks that contains the mean of the surface normals at them
//!   (a chain of more than two landmarks sums the lengths of its consecutive pairs);
//! * inclination — angle of the directed landmark line (first → second), projected on the
//!   plane Farkas measures it in, against a reference axis (see [`Reference`]);
//! * angle — the 3-D angle at the middle of three landmarks.
//!
//! Bilateral measurements (`mirrored`) are taken on the subject's left with the listed
//! `_l` landmarks and again on the right with their `_r` partners (x mirrored for the
//! coronal inclinations), and the value is the mean of both sides.
//!
//! `docs/measurements.md` lists all 52 and their values on the generic model; it is
//! written by the ignored test `tests::write_measurements_doc`.

use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap, HashSet};

use anyhow::{anyhow, bail, ensure, Result};
use nalgebra::{Point3, Vector3};

use crate::fit::generic::{GenericModel, Region};
use crate::mesh::{barycentric, segment_distance, Hierarchy, Mesh};

/// The five kinds of Farkas measurement (axial split by axis).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Kind {
    Shortest,
    AxialX,
    AxialY,
    AxialZ,
    Tangential,
    Inclination,
    Angle,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Shortest => "shortest",
            Kind::AxialX => "axial-x",
            Kind::AxialY => "axial-y",
            Kind::AxialZ => "axial-z",
            Kind::Tangential => "tangential",
            Kind::Inclination => "inclination",
            Kind::Angle => "angle",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Unit {
    Mm,
    Degrees,
}

impl Unit {
    pub fn symbol(self) -> &'static str {
        match self {
            Unit::Mm => "mm",
            Unit::Degrees => "°",
        }
    }
}

/// Reference of an inclination: the plane the landmark line (first → second landmark) is
/// projected on, the axis the angle is measured from, and its positive sense. Angles are
/// signed, in (−180°, 180°].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Reference {
    /// Profile view: projected on the sagittal (y–z) plane, measured from the downward
    /// vertical (−Y), positive towards the front (+Z).
    SagittalVertical,
    /// Frontal view: projected on the coronal (x–y) plane, measured from the lateral
    /// horizontal (away from the midline), positive upwards.
    CoronalHorizontal,
    /// Frontal view: projected on the coronal (x–y) plane, measured from the upward
    /// vertical (+Y), positive towards the midline.
    CoronalVertical,
}

impl Reference {
    pub fn describe(self) -> &'static str {
        match self {
            Reference::SagittalVertical => {
                "projected on the sagittal (y–z) plane, from the downward vertical, positive forwards"
            }
            Reference::CoronalHorizontal => {
                "projected on the coronal (x–y) plane, from the lateral horizontal, positive upwards"
            }
            Reference::CoronalVertical => {
                "projected on the coronal (x–y) plane, from the upward vertical, positive medially"
            }
        }
    }
}

/// One measurement definition.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MeasurementDef {
    /// snake_case id, after the Farkas / Table 1 name.
    pub id: &'static str,
    pub label: &'static str,
    /// Which local feature model it controls.
    pub feature: Region,
    pub kind: Kind,
    /// Feature point names (`crate::population::landmarks::FEATURE_POINTS`): two for
    /// distances and inclinations (directed first → second), three for angles (vertex in
    /// the middle), two or more for a tangential chain.
    pub landmarks: &'static [&'static str],
    pub unit: Unit,
    /// For inclinations: the projection plane and reference axis.
    pub reference_axis: Option<Reference>,
    /// Measured on the left (`_l` landmarks as listed) and on the right (mirror names),
    /// averaged. `false`: midline or across-the-face, measured once.
    pub mirrored: bool,
    pub note: &'static str,
}

const fn m(
    id: &'static str,
    label: &'static str,
    feature: Region,
    kind: Kind,
    landmarks: &'static [&'static str],
    mirrored: bool,
    note: &'static str,
) -> MeasurementDef {
    let unit = match kind {
        Kind::Inclination | Kind::Angle => Unit::Degrees,
        _ => Unit::Mm,
    };
    MeasurementDef { id, label, feature, kind, landmarks, unit, reference_axis: None, mirrored, note }
}

const fn incl(
    id: &'static str,
    label: &'static str,
    feature: Region,
    landmarks: &'static [&'static str],
    reference: Reference,
    mirrored: bool,
    note: &'static str,
) -> MeasurementDef {
    let mut d = m(id, label, feature, Kind::Inclination, landmarks, mirrored, note);
    d.reference_axis = Some(reference);
    d
}

use Kind::{Angle, AxialY, AxialZ, Shortest, Tangential};
use Reference::{CoronalHorizontal, CoronalVertical, SagittalVertical};
use Region::{Chin, Eyes, Mouth, Nose};

const BOTH: &str = "mean of left and right";

/// The 52 shape control parameters: eyes 13, nose 20 (Table 1, in its order: left column
/// then right column), mouth 12, chin 7.
pub const MEASUREMENTS: [MeasurementDef; 52] = [
    // ---- eyes (13) ----
    m("intercanthal_width", "Intercanthal width", Eyes, Shortest, &["en_l", "en_r"], false, "across the face"),
    m("biocular_width", "Biocular width", Eyes, Shortest, &["ex_l", "ex_r"], false, "across the face"),
    m("eye_fissure_length", "Eye fissure length", Eyes, Shortest, &["ex_l", "en_l"], true, BOTH),
    m("eye_fissure_height", "Eye fissure height", Eyes, Shortest, &["ps_l", "pi_l"], true, BOTH),
    incl(
        "eye_fissure_inclination",
        "Inclination of the eye fissure",
        Eyes,
        &["en_l", "ex_l"],
        CoronalHorizontal,
        true,
        "positive when ex is higher than en; mean of left and right",
    ),
    m(
        "eye_fissure_depth",
        "Eye fissure depth (ex behind en)",
        Eyes,
        AxialZ,
        &["ex_l", "en_l"],
        true,
        "ex behind en; mean of left and right",
    ),
    m(
        "lateral_canthal_angle",
        "Lateral canthal angle",
        Eyes,
        Angle,
        &["ps_l", "ex_l", "pi_l"],
        true,
        "opening of the fissure at the outer corner; mean of left and right",
    ),
    m(
        "upper_lid_brow_height",
        "Upper lid–brow height",
        Eyes,
        Shortest,
        &["sci_l", "ps_l"],
        true,
        "height of the upper eyelid and brow; mean of left and right",
    ),
    m(
        "upper_lid_brow_surface_length",
        "Upper lid–brow surface length",
        Eyes,
        Tangential,
        &["sci_l", "ps_l"],
        true,
        "over the upper lid fold; mean of left and right",
    ),
    m(
        "intersuperciliary_width",
        "Intersuperciliary width",
        Eyes,
        Shortest,
        &["sci_l", "sci_r"],
        false,
        "distance of the brow tops, across the face",
    ),
    m(
        "lateral_orbit_canthus_distance",
        "Frontozygomatic–exocanthion distance",
        Eyes,
        Shortest,
        &["fz_l", "ex_l"],
        true,
        "lateral orbital rim to outer eye corner; mean of left and right",
    ),
    m(
        "bifrontozygomatic_width",
        "Bifrontozygomatic (upper face) width",
        Eyes,
        Shortest,
        &["fz_l", "fz_r"],
        false,
        "across the face",
    ),
    m(
        "minimum_frontal_width",
        "Minimum frontal (forehead) width",
        Eyes,
        Shortest,
        &["ft_l", "ft_r"],
        false,
        "across the face",
    ),
    // ---- nose (20): Table 1, left column ----
    m("nasal_root_width", "Nasal root width", Nose, Shortest, &["mf_l", "mf_r"], false, "across the face"),
    m("nose_width", "Nose width", Nose, Shortest, &["al_l", "al_r"], false, "across the face"),
    m("alar_base_width", "Alar base width", Nose, Shortest, &["sbal_l", "sbal_r"], false, "across the face"),
    m("nostril_floor_width", "Nostril floor width", Nose, Shortest, &["sbal_l", "sn"], true, BOTH),
    m(
        "nasal_tip_protrusion",
        "Nasal tip protrusion",
        Nose,
        AxialZ,
        &["sn", "prn"],
        false,
        "tip ahead of subnasale, midline",
    ),
    m(
        "nasal_root_depth",
        "Nasal root depth",
        Nose,
        AxialZ,
        &["en_l", "se"],
        true,
        "sellion ahead of the inner canthus; mean of left and right",
    ),
    m(
        "nasal_root_slope",
        "Nasal root slope",
        Nose,
        Tangential,
        &["en_l", "se"],
        true,
        "surface length of the side of the nasal root; mean of left and right",
    ),
    m("ala_length", "Ala length", Nose, Shortest, &["al_l", "prn"], true, BOTH),
    incl(
        "nasal_bridge_angle",
        "Nasal bridge angle",
        Nose,
        &["al_l", "mf_l"],
        CoronalVertical,
        true,
        "side wall of the nose; mean of left and right",
    ),
    m("nose_height", "Nose height", Nose, AxialY, &["n", "sn"], false, "midline (the paper's axial example)"),
    // ---- Table 1, right column ----
    m("nasal_bridge_length", "Nasal bridge length", Nose, Shortest, &["n", "prn"], false, "midline"),
    m(
        "ala_surface_length",
        "Ala surface length",
        Nose,
        Tangential,
        &["al_l", "prn"],
        true,
        "over the ala and tip (the paper's tangential example); mean of left and right",
    ),
    m("alar_point_subnasale_length", "Alar point–subnasale length", Nose, Shortest, &["al_l", "sn"], true, BOTH),
    incl(
        "nasal_bridge_inclination",
        "Inclination of the nasal bridge",
        Nose,
        &["n", "prn"],
        SagittalVertical,
        false,
        "midline",
    ),
    incl(
        "columella_inclination",
        "Inclination of the columella",
        Nose,
        &["sn", "prn"],
        SagittalVertical,
        false,
        "midline, as Table 1 has it (Farkas uses the columella tangent sn–c)",
    ),
    incl(
        "alar_slope_inclination",
        "Inclination of the alar-slope line",
        Nose,
        &["al_l", "prn"],
        SagittalVertical,
        true,
        "alar-slope line in profile; mean of left and right",
    ),
    m(
        "nasofrontal_angle",
        "Nasofrontal angle",
        Nose,
        Angle,
        &["n", "se", "prn"],
        false,
        "midline, as Table 1 has it (Farkas measures g–n–prn)",
    ),
    m("ala_slope_angle", "Ala-slope angle", Nose, Angle, &["al_l", "prn", "al_r"], false, "across the face, 3-D"),
    m("nasal_tip_angle", "Nasal tip angle", Nose, Angle, &["se", "prn", "sn"], false, "midline"),
    m("nasolabial_angle", "Nasolabial angle", Nose, Angle, &["prn", "sn", "ls"], false, "midline"),
    // ---- mouth (12) ----
    m(
        "mouth_width",
        "Mouth width",
        Mouth,
        Shortest,
        &["ch_l", "ch_r"],
        false,
        "across the face (the paper's shortest example)",
    ),
    m("upper_lip_height", "Upper lip height", Mouth, Shortest, &["sn", "sto"], false, "midline"),
    m("upper_vermilion_height", "Upper vermilion height", Mouth, Shortest, &["ls", "sto"], false, "midline"),
    m("lower_vermilion_height", "Lower vermilion height", Mouth, Shortest, &["sto", "li"], false, "midline"),
    m(
        "philtrum_length",
        "Philtrum length (cutaneous upper lip height)",
        Mouth,
        Shortest,
        &["sn", "ls"],
        false,
        "midline",
    ),
    m("philtrum_width", "Philtrum width", Mouth, Shortest, &["cph_l", "cph_r"], false, "across the philtrum"),
    m("cutaneous_lower_lip_height", "Cutaneous lower lip height", Mouth, Shortest, &["li", "sl"], false, "midline"),
    m(
        "lateral_upper_lip_height",
        "Lateral upper lip height",
        Mouth,
        Shortest,
        &["sbal_l", "ls_lat_l"],
        true,
        "sbal–ls' (ls' is below sbal on the vermilion border); mean of left and right",
    ),
    m(
        "upper_lip_arc",
        "Upper lip (vermilion) arc",
        Mouth,
        Tangential,
        &["ch_l", "ls", "ch_r"],
        false,
        "chain: tangential ch_l–ls plus tangential ls–ch_r",
    ),
    m(
        "lower_lip_arc",
        "Lower lip (vermilion) arc",
        Mouth,
        Tangential,
        &["ch_l", "li", "ch_r"],
        false,
        "chain: tangential ch_l–li plus tangential li–ch_r",
    ),
    incl(
        "upper_lip_inclination",
        "Inclination of the upper lip",
        Mouth,
        &["sn", "ls"],
        SagittalVertical,
        false,
        "midline (the paper's inclination example); positive when ls is ahead of sn",
    ),
    m(
        "labiomental_angle",
        "Labiomental angle",
        Mouth,
        Angle,
        &["li", "sl", "pg"],
        false,
        "midline (the paper's angle example)",
    ),
    // ---- chin (7) ----
    m("chin_height", "Height of the chin", Chin, Shortest, &["sl", "gn"], false, "midline"),
    m("mandible_width", "Mandible width", Chin, Shortest, &["go_l", "go_r"], false, "bigonial, across the face"),
    m("mandible_half_length", "Mandible half-length", Chin, Shortest, &["go_l", "gn"], true, BOTH),
    m(
        "mandibular_arc",
        "Mandibular arc",
        Chin,
        Tangential,
        &["go_l", "gn", "go_r"],
        false,
        "chain: tangential go_l–gn plus tangential gn–go_r, along the jaw line",
    ),
    m(
        "chin_prominence",
        "Soft-tissue chin prominence",
        Chin,
        AxialZ,
        &["sl", "pg"],
        false,
        "pogonion ahead of the labiomental sulcus, midline",
    ),
    incl(
        "chin_inclination",
        "Inclination of the chin",
        Chin,
        &["sl", "pg"],
        SagittalVertical,
        false,
        "midline; positive when pg is ahead of sl",
    ),
    m(
        "gonial_angle",
        "Gonial (mandibular) angle",
        Chin,
        Angle,
        &["t_l", "go_l", "gn"],
        true,
        "at go, between the ramus direction (go→t, tragion as its upper end) and the mandibular body \
         (go→gn); mean of left and right",
    ),
];

/// Looks a measurement up by id.
pub fn by_id(id: &str) -> Option<&'static MeasurementDef> {
    MEASUREMENTS.iter().find(|d| d.id == id)
}

/// The measurements of one feature, in `MEASUREMENTS` order.
pub fn of_feature(region: Region) -> impl Iterator<Item = &'static MeasurementDef> {
    MEASUREMENTS.iter().filter(move |d| d.feature == region)
}

/// Landmark positions on a level of the hierarchy: each feature point's level-0
/// (triangle, barycentric) is carried down to the level-`level` sub-triangle it falls in
/// (midpoint subdivision is linear on the flat triangle, so the barycentric maps exactly)
/// and evaluated on `positions` (that level's vertices). In `generic.feature_names()`
/// order.
pub fn landmarks_on_level(
    generic: &GenericModel,
    hierarchy: &Hierarchy,
    level: usize,
    positions: &[Point3<f64>],
) -> Vec<Point3<f64>> {
    generic
        .feature_points
        .iter()
        .map(|fp| {
            let (t, w) = triangle_on_level(fp.triangle as usize, fp.barycentric, level);
            let tri = hierarchy.triangles[level][t];
            Point3::from(
                positions[tri[0] as usize].coords * w[0]
                    + positions[tri[1] as usize].coords * w[1]
                    + positions[tri[2] as usize].coords * w[2],
            )
        })
        .collect()
}

/// The landmarks a measurement is taken on, both sides of a bilateral one.
fn landmarks_of(def: &MeasurementDef) -> impl Iterator<Item = String> + '_ {
    def.landmarks.iter().flat_map(move |&n| std::iter::once(n.to_string()).chain(def.mirrored.then(|| mirror_name(n))))
}

/// The level-`level` triangle a feature point lies on.
fn triangle_of(fp: &crate::fit::generic::FeaturePoint, hierarchy: &Hierarchy, level: usize) -> [u32; 3] {
    hierarchy.triangles[level][triangle_on_level(fp.triangle as usize, fp.barycentric, level).0]
}

/// The level-`level` triangles that carry a landmark some measurement uses (both sides of
/// a bilateral one), one per landmark: where a blend that left them still would pin the
/// skin (`blend`'s tests measure an edit's slope next to them).
pub fn measured_landmark_triangles(generic: &GenericModel, hierarchy: &Hierarchy, level: usize) -> Vec<[u32; 3]> {
    let used: HashSet<String> = MEASUREMENTS.iter().flat_map(landmarks_of).collect();
    generic
        .feature_points
        .iter()
        .filter(|fp| used.contains(&fp.name))
        .map(|fp| triangle_of(fp, hierarchy, level))
        .collect()
}

/// Where a measurement's landmarks lie.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LandmarkPlaces {
    /// In which features (`Region::FEATURES` order).
    pub features: [bool; 4],
    /// Whether one lies on the skin outside every feature.
    pub skin: bool,
}

/// Per measurement (in `MEASUREMENTS` order), where its landmarks lie: a landmark lies in
/// the feature its level-`level` triangle's corners are labelled with (`regions`, per
/// level-`level` vertex), on the skin when they are all `Rest`: which features an edit
/// must reach to change the measurement ([`crate::synth::Model::landmark_places`]).
pub fn measurement_landmark_places(
    generic: &GenericModel,
    hierarchy: &Hierarchy,
    level: usize,
    regions: &[Region],
) -> Vec<LandmarkPlaces> {
    let by_name: HashMap<&str, &crate::fit::generic::FeaturePoint> =
        generic.feature_points.iter().map(|fp| (fp.name.as_str(), fp)).collect();
    MEASUREMENTS
        .iter()
        .map(|def| {
            let mut places = LandmarkPlaces::default();
            for name in landmarks_of(def) {
                let Some(fp) = by_name.get(name.as_str()) else { continue };
                let owner =
                    triangle_of(fp, hierarchy, level).iter().map(|&v| regions[v as usize]).find(|&r| r != Region::Rest);
                match owner.and_then(|r| Region::FEATURES.iter().position(|&f| f == r)) {
                    Some(i) => places.features[i] = true,
                    None => places.skin = true,
                }
            }
            places
        })
        .collect()
}

/// Carries (triangle, barycentric) of level 0 down `level` quaternary subdivisions.
/// Child k of triangle t is 4t + k, in the order of `mesh::quaternary_subdivision`:
/// [a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca].
fn triangle_on_level(mut t: usize, mut w: [f64; 3], level: usize) -> (usize, [f64; 3]) {
    for _ in 0..level {
        let [u, v, x] = w;
        let (child, nw) = if u >= 0.5 {
            (0, [2.0 * u - 1.0, 2.0 * v, 2.0 * x])
        } else if v >= 0.5 {
            (1, [2.0 * u, 2.0 * v - 1.0, 2.0 * x])
        } else if x >= 0.5 {
            (2, [2.0 * u, 2.0 * v, 2.0 * x - 1.0])
        } else {
            (3, [1.0 - 2.0 * x, 1.0 - 2.0 * u, 1.0 - 2.0 * v])
        };
        t = 4 * t + child;
        w = nw;
    }
    (t, w)
}

/// All 52 values (in `MEASUREMENTS` order) for one face: its landmark positions (named by
/// `names`) and its level-2 mesh (for the tangential distances).
pub fn measure_all(names: &[&str], landmarks: &[Point3<f64>], mesh: &Mesh) -> Result<Vec<f64>> {
    ensure!(names.len() == landmarks.len(), "{} landmark names for {} positions", names.len(), landmarks.len());
    let map: HashMap<&str, Point3<f64>> = names.iter().copied().zip(landmarks.iter().copied()).collect();
    let lm = |name: &str| map.get(name).copied();
    let mut surface = None;
    MEASUREMENTS.iter().map(|def| measure_with(def, &lm, mesh, &mut surface)).collect()
}

/// One measurement; `lm` gives a landmark's position by name.
pub fn measure(def: &MeasurementDef, lm: &impl Fn(&str) -> Option<Point3<f64>>, mesh: &Mesh) -> Result<f64> {
    measure_with(def, lm, mesh, &mut None)
}

fn mirror_name(name: &str) -> String {
    if let Some(base) = name.strip_suffix("_l") {
        format!("{base}_r")
    } else if let Some(base) = name.strip_suffix("_r") {
        format!("{base}_l")
    } else {
        name.to_string()
    }
}

fn measure_with<'m>(
    def: &MeasurementDef,
    lm: &dyn Fn(&str) -> Option<Point3<f64>>,
    mesh: &'m Mesh,
    surface: &mut Option<Surface<'m>>,
) -> Result<f64> {
    let sides: &[f64] = if def.mirrored { &[1.0, -1.0] } else { &[1.0] };
    let mut sum = 0.0;
    for &side in sides {
        let points = def
            .landmarks
            .iter()
            .map(|n| {
                let name = if side < 0.0 { mirror_name(n) } else { n.to_string() };
                lm(&name).ok_or_else(|| anyhow!("{}: landmark {name} is missing", def.id))
            })
            .collect::<Result<Vec<_>>>()?;
        sum += value(def, &points, side, mesh, surface)?;
    }
    let v = sum / sides.len() as f64;
    ensure!(v.is_finite(), "{}: value is not finite", def.id);
    Ok(v)
}

fn value<'m>(
    def: &MeasurementDef,
    p: &[Point3<f64>],
    side: f64,
    mesh: &'m Mesh,
    surface: &mut Option<Surface<'m>>,
) -> Result<f64> {
    let need = |n: usize| -> Result<()> {
        ensure!(p.len() == n, "{}: a {} measurement needs {n} landmarks, has {}", def.id, def.kind.name(), p.len());
        Ok(())
    };
    Ok(match def.kind {
        Kind::Shortest => {
            need(2)?;
            (p[1] - p[0]).norm()
        }
        Kind::AxialX => {
            need(2)?;
            (p[1].x - p[0].x).abs()
        }
        Kind::AxialY => {
            need(2)?;
            (p[1].y - p[0].y).abs()
        }
        // Signed: every depth and protrusion is "the second landmark ahead of the first"
        // (+z is forward), and a receding chin (pogonion behind the sulcus, a third of the
        // population) must not read as a prominent one.
        Kind::AxialZ => {
            need(2)?;
            p[1].z - p[0].z
        }
        Kind::Tangential => {
            ensure!(p.len() >= 2, "{}: a tangential distance needs at least 2 landmarks", def.id);
            let s = surface.get_or_insert_with(|| Surface::new(mesh));
            let mut total = 0.0;
            for pair in p.windows(2) {
                total += s.tangential(pair[0], pair[1])?;
            }
            total
        }
        Kind::Inclination => {
            need(2)?;
            let r = def.reference_axis.ok_or_else(|| anyhow!("{}: inclination without a reference axis", def.id))?;
            inclination(p[1] - p[0], r, side)
        }
        Kind::Angle => {
            need(3)?;
            let (a, b) = (p[0] - p[1], p[2] - p[1]);
            ensure!(a.norm() > 0.0 && b.norm() > 0.0, "{}: coincident landmarks", def.id);
            a.angle(&b).to_degrees()
        }
    })
}

/// Signed inclination (degrees) of direction `d` against `reference`; `side` is +1 for the
/// subject's left (lateral = +X), −1 for the mirrored right side.
fn inclination(d: Vector3<f64>, reference: Reference, side: f64) -> f64 {
    let (along, across) = match reference {
        Reference::SagittalVertical => (-d.y, d.z),
        Reference::CoronalHorizontal => (side * d.x, d.y),
        Reference::CoronalVertical => (d.y, -side * d.x),
    };
    across.atan2(along).to_degrees()
}

/// The mesh with the adjacency the tangential walk needs (built once per face).
struct Surface<'m> {
    mesh: &'m Mesh,
    topology: std::borrow::Cow<'m, Topology>,
    /// Points known to lie on a triangle (the landmarks of a level mesh), so that
    /// [`Surface::locate`] need not search.
    hints: &'m [(Point3<f64>, usize, [f64; 3])],
}

/// The adjacency of a triangle mesh, which depends on its triangles only: computed once
/// per topology and shared by every head of it (the synthesis core re-measures heads on
/// the request path).
///
/// Vertex → triangles in one flat array with per-vertex offsets, and no edge table (the
/// triangles of an edge are found among those of its lower vertex): a vector per vertex
/// and a hash map of vectors per edge cost tens of thousands of allocations, most of the
/// model's load time.
#[derive(Debug, Clone)]
pub struct Topology {
    /// Vertex v's triangles are `vertex_triangles[vertex_starts[v]..vertex_starts[v + 1]]`,
    /// ascending, one entry per corner at v.
    vertex_starts: Vec<u32>,
    vertex_triangles: Vec<u32>,
}

impl Topology {
    pub fn new(vertex_count: usize, triangles: &[[u32; 3]]) -> Topology {
        let corners = u32::try_from(triangles.len() * 3).expect("Topology: too many triangles for u32 offsets");
        let mut vertex_starts = vec![0u32; vertex_count + 1];
        for tri in triangles {
            for &v in tri {
                vertex_starts[v as usize + 1] += 1;
            }
        }
        for v in 0..vertex_count {
            vertex_starts[v + 1] += vertex_starts[v];
        }
        let mut next = vertex_starts.clone();
        let mut vertex_triangles = vec![0u32; corners as usize];
        for (t, tri) in triangles.iter().enumerate() {
            for &v in tri {
                let slot = &mut next[v as usize];
                vertex_triangles[*slot as usize] = t as u32;
                *slot += 1;
            }
        }
        Topology { vertex_starts, vertex_triangles }
    }

    /// The triangles at vertex `v`, ascending (a triangle with `v` at two corners twice).
    fn triangles_at(&self, v: u32) -> &[u32] {
        let v = v as usize;
        &self.vertex_triangles[self.vertex_starts[v] as usize..self.vertex_starts[v + 1] as usize]
    }

    /// The two triangles (of `triangles`, the ones this topology was built from), in
    /// ascending order, whose sides are the edge `edge` (as [`edge_key`] gives it): `None`
    /// when that edge is the side of one triangle only (a boundary) or of more than two.
    fn edge_pair(&self, triangles: &[[u32; 3]], edge: (u32, u32)) -> Option<[u32; 2]> {
        if edge.0 as usize + 1 >= self.vertex_starts.len() {
            return None;
        }
        let mut found = [0u32; 2];
        let mut sides = 0;
        let mut previous = None;
        for &t in self.triangles_at(edge.0) {
            // A triangle with the vertex at two corners is listed twice; its sides count once.
            if previous == Some(t) {
                continue;
            }
            previous = Some(t);
            let tri = triangles[t as usize];
            for k in 0..3 {
                if edge_key(tri[k], tri[(k + 1) % 3]) == edge {
                    if sides < 2 {
                        found[sides] = t;
                    }
                    sides += 1;
                }
            }
        }
        (sides == 2).then_some(found)
    }
}

/// Measures heads of one level-mesh topology quickly: the adjacency is shared, and the
/// landmarks come with the triangle they lie on.
pub struct Measurer {
    topology: Topology,
    /// Per feature point (in `names` order): its triangle and barycentric coordinates.
    located: Vec<(usize, [f64; 3])>,
    names: Vec<String>,
}

impl Measurer {
    /// For the level-`level` meshes of the generic model's hierarchy.
    pub fn new(generic: &GenericModel, hierarchy: &Hierarchy, level: usize) -> Measurer {
        let located = generic
            .feature_points
            .iter()
            .map(|fp| triangle_on_level(fp.triangle as usize, fp.barycentric, level))
            .collect();
        Measurer {
            topology: Topology::new(hierarchy.vertex_counts[level], &hierarchy.triangles[level]),
            located,
            names: generic.feature_names().iter().map(|n| n.to_string()).collect(),
        }
    }

    /// The values of `indices` (into `MEASUREMENTS`) on `mesh` (a mesh of this topology).
    pub fn measure(&self, mesh: &Mesh, indices: &[usize]) -> Result<Vec<f64>> {
        let hints: Vec<(Point3<f64>, usize, [f64; 3])> = self
            .located
            .iter()
            .map(|&(t, w)| {
                let tri = mesh.triangles[t];
                let p = Point3::from(
                    mesh.positions[tri[0] as usize].coords * w[0]
                        + mesh.positions[tri[1] as usize].coords * w[1]
                        + mesh.positions[tri[2] as usize].coords * w[2],
                );
                (p, t, w)
            })
            .collect();
        let map: HashMap<&str, Point3<f64>> =
            self.names.iter().map(String::as_str).zip(hints.iter().map(|h| h.0)).collect();
        let lm = |name: &str| map.get(name).copied();
        let mut surface = Some(Surface { mesh, topology: std::borrow::Cow::Borrowed(&self.topology), hints: &hints });
        indices.iter().map(|&j| measure_with(&MEASUREMENTS[j], &lm, mesh, &mut surface)).collect()
    }
}

fn edge_key(a: u32, b: u32) -> (u32, u32) {
    (a.min(b), a.max(b))
}

/// Closest point on triangle abc to p (Ericson, Real-Time Collision Detection §5.1.5).
fn closest_on_triangle(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> Point3<f64> {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// Where the cutting plane crosses one triangle: two (edge, point) pairs, or none.
type Crossing = [((u32, u32), Point3<f64>); 2];

#[derive(PartialEq)]
struct Queued(f64, u32);
impl Eq for Queued {}
impl PartialOrd for Queued {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Queued {
    fn cmp(&self, other: &Self) -> Ordering {
        other.0.total_cmp(&self.0).then(other.1.cmp(&self.1))
    }
}

impl<'m> Surface<'m> {
    fn new(mesh: &'m Mesh) -> Surface<'m> {
        Surface {
            mesh,
            topology: std::borrow::Cow::Owned(Topology::new(mesh.positions.len(), &mesh.triangles)),
            hints: &[],
        }
    }

    /// The area-weighted normal at a vertex (as `Mesh::vertex_normals`), computed only
    /// where a measurement needs one: the whole mesh's would cost more than the rest of a
    /// re-measurement.
    fn vertex_normal(&self, v: u32) -> Vector3<f64> {
        let n: Vector3<f64> = self
            .topology
            .triangles_at(v)
            .iter()
            .map(|&t| {
                let [a, b, c] = self.mesh.corners(t as usize);
                (b - a).cross(&(c - a))
            })
            .sum();
        n.try_normalize(0.0).unwrap_or(n)
    }

    /// The triangle nearest to `p` and p's barycentric coordinates in it.
    fn locate(&self, p: &Point3<f64>) -> Result<(usize, [f64; 3])> {
        if let Some(&(_, t, w)) = self.hints.iter().find(|h| h.0 == *p) {
            return Ok((t, w));
        }
        let mut best: Option<(f64, usize, Point3<f64>)> = None;
        for t in 0..self.mesh.triangles.len() {
            let [a, b, c] = self.mesh.corners(t);
            let q = closest_on_triangle(p, &a, &b, &c);
            let d = (q - p).norm_squared();
            if best.is_none_or(|(bd, _, _)| d < bd) {
                best = Some((d, t, q));
            }
        }
        let (_, t, q) = best.ok_or_else(|| anyhow!("empty mesh"))?;
        let [a, b, c] = self.mesh.corners(t);
        Ok((t, barycentric(&q, &a, &b, &c)))
    }

    fn normal_at(&self, t: usize, w: [f64; 3]) -> Vector3<f64> {
        let tri = self.mesh.triangles[t];
        let n: Vector3<f64> = (0..3).map(|k| self.vertex_normal(tri[k]) * w[k]).sum();
        n.try_normalize(1e-12).unwrap_or(n)
    }

    /// Length along the surface from p to q (see the module docs); falls back to the
    /// shortest path on the edge graph when the plane section cannot be walked.
    fn tangential(&self, p: Point3<f64>, q: Point3<f64>) -> Result<f64> {
        self.tangential_detail(p, q).map(|(len, _)| len)
    }

    /// The length and whether it is the plane section (`false`: the edge-graph fallback).
    fn tangential_detail(&self, p: Point3<f64>, q: Point3<f64>) -> Result<(f64, bool)> {
        let straight = (q - p).norm();
        if straight == 0.0 {
            return Ok((0.0, true));
        }
        let (tp, wp) = self.locate(&p)?;
        let (tq, wq) = self.locate(&q)?;
        if tp == tq {
            return Ok((straight, true));
        }
        // The section's plane contains p, q and the mean of their normals. A landmark is
        // usually a vertex, so it lies on that plane, and `section_length` counts a vertex
        // on the plane as on its positive side: which side that is flips with the plane's
        // orientation, i.e. between the left and the right landmark of a pair, so both
        // orientations are walked and the shorter kept. At the bottom of a crease (the
        // inner eye corner, where the skin folds into the fissure) the normal points into
        // a wall, and the plane can cut a closed loop round the crease that never reaches
        // q: then the normal at the other end, and at this end, are tried before the edge
        // graph.
        let (np, nq) = (self.normal_at(tp, wp), self.normal_at(tq, wq));
        for normal in [np + nq, nq, np] {
            if let Some(plane) = (q - p).cross(&normal).try_normalize(1e-9 * straight) {
                let lengths = [plane, -plane].map(|plane| self.section_length(p, tp, q, tq, plane));
                if let Some(len) = lengths.into_iter().flatten().reduce(f64::min) {
                    return Ok((len, true));
                }
            }
        }
        let len = self
            .edge_path_length(p, tp, q, tq)
            .ok_or_else(|| anyhow!("no path on the surface between the landmarks"))?;
        Ok((len, false))
    }

    /// Walks the section of the surface with the plane through p with normal `plane` from
    /// p's triangle, both ways, to q; the shorter arc.
    fn section_length(&self, p: Point3<f64>, tp: usize, q: Point3<f64>, tq: usize, plane: Vector3<f64>) -> Option<f64> {
        let pos = &self.mesh.positions;
        let s: Vec<f64> = pos.iter().map(|x| (x - p).dot(&plane)).collect();
        // Vertices on the plane count as positive (symbolic perturbation): every triangle
        // is crossed on exactly zero or two edges.
        let crossing = |t: usize| -> Option<Crossing> {
            let tri = self.mesh.triangles[t];
            let mut out = [((0, 0), Point3::origin()); 2];
            let mut n = 0;
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                let (sa, sb) = (s[a as usize], s[b as usize]);
                if (sa >= 0.0) != (sb >= 0.0) {
                    let f = sa / (sa - sb);
                    let x = pos[a as usize] + (pos[b as usize] - pos[a as usize]) * f;
                    if n < 2 {
                        out[n] = (edge_key(a, b), x);
                    }
                    n += 1;
                }
            }
            (n == 2).then_some(out)
        };
        let tol = 1e-7 * (1.0 + (q - p).norm());
        // Start triangle: p's own, or (p on a vertex or edge) a neighbour the section
        // passes through p in.
        let mut start: Option<(f64, usize, Crossing)> = None;
        let tri_p = self.mesh.triangles[tp];
        let candidates =
            std::iter::once(tp as u32).chain(tri_p.iter().flat_map(|&v| self.topology.triangles_at(v).iter().copied()));
        for t in candidates {
            if let Some(c) = crossing(t as usize) {
                let d = segment_distance(&p, &c[0].1, &c[1].1);
                if start.as_ref().is_none_or(|(bd, _, _)| d < *bd) {
                    start = Some((d, t as usize, c));
                }
            }
        }
        let (_, t0, c0) = start?;
        if t0 == tq || segment_distance(&q, &c0[0].1, &c0[1].1) < tol {
            return Some((q - p).norm());
        }
        let walk = |exit: usize| -> Option<f64> {
            let (mut edge, mut at) = c0[exit];
            let mut len = (at - p).norm();
            let mut cur = t0;
            for _ in 0..self.mesh.triangles.len() {
                let tris = self.topology.edge_pair(&self.mesh.triangles, edge)?;
                let next = if tris[0] as usize == cur { tris[1] } else { tris[0] } as usize;
                if next == t0 {
                    return None;
                }
                let c = crossing(next)?;
                let out = if c[0].0 == edge { c[1] } else { c[0] };
                if next == tq || segment_distance(&q, &at, &out.1) < tol {
                    return Some(len + (q - at).norm());
                }
                len += (out.1 - at).norm();
                (edge, at, cur) = (out.0, out.1, next);
            }
            None
        };
        match (walk(0), walk(1)) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// Fallback: Dijkstra on the edge graph from p's triangle corners to q's.
    fn edge_path_length(&self, p: Point3<f64>, tp: usize, q: Point3<f64>, tq: usize) -> Option<f64> {
        let pos = &self.mesh.positions;
        let mut dist = vec![f64::INFINITY; pos.len()];
        let mut heap = BinaryHeap::new();
        for &v in &self.mesh.triangles[tp] {
            let d = (pos[v as usize] - p).norm();
            if d < dist[v as usize] {
                dist[v as usize] = d;
                heap.push(Queued(d, v));
            }
        }
        let targets = self.mesh.triangles[tq];
        let mut best = f64::INFINITY;
        while let Some(Queued(d, v)) = heap.pop() {
            if d > dist[v as usize] || d >= best {
                continue;
            }
            if targets.contains(&v) {
                best = best.min(d + (q - pos[v as usize]).norm());
            }
            for &t in self.topology.triangles_at(v) {
                for &w in &self.mesh.triangles[t as usize] {
                    let nd = d + (pos[w as usize] - pos[v as usize]).norm();
                    if nd < dist[w as usize] {
                        dist[w as usize] = nd;
                        heap.push(Queued(nd, w));
                    }
                }
            }
        }
        best.is_finite().then_some(best)
    }
}

/// Checks a landmark count against a measurement kind (for callers building their own
/// definitions).
pub fn check(def: &MeasurementDef) -> Result<()> {
    let n = def.landmarks.len();
    match def.kind {
        Kind::Angle if n != 3 => bail!("{}: an angle needs 3 landmarks", def.id),
        Kind::Tangential if n < 2 => bail!("{}: a tangential distance needs at least 2 landmarks", def.id),
        Kind::Angle | Kind::Tangential => {}
        _ if n != 2 => bail!("{}: needs 2 landmarks", def.id),
        Kind::Inclination if def.reference_axis.is_none() => bail!("{}: inclination without reference", def.id),
        _ => {}
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::population::landmarks::FEATURE_POINTS;
    use std::collections::HashSet;
    use std::path::Path;

    fn def(
        kind: Kind,
        landmarks: &'static [&'static str],
        reference: Option<Reference>,
        mirrored: bool,
    ) -> MeasurementDef {
        let mut d = m("test", "test", Nose, kind, landmarks, mirrored, "");
        d.reference_axis = reference;
        d
    }

    fn lookup<'a>(points: &'a [(&'static str, Point3<f64>)]) -> impl Fn(&str) -> Option<Point3<f64>> + 'a {
        move |name| points.iter().find(|(n, _)| *n == name).map(|(_, p)| *p)
    }

    /// Icosphere of radius `r`: the icosahedron midpoint-subdivided `levels` times, projected.
    fn sphere(r: f64, levels: usize) -> Mesh {
        let g = (1.0 + 5f64.sqrt()) / 2.0;
        let v = [
            [-1.0, g, 0.0],
            [1.0, g, 0.0],
            [-1.0, -g, 0.0],
            [1.0, -g, 0.0],
            [0.0, -1.0, g],
            [0.0, 1.0, g],
            [0.0, -1.0, -g],
            [0.0, 1.0, -g],
            [g, 0.0, -1.0],
            [g, 0.0, 1.0],
            [-g, 0.0, -1.0],
            [-g, 0.0, 1.0],
        ];
        let f: Vec<[u32; 3]> = vec![
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        let base: Vec<Point3<f64>> = v.iter().map(|&[x, y, z]| Point3::new(x, y, z)).collect();
        let h = Hierarchy::new(12, &f, levels);
        let pos = h.midpoints(&base, levels).into_iter().map(|p| Point3::from(p.coords.normalize() * r)).collect();
        Mesh::new(pos, h.triangles[levels].clone())
    }

    /// Open cylinder around the y axis.
    fn cylinder(r: f64, columns: usize, rows: usize, height: f64) -> Mesh {
        let mut pos = Vec::new();
        for j in 0..=rows {
            let y = -height / 2.0 + height * j as f64 / rows as f64;
            for i in 0..columns {
                let a = std::f64::consts::TAU * i as f64 / columns as f64;
                pos.push(Point3::new(r * a.cos(), y, r * a.sin()));
            }
        }
        let mut tris = Vec::new();
        for j in 0..rows {
            for i in 0..columns {
                let (a, b) = ((j * columns + i) as u32, (j * columns + (i + 1) % columns) as u32);
                let (c, d) = (a + columns as u32, b + columns as u32);
                tris.push([a, c, b]);
                tris.push([b, c, d]);
            }
        }
        Mesh::new(pos, tris)
    }

    /// The flat adjacency lists what a vector per vertex and a map of vectors per edge
    /// (built as before) list, in the same order: on a closed sphere, an open cylinder
    /// (boundary edges), and triangles with a repeated corner and an edge of three.
    #[test]
    fn topology_matches_per_vertex_and_per_edge_lists() {
        let odd = vec![[0, 1, 2], [0, 0, 1], [1, 0, 3], [0, 1, 4], [2, 2, 2], [4, 3, 1]];
        for triangles in [sphere(1.0, 2).triangles, cylinder(1.0, 7, 3, 1.0).triangles, odd] {
            let n = triangles.iter().flatten().max().map_or(0, |&v| v as usize + 1);
            let mut by_vertex = vec![Vec::new(); n];
            let mut by_edge: HashMap<(u32, u32), Vec<u32>> = HashMap::new();
            for (t, tri) in triangles.iter().enumerate() {
                for k in 0..3 {
                    by_edge.entry(edge_key(tri[k], tri[(k + 1) % 3])).or_default().push(t as u32);
                    by_vertex[tri[k] as usize].push(t as u32);
                }
            }
            let topology = Topology::new(n, &triangles);
            for (v, list) in by_vertex.iter().enumerate() {
                assert_eq!(topology.triangles_at(v as u32), list.as_slice(), "vertex {v}");
            }
            for (&edge, list) in &by_edge {
                let want = (list.len() == 2).then(|| [list[0], list[1]]);
                assert_eq!(topology.edge_pair(&triangles, edge), want, "edge {edge:?}");
            }
            assert_eq!(topology.edge_pair(&triangles, (0, n as u32 + 5)), None);
            assert_eq!(topology.edge_pair(&triangles, (n as u32 + 5, n as u32 + 6)), None);
        }
    }

    fn on_triangle(mesh: &Mesh, t: usize, w: [f64; 3]) -> Point3<f64> {
        let [a, b, c] = mesh.corners(t);
        Point3::from(a.coords * w[0] + b.coords * w[1] + c.coords * w[2])
    }

    fn generic() -> GenericModel {
        GenericModel::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("models/generic")).expect("generic model")
    }

    /// Landmarks and level-2 (flat) mesh of the generic model.
    fn generic_level2(g: &GenericModel) -> (Vec<Point3<f64>>, Mesh) {
        let h = Hierarchy::new(g.mesh.vertex_count(), &g.mesh.triangles, 2);
        let pos = h.midpoints(&g.mesh.positions, 2);
        let lms = landmarks_on_level(g, &h, 2, &pos);
        (lms, Mesh::new(pos, h.triangles[2].clone()))
    }

    #[test]
    fn counts_and_unique_ids() {
        let counts: Vec<usize> = Region::FEATURES.iter().map(|&r| of_feature(r).count()).collect();
        assert_eq!(counts, [13, 20, 12, 7]);
        let ids: HashSet<&str> = MEASUREMENTS.iter().map(|d| d.id).collect();
        assert_eq!(ids.len(), 52);
        for d in &MEASUREMENTS {
            check(d).unwrap();
            assert_eq!(by_id(d.id), Some(d));
            assert_eq!(
                d.unit,
                if matches!(d.kind, Kind::Inclination | Kind::Angle) { Unit::Degrees } else { Unit::Mm }
            );
            assert!(d.id.chars().all(|c| c.is_ascii_lowercase() || c == '_'), "{}", d.id);
            assert!(!d.note.is_empty(), "{}", d.id);
        }
        assert!(by_id("no_such").is_none());
    }

    #[test]
    fn nose_is_table_1() {
        use Kind::*;
        let table: [(&str, &[&str], Kind); 20] = [
            ("nasal_root_width", &["mf", "mf"], Shortest),
            ("nose_width", &["al", "al"], Shortest),
            ("alar_base_width", &["sbal", "sbal"], Shortest),
            ("nostril_floor_width", &["sbal", "sn"], Shortest),
            ("nasal_tip_protrusion", &["sn", "prn"], AxialZ),
            ("nasal_root_depth", &["en", "se"], AxialZ),
            ("nasal_root_slope", &["en", "se"], Tangential),
            ("ala_length", &["al", "prn"], Shortest),
            ("nasal_bridge_angle", &["al", "mf"], Inclination),
            ("nose_height", &["n", "sn"], AxialY),
            ("nasal_bridge_length", &["n", "prn"], Shortest),
            ("ala_surface_length", &["al", "prn"], Tangential),
            ("alar_point_subnasale_length", &["al", "sn"], Shortest),
            ("nasal_bridge_inclination", &["n", "prn"], Inclination),
            ("columella_inclination", &["sn", "prn"], Inclination),
            ("alar_slope_inclination", &["al", "prn"], Inclination),
            ("nasofrontal_angle", &["n", "se", "prn"], Angle),
            ("ala_slope_angle", &["al", "prn", "al"], Angle),
            ("nasal_tip_angle", &["se", "prn", "sn"], Angle),
            ("nasolabial_angle", &["prn", "sn", "ls"], Angle),
        ];
        let nose: Vec<&MeasurementDef> = of_feature(Nose).collect();
        for (d, (id, lms, kind)) in nose.iter().zip(table) {
            assert_eq!((d.id, d.kind), (id, kind));
            let bases: Vec<&str> =
                d.landmarks.iter().map(|n| n.strip_suffix("_l").or(n.strip_suffix("_r")).unwrap_or(n)).collect();
            assert_eq!(bases, lms, "{id}");
        }
        let count = |k: Kind| nose.iter().filter(|d| d.kind == k).count();
        assert_eq!(count(Shortest), 7);
        assert_eq!(count(AxialX) + count(AxialY) + count(AxialZ), 3);
        assert_eq!(count(Tangential), 2);
        assert_eq!(count(Inclination), 4);
        assert_eq!(count(Angle), 4);
    }

    #[test]
    fn landmarks_exist() {
        let names: HashSet<&str> = FEATURE_POINTS.iter().map(|l| l.name).collect();
        for d in &MEASUREMENTS {
            for n in d.landmarks {
                assert!(names.contains(n), "{}: {n}", d.id);
                if d.mirrored {
                    assert!(names.contains(mirror_name(n).as_str()), "{}: mirror of {n}", d.id);
                }
            }
            if d.mirrored {
                assert!(d.landmarks.iter().any(|n| n.ends_with("_l")), "{} mirrored without a left landmark", d.id);
                assert!(!d.landmarks.iter().any(|n| n.ends_with("_r")), "{} mirrored with a right landmark", d.id);
            }
        }
    }

    #[test]
    fn shortest_axial_angle() {
        let mesh = Mesh::default();
        let pts =
            [("a", Point3::new(1.0, 2.0, 3.0)), ("b", Point3::new(4.0, 6.0, -9.0)), ("c", Point3::new(1.0, 2.0, 8.0))];
        let lm = lookup(&pts);
        let v = |kind, lms: &'static [&'static str]| measure(&def(kind, lms, None, false), &lm, &mesh).unwrap();
        assert!((v(Kind::Shortest, &["a", "b"]) - 13.0).abs() < 1e-12);
        assert!((v(Kind::AxialX, &["a", "b"]) - 3.0).abs() < 1e-12);
        assert!((v(Kind::AxialY, &["b", "a"]) - 4.0).abs() < 1e-12);
        // Signed along z: b lies 12 behind a, c 5 ahead of it.
        assert!((v(Kind::AxialZ, &["a", "b"]) + 12.0).abs() < 1e-12);
        assert!((v(Kind::AxialZ, &["a", "c"]) - 5.0).abs() < 1e-12);
        let pts =
            [("a", Point3::new(5.0, 1.0, 1.0)), ("b", Point3::new(1.0, 1.0, 1.0)), ("c", Point3::new(1.0, 1.0, 7.0))];
        let lm = lookup(&pts);
        let right = measure(&def(Kind::Angle, &["a", "b", "c"], None, false), &lm, &mesh).unwrap();
        assert!((right - 90.0).abs() < 1e-9, "{right}");
        let pts =
            [("a", Point3::new(0.0, 0.0, 0.0)), ("b", Point3::new(1.0, 0.0, 0.0)), ("c", Point3::new(-1.0, 1.0, 0.0))];
        let obtuse = measure(&def(Kind::Angle, &["b", "a", "c"], None, false), &lookup(&pts), &mesh).unwrap();
        assert!((obtuse - 135.0).abs() < 1e-9);
        // Wrong landmark counts and missing landmarks are errors.
        assert!(measure(&def(Kind::Angle, &["a", "b"], None, false), &lm, &mesh).is_err());
        assert!(measure(&def(Kind::Shortest, &["a", "zz"], None, false), &lm, &mesh).is_err());
    }

    #[test]
    fn inclinations() {
        let mesh = Mesh::default();
        let o = Point3::origin();
        let incl = |p: Point3<f64>, r: Reference| {
            measure(&def(Kind::Inclination, &["a", "b"], Some(r), false), &lookup(&[("a", o), ("b", p)]), &mesh)
                .unwrap()
        };
        // A 45° line down and forwards in profile; x is ignored by the projection.
        assert!((incl(Point3::new(7.0, -1.0, 1.0), SagittalVertical) - 45.0).abs() < 1e-9);
        assert!((incl(Point3::new(0.0, -2.0, 0.0), SagittalVertical)).abs() < 1e-9);
        assert!((incl(Point3::new(0.0, 1.0, 1.0), SagittalVertical) - 135.0).abs() < 1e-9);
        assert!((incl(Point3::new(0.0, -1.0, -1.0), SagittalVertical) + 45.0).abs() < 1e-9);
        // Eye fissure: en→ex 45° above the lateral horizontal; z is ignored.
        assert!((incl(Point3::new(2.0, 2.0, -5.0), CoronalHorizontal) - 45.0).abs() < 1e-9);
        assert!((incl(Point3::new(3.0, -3.0f64.sqrt(), 0.0), CoronalHorizontal) + 30.0).abs() < 1e-9);
        // Side wall of the nose: up and medially (−x on the left).
        assert!((incl(Point3::new(-1.0, 1.0, 0.0), CoronalVertical) - 45.0).abs() < 1e-9);
        // Mirrored: the right side (lateral = −x) gives the same value for a symmetric face.
        let pts = [
            ("en_l", Point3::new(15.0, 0.0, 0.0)),
            ("ex_l", Point3::new(45.0, 3.0, -10.0)),
            ("en_r", Point3::new(-15.0, 0.0, 0.0)),
            ("ex_r", Point3::new(-45.0, 3.0, -10.0)),
        ];
        let d = def(Kind::Inclination, &["en_l", "ex_l"], Some(CoronalHorizontal), true);
        let v = measure(&d, &lookup(&pts), &mesh).unwrap();
        assert!((v - 0.1f64.atan().to_degrees()).abs() < 1e-9, "{v}");
        // A mirrored distance is the mean of both sides.
        let pts = [
            ("en_l", Point3::new(15.0, 0.0, 0.0)),
            ("ex_l", Point3::new(45.0, 0.0, 0.0)),
            ("en_r", Point3::new(-15.0, 0.0, 0.0)),
            ("ex_r", Point3::new(-55.0, 0.0, 0.0)),
        ];
        let v = measure(&def(Kind::Shortest, &["en_l", "ex_l"], None, true), &lookup(&pts), &mesh).unwrap();
        assert!((v - 35.0).abs() < 1e-12);
    }

    #[test]
    fn tangential_on_sphere_is_the_great_circle_arc() {
        let r = 80.0;
        let mesh = sphere(r, 4);
        let pairs = [(10usize, 2000usize), (5, 1500), (123, 4000), (700, 701), (42, 3333)];
        for (ta, tb) in pairs {
            let p = on_triangle(&mesh, ta, [0.2, 0.3, 0.5]);
            let q = on_triangle(&mesh, tb, [0.6, 0.1, 0.3]);
            let arc = r * p.coords.angle(&q.coords);
            let pts = [("p", p), ("q", q)];
            let t = measure(&def(Kind::Tangential, &["p", "q"], None, false), &lookup(&pts), &mesh).unwrap();
            let s = (q - p).norm();
            assert!(t >= s - 1e-9, "tangential {t} < shortest {s}");
            assert!((t - arc).abs() < 0.02 * arc, "{ta}-{tb}: tangential {t}, arc {arc}");
            // The edge-graph fallback is longer but of the same order.
            let surf = Surface::new(&mesh);
            let e = surf.edge_path_length(p, ta, q, tb).unwrap();
            assert!(e >= s && e < 1.2 * arc + 5.0, "edge path {e}, arc {arc}");
        }
    }

    #[test]
    fn tangential_on_cylinder_and_chain() {
        let r = 50.0;
        let mesh = cylinder(r, 128, 10, 100.0);
        let angle = |p: Point3<f64>| p.z.atan2(p.x);
        // Same height (same triangle pattern, shifted by whole columns): a horizontal circle.
        for (ta, shift) in [(200usize, 20usize), (201, 50), (300, 63), (1220, 90), (1001, 127)] {
            let row = ta / 256 * 256;
            let tb = row + (ta - row + 2 * shift) % 256;
            let w = [0.25, 0.25, 0.5];
            let (p, q) = (on_triangle(&mesh, ta, w), on_triangle(&mesh, tb, w));
            assert!((p.y - q.y).abs() < 1e-9);
            let mut da = (angle(q) - angle(p)).abs();
            if da > std::f64::consts::PI {
                da = std::f64::consts::TAU - da;
            }
            let arc = r * da;
            let pts = [("p", p), ("q", q)];
            let t = measure(&def(Kind::Tangential, &["p", "q"], None, false), &lookup(&pts), &mesh).unwrap();
            assert!(t >= (q - p).norm());
            assert!((t - arc).abs() < 0.02 * arc, "tangential {t}, arc {arc}");
        }
        // A chain of three sums its two arcs; points on vertices are handled too.
        let v = |i: usize| mesh.positions[5 * 128 + i];
        let pts = [("a", v(0)), ("b", v(16)), ("c", v(32))];
        let t = measure(&def(Kind::Tangential, &["a", "b", "c"], None, false), &lookup(&pts), &mesh).unwrap();
        let arc = r * std::f64::consts::FRAC_PI_2;
        assert!((t - arc).abs() < 0.01 * arc, "chain {t}, arc {arc}");
    }

    #[test]
    fn landmarks_on_level_match_feature_positions() {
        let g = generic();
        let h = Hierarchy::new(g.mesh.vertex_count(), &g.mesh.triangles, 2);
        let level0 = landmarks_on_level(&g, &h, 0, &g.mesh.positions);
        let expected = g.feature_positions(&g.mesh.positions);
        assert_eq!(level0.len(), 86);
        for (a, b) in level0.iter().zip(&expected) {
            assert!((a - b).norm() < 1e-12);
        }
        for level in 1..=2 {
            let pos = h.midpoints(&g.mesh.positions, level);
            let on = landmarks_on_level(&g, &h, level, &pos);
            for ((a, b), fp) in on.iter().zip(&expected).zip(&g.feature_points) {
                assert!((a - b).norm() < 1e-9, "level {level} {}: {a} vs {b}", fp.name);
            }
        }
        // A deformed level 2 moves the landmarks with it (here a translation).
        let shift = Vector3::new(1.0, -2.0, 3.0);
        let pos: Vec<Point3<f64>> = h.midpoints(&g.mesh.positions, 2).iter().map(|p| p + shift).collect();
        for (a, b) in landmarks_on_level(&g, &h, 2, &pos).iter().zip(&expected) {
            assert!((a - (b + shift)).norm() < 1e-9);
        }
    }

    #[test]
    fn generic_model_measurements_are_plausible() {
        let g = generic();
        let (lms, mesh) = generic_level2(&g);
        let names = g.feature_names();
        let values = measure_all(&names, &lms, &mesh).unwrap();
        assert_eq!(values.len(), 52);
        let lm = |n: &str| names.iter().position(|x| *x == n).map(|i| lms[i]);
        for (d, v) in MEASUREMENTS.iter().zip(&values) {
            assert!(v.is_finite(), "{}", d.id);
            if d.unit == Unit::Mm {
                assert!(*v > 0.0, "{} = {v}", d.id);
            }
            if d.kind == Kind::Tangential {
                // Never shorter than the straight chain, and not absurdly longer.
                let straight: f64 = {
                    let side = |s: f64| -> f64 {
                        let p: Vec<Point3<f64>> = d
                            .landmarks
                            .iter()
                            .map(|n| lm(&if s < 0.0 { mirror_name(n) } else { n.to_string() }).unwrap())
                            .collect();
                        p.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
                    };
                    if d.mirrored {
                        (side(1.0) + side(-1.0)) / 2.0
                    } else {
                        side(1.0)
                    }
                };
                assert!(*v >= straight - 1e-9 && *v < 1.6 * straight, "{}: {v} vs straight {straight}", d.id);
            }
        }
        // Every tangential distance of the generic is a plane section, not the fallback.
        let surface = Surface::new(&mesh);
        for d in MEASUREMENTS.iter().filter(|d| d.kind == Kind::Tangential) {
            let sides: &[f64] = if d.mirrored { &[1.0, -1.0] } else { &[1.0] };
            for &side in sides {
                let p: Vec<Point3<f64>> = d
                    .landmarks
                    .iter()
                    .map(|n| lm(&if side < 0.0 { mirror_name(n) } else { n.to_string() }).unwrap())
                    .collect();
                for w in p.windows(2) {
                    let (_, section) = surface.tangential_detail(w[0], w[1]).unwrap();
                    assert!(section, "{} (side {side}) fell back to the edge graph", d.id);
                }
            }
        }
        let get = |id: &str| values[MEASUREMENTS.iter().position(|d| d.id == id).unwrap()];
        let within = |id: &str, lo: f64, hi: f64| {
            let v = get(id);
            assert!((lo..=hi).contains(&v), "{id} = {v}, expected {lo}..{hi}");
        };
        within("nose_width", 28.0, 42.0);
        within("mouth_width", 40.0, 60.0);
        within("intercanthal_width", 25.0, 42.0);
        within("biocular_width", 75.0, 100.0);
        within("nose_height", 45.0, 65.0);
        within("mandible_width", 85.0, 120.0);
        within("eye_fissure_inclination", -10.0, 15.0);
        within("nasal_bridge_inclination", 10.0, 50.0);
        within("nasolabial_angle", 70.0, 140.0);
        within("labiomental_angle", 90.0, 170.0);
        within("ala_slope_angle", 40.0, 120.0);
    }

    /// Writes docs/measurements.md:
    /// `cargo test --lib anthropometry::tests::write_measurements_doc -- --ignored`.
    #[test]
    #[ignore]
    fn write_measurements_doc() {
        let g = generic();
        let (lms, mesh) = generic_level2(&g);
        let values = measure_all(&g.feature_names(), &lms, &mesh).unwrap();
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/measurements.md");
        std::fs::write(&path, doc_text(&values)).unwrap();
        println!("wrote {}", path.display());
    }

    fn how(d: &MeasurementDef) -> String {
        let what = match d.kind {
            Kind::Shortest => "straight-line distance".to_string(),
            Kind::AxialX => "\\|Δx\\|".to_string(),
            Kind::AxialY => "\\|Δy\\|".to_string(),
            Kind::AxialZ => format!("z({}) − z({}), signed", d.landmarks[1], d.landmarks[0]),
            Kind::Tangential => "along the skin (plane section)".to_string(),
            Kind::Inclination => format!(
                "{}→{} {}",
                d.landmarks[0],
                d.landmarks[1],
                d.reference_axis.map(Reference::describe).unwrap_or("")
            ),
            Kind::Angle => format!("angle at {}", d.landmarks[1]),
        };
        format!("{what}; {}", d.note.replace('|', "\\|"))
    }

    fn doc_text(values: &[f64]) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(s, "# Anthropometric measurements (shape control parameters)\n");
        let _ = writeln!(
            s,
            "The 52 measurements of `src/anthropometry.rs` (`MEASUREMENTS`): the shape control parameters of \
             the four local feature models (paper §6.2), eyes 13, nose 20 (exactly Table 1, in its order: \
             left column, then right column), mouth 12, chin 7, defined after Farkas on the appendix A \
             landmarks (names as in `src/population/landmarks.rs`).\n"
        );
        let _ = writeln!(
            s,
            "Faces are measured in the standard posture (mm, +Y up, face towards +Z, subject's left = +X), \
             from the landmarks evaluated on the level-2 mesh (`landmarks_on_level`: the level-0 \
             triangle/barycentric of each feature point carried to its level-2 sub-triangle) and, for \
             tangential distances, on the level-2 surface itself.\n"
        );
        let _ = writeln!(s, "Kinds:\n");
        let _ = writeln!(s, "* **shortest** – Euclidean distance;");
        let _ = writeln!(s, "* **axial-x/y** – absolute difference of one coordinate; **axial-z** – signed, how far the second landmark lies ahead of the first (+z, forward), so that a receding chin does not read as a prominent one;");
        let _ = writeln!(
            s,
            "* **tangential** – length of the polyline where the surface meets the plane through both \
             landmarks that contains the mean of the (interpolated vertex) normals at them, walked from one \
             landmark's triangle to the other's (the shorter of the two ways round); a chain of three \
             landmarks is the sum of its two pairs. If the section cannot be walked (a boundary in the way, \
             degenerate plane) the shortest path on the edge graph is used instead;"
        );
        let _ = writeln!(
            s,
            "* **inclination** – signed angle of the directed landmark line (first → second), projected as \
             Farkas does on the sagittal (profile) or coronal (frontal) plane, against the reference axis \
             given;"
        );
        let _ = writeln!(s, "* **angle** – 3-D angle at the middle of three landmarks.\n");
        let _ = writeln!(
            s,
            "Bilateral measurements marked *mean of left and right* are measured with the `_l` landmarks \
             listed and again with their `_r` mirror partners (lateral/medial mirrored for coronal \
             inclinations), and averaged. The nasofrontal angle follows Table 1 (n–se–prn, at sellion), not \
             Farkas's g–n–prn, so it is larger than the published norms.\n"
        );
        let _ = writeln!(s, "## Definitions\n");
        let _ = writeln!(s, "| # | id | label | feature | kind | landmarks | unit | how measured |");
        let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
        for (i, d) in MEASUREMENTS.iter().enumerate() {
            let _ = writeln!(
                s,
                "| {} | `{}` | {} | {} | {} | {} | {} | {} |",
                i + 1,
                d.id,
                d.label,
                d.feature.name(),
                d.kind.name(),
                d.landmarks.join("–"),
                d.unit.symbol(),
                how(d)
            );
        }
        let _ = writeln!(s, "\n## Values on the generic model\n");
        let _ = writeln!(
            s,
            "Measured on the generic model `models/generic` (the population's mean head), flat level-2 \
             subdivision. Regenerate with\n\n```\ncargo test --lib anthropometry::tests::write_measurements_doc \
             -- --ignored\n```\n"
        );
        let _ = writeln!(s, "| id | feature | value | unit |");
        let _ = writeln!(s, "|---|---|---:|---|");
        for (d, v) in MEASUREMENTS.iter().zip(values) {
            let _ = writeln!(s, "| `{}` | {} | {:.2} | {} |", d.id, d.feature.name(), v, d.unit.symbol());
        }
        s
    }
}
