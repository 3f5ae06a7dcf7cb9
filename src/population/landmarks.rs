//! Facial feature points ("feature mask") on the MakeHuman hm08 base mesh.
//!
//! These are the 86 feature points of the face-synthesis feature mask (after
//! Zhang & Badler): points along the contours of the brows, eyes, nose, lips
//! and jaw, including every anthropometric landmark of the paper's appendix A
//! plus a few other classic Farkas landmarks (g, me, c, ac, zy, t, or).
//! Names are snake_case Farkas ids, `_l`/`_r` = the subject's left/right,
//! midline points carry no suffix.
//!
//! Each landmark is one vertex index of the hm08 `body` group (vertices
//! 0..=13379). hm08 is +Y up, face towards +Z, units decimetres; the subject's
//! left (MakeHuman "l-", e.g. `helper-l-eye`) is **+X**.
//!
//! How the vertices were chosen (scripts and renders: /tmp/lm/ at the time):
//! * midline points (`Mid` vertices, x = 0) from the sagittal profile chain:
//!   se = min z between brows and nose tip, prn = max z, g = max z above se,
//!   sl = min z between li and pg, pg = max z of the chin, me = lowest chin
//!   point, sn at the nasolabial angle, n 3 mm above se;
//! * the body mesh is closed: each eye opening is a pocket that dips into the
//!   eyeball; the lid margin is the inner edge loop of the opening (the ring of
//!   body vertices just outside the eyeball sphere). ex/ps/pi are its extreme
//!   points; en is the medial commissure where the two lid margins meet,
//!   medial to the caruncle "tongue";
//! * the mouth is slightly open and also closed into a mouth cavity; the
//!   vermilion borders come from the MakeHuman lips mask (mpfb_lips.jpg via
//!   the UV map), the fissure is the free margin of the upper lip, ch is the
//!   lateral end of the seam where upper and lower free margins meet;
//! * zy, temple, go, alar region were guided by the MakeHuman modelling
//!   targets (cheek-bones, forehead-temple, head-square), the jaw line is the
//!   edge loop gn..go, split by arc length;
//! * every point was checked visually on front/profile renders.
//!
//! Bilateral points: the left vertex was chosen, the right one is its partner
//! in `hm08.mirror`, so the pairs are exact mirror images.
//!
//! Every subject of the simulated population is hm08 deformed by morph
//! targets, which move vertices but never change the topology or the vertex
//! numbering, so a fixed vertex index is the same anatomical point on every
//! subject: the landmarks are in exact correspondence by construction.
//!
//! Base-mesh sizes (mm): en-en 35.3, ex-ex 87.0, al-al 34.6, ch-ch 49.3,
//! n-sn 56.5, zy-zy 129.7, go-go 102.5, ft-ft 110.4.

/// Facial region a feature point belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FeatureGroup {
    Eyes,
    Nose,
    Mouth,
    Chin,
    Other,
}

/// One feature point: a named vertex of the hm08 body mesh.
#[derive(Debug, Clone, Copy)]
pub struct LandmarkDef {
    /// snake_case Farkas id, `_l`/`_r` for the subject's left/right.
    pub name: &'static str,
    /// Vertex index in the hm08 base mesh (`body` group, < 13380).
    pub vertex: u32,
    pub group: FeatureGroup,
    /// Whether the point is one of the anthropometric landmarks of appendix A.
    pub appendix_a: bool,
    pub description: &'static str,
}

const fn lm(
    name: &'static str,
    vertex: u32,
    group: FeatureGroup,
    appendix_a: bool,
    description: &'static str,
) -> LandmarkDef {
    LandmarkDef { name, vertex, group, appendix_a, description }
}

use FeatureGroup::{Chin, Eyes, Mouth, Nose, Other};

/// The 86 feature points, in a fixed order (left before right for each pair).
pub const FEATURE_POINTS: [LandmarkDef; 86] = [
    lm(
        "sci_l",
        7002,
        Other,
        true,
        "superciliare: highest point of the upper margin of the middle of the eyebrow (left)",
    ),
    lm(
        "sci_r",
        229,
        Other,
        true,
        "superciliare: highest point of the upper margin of the middle of the eyebrow (right)",
    ),
    lm(
        "fz_l",
        6987,
        Eyes,
        true,
        "frontozygomaticus: most lateral point of the frontozygomatic suture (lateral orbital rim) (left)",
    ),
    lm(
        "fz_r",
        212,
        Eyes,
        true,
        "frontozygomaticus: most lateral point of the frontozygomatic suture (lateral orbital rim) (right)",
    ),
    lm(
        "ft_l",
        11803,
        Other,
        true,
        "frontotemporale: most medial point on the temporal crest of the frontal bone (left)",
    ),
    lm(
        "ft_r",
        5191,
        Other,
        true,
        "frontotemporale: most medial point on the temporal crest of the frontal bone (right)",
    ),
    lm("en_l", 7821, Eyes, true, "endocanthion: inner eye corner (medial commissure of the lid margins) (left)"),
    lm("en_r", 1129, Eyes, true, "endocanthion: inner eye corner (medial commissure of the lid margins) (right)"),
    lm("ex_l", 7754, Eyes, true, "exocanthion: outer eye corner (left)"),
    lm("ex_r", 1062, Eyes, true, "exocanthion: outer eye corner (right)"),
    lm("ps_l", 7748, Eyes, true, "palpebrale superius: highest point of the upper eyelid margin (left)"),
    lm("ps_r", 1056, Eyes, true, "palpebrale superius: highest point of the upper eyelid margin (right)"),
    lm("pi_l", 7761, Eyes, true, "palpebrale inferius: lowest point of the lower eyelid margin (left)"),
    lm("pi_r", 1069, Eyes, true, "palpebrale inferius: lowest point of the lower eyelid margin (right)"),
    lm(
        "mf_l",
        6888,
        Nose,
        true,
        "maxillofrontale: side of the nasal root on the medial orbital rim, above-medial to en (left)",
    ),
    lm(
        "mf_r",
        104,
        Nose,
        true,
        "maxillofrontale: side of the nasal root on the medial orbital rim, above-medial to en (right)",
    ),
    lm("sbal_l", 7054, Nose, true, "subalare: lower margin of the ala base where it meets the upper-lip skin (left)"),
    lm("sbal_r", 285, Nose, true, "subalare: lower margin of the ala base where it meets the upper-lip skin (right)"),
    lm("al_l", 11669, Nose, true, "alare: most lateral point of the ala (left)"),
    lm("al_r", 5051, Nose, true, "alare: most lateral point of the ala (right)"),
    lm("ch_l", 7188, Mouth, true, "cheilion: mouth corner (left)"),
    lm("ch_r", 428, Mouth, true, "cheilion: mouth corner (right)"),
    lm(
        "cph_l",
        7215,
        Mouth,
        true,
        "crista philtri: philtrum ridge point on the upper vermilion border (Cupid's bow peak) (left)",
    ),
    lm(
        "cph_r",
        456,
        Mouth,
        true,
        "crista philtri: philtrum ridge point on the upper vermilion border (Cupid's bow peak) (right)",
    ),
    lm("ls_lat_l", 11956, Mouth, true, "labiale superius lateralis: upper vermilion border directly below sbal (left)"),
    lm("ls_lat_r", 5354, Mouth, true, "labiale superius lateralis: upper vermilion border directly below sbal (right)"),
    lm("go_l", 7460, Chin, true, "gonion: most lateral point of the mandible angle (left)"),
    lm("go_r", 740, Chin, true, "gonion: most lateral point of the mandible angle (right)"),
    lm("go_lat_l", 11901, Chin, true, "gonion lateralis: jaw line halfway between gonion and the chin (left)"),
    lm("go_lat_r", 5295, Chin, true, "gonion lateralis: jaw line halfway between gonion and the chin (right)"),
    lm("n", 136, Nose, true, "nasion: midpoint of the nasofrontal suture, just above se"),
    lm("se", 132, Nose, true, "sellion: deepest midline point of the nasofrontal angle"),
    lm("prn", 297, Nose, true, "pronasale: most protruded point of the nose tip"),
    lm("sn", 343, Nose, true, "subnasale: junction of columella and upper lip"),
    lm("ls", 455, Mouth, true, "labiale superius: midpoint of the upper vermilion border"),
    lm("li", 492, Mouth, true, "labiale inferius: midpoint of the lower vermilion border"),
    lm("sto", 474, Mouth, true, "stomion: midpoint of the lip fissure (free margin of the upper lip)"),
    lm("sl", 724, Chin, true, "sublabiale: deepest midline point of the labiomental sulcus"),
    lm("pg", 5162, Chin, true, "pogonion: most anterior midline point of the chin"),
    lm("gn", 5296, Chin, true, "gnathion: lowest anterior midline point of the chin on the mandible border"),
    lm("g", 237, Other, false, "glabella: most prominent midline point between the brows"),
    lm("me", 747, Chin, false, "menton: lowest point of the chin in profile, just behind gn"),
    lm("c", 312, Nose, false, "columella: midpoint of the columella between prn and sn"),
    lm("ac_l", 11753, Nose, false, "alar curvature point: most posterior-lateral point of the alar crease (left)"),
    lm("ac_r", 5139, Nose, false, "alar curvature point: most posterior-lateral point of the alar crease (right)"),
    lm("zy_l", 11794, Other, false, "zygion: most lateral point of the zygomatic arch, in front of the ear (left)"),
    lm("zy_r", 5182, Other, false, "zygion: most lateral point of the zygomatic arch, in front of the ear (right)"),
    lm("t_l", 12076, Other, false, "tragion: notch just above the tragus of the ear (left)"),
    lm("t_r", 5477, Other, false, "tragion: notch just above the tragus of the ear (right)"),
    lm("or_l", 6918, Eyes, false, "orbitale: lowest point of the lower orbital rim, below pi (left)"),
    lm("or_r", 140, Eyes, false, "orbitale: lowest point of the lower orbital rim, below pi (right)"),
    lm("brow_medial_l", 7006, Other, false, "medial end of the eyebrow (left)"),
    lm("brow_medial_r", 233, Other, false, "medial end of the eyebrow (right)"),
    lm("brow_mid_lateral_l", 7004, Other, false, "eyebrow upper margin between sci and brow_lateral (left)"),
    lm("brow_mid_lateral_r", 231, Other, false, "eyebrow upper margin between sci and brow_lateral (right)"),
    lm("brow_lateral_l", 11869, Other, false, "lateral end (tail) of the eyebrow (left)"),
    lm("brow_lateral_r", 5261, Other, false, "lateral end (tail) of the eyebrow (right)"),
    lm("eye_upper_medial_l", 7766, Eyes, false, "upper lid margin between en and ps (left)"),
    lm("eye_upper_medial_r", 1074, Eyes, false, "upper lid margin between en and ps (right)"),
    lm("eye_upper_lateral_l", 7749, Eyes, false, "upper lid margin between ps and ex (left)"),
    lm("eye_upper_lateral_r", 1057, Eyes, false, "upper lid margin between ps and ex (right)"),
    lm("eye_lower_medial_l", 7763, Eyes, false, "lower lid margin between en and pi (left)"),
    lm("eye_lower_medial_r", 1071, Eyes, false, "lower lid margin between en and pi (right)"),
    lm("eye_lower_lateral_l", 7759, Eyes, false, "lower lid margin between pi and ex (left)"),
    lm("eye_lower_lateral_r", 1067, Eyes, false, "lower lid margin between pi and ex (right)"),
    lm("upper_lip_lateral_l", 7170, Mouth, false, "upper vermilion border halfway between ls_lat and ch (left)"),
    lm("upper_lip_lateral_r", 410, Mouth, false, "upper vermilion border halfway between ls_lat and ch (right)"),
    lm("lower_lip_medial_l", 7241, Mouth, false, "lower vermilion border 1/3 of the way from li to ch (left)"),
    lm("lower_lip_medial_r", 486, Mouth, false, "lower vermilion border 1/3 of the way from li to ch (right)"),
    lm("lower_lip_lateral_l", 7166, Mouth, false, "lower vermilion border 2/3 of the way from li to ch (left)"),
    lm("lower_lip_lateral_r", 406, Mouth, false, "lower vermilion border 2/3 of the way from li to ch (right)"),
    lm("fissure_l", 11964, Mouth, false, "lip fissure halfway between sto and ch (left)"),
    lm("fissure_r", 5362, Mouth, false, "lip fissure halfway between sto and ch (right)"),
    lm("jaw_l", 7462, Chin, false, "jaw line halfway between go and go_lat (left)"),
    lm("jaw_r", 742, Chin, false, "jaw line halfway between go and go_lat (right)"),
    lm("jaw_front_l", 11899, Chin, false, "jaw line halfway between go_lat and gn (left)"),
    lm("jaw_front_r", 5293, Chin, false, "jaw line halfway between go_lat and gn (right)"),
    lm("jaw_upper_l", 7692, Chin, false, "posterior ramus edge halfway between go and the ear lobe (left)"),
    lm("jaw_upper_r", 998, Chin, false, "posterior ramus edge halfway between go and the ear lobe (right)"),
    lm("cheek_l", 11789, Other, false, "cheek contour below zy at nostril height (left)"),
    lm("cheek_r", 5177, Other, false, "cheek contour below zy at nostril height (right)"),
    lm("temple_l", 7034, Other, false, "forehead side at brow height, lateral to ft (left)"),
    lm("temple_r", 265, Other, false, "forehead side at brow height, lateral to ft (right)"),
    lm("nose_ridge", 164, Nose, false, "nasal ridge midline point halfway between se and prn"),
    lm("supratip", 294, Nose, false, "midline point just above prn (supratip)"),
    lm("forehead", 5192, Other, false, "midline forehead point halfway between g and the hairline"),
];

/// Looks a feature point up by name.
pub fn by_name(name: &str) -> Option<&'static LandmarkDef> {
    FEATURE_POINTS.iter().find(|l| l.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    const APPENDIX_A_BILATERAL: [&str; 15] =
        ["sci", "fz", "ft", "en", "ex", "ps", "pi", "mf", "sbal", "al", "ch", "cph", "ls_lat", "go", "go_lat"];
    const APPENDIX_A_MIDLINE: [&str; 10] = ["n", "se", "prn", "sn", "ls", "li", "sto", "sl", "pg", "gn"];

    #[test]
    fn names_are_unique() {
        let names: HashSet<&str> = FEATURE_POINTS.iter().map(|l| l.name).collect();
        assert_eq!(names.len(), 86);
    }

    #[test]
    fn appendix_a_complete() {
        for base in APPENDIX_A_BILATERAL {
            for side in ["_l", "_r"] {
                let name = format!("{base}{side}");
                let l = by_name(&name).unwrap_or_else(|| panic!("missing {name}"));
                assert!(l.appendix_a, "{name} should be flagged appendix A");
            }
        }
        for name in APPENDIX_A_MIDLINE {
            let l = by_name(name).unwrap_or_else(|| panic!("missing {name}"));
            assert!(l.appendix_a, "{name} should be flagged appendix A");
        }
        let n = FEATURE_POINTS.iter().filter(|l| l.appendix_a).count();
        assert_eq!(n, 2 * APPENDIX_A_BILATERAL.len() + APPENDIX_A_MIDLINE.len());
        assert_eq!(n, 40);
    }

    #[test]
    fn vertices_in_body_and_distinct() {
        let mut seen = HashSet::new();
        for l in FEATURE_POINTS.iter() {
            assert!(l.vertex < 13380, "{} not in body group", l.name);
            assert!(seen.insert(l.vertex), "{} shares a vertex", l.name);
        }
    }

    #[test]
    fn pairs_are_complete_and_ordered() {
        for (i, l) in FEATURE_POINTS.iter().enumerate() {
            if let Some(base) = l.name.strip_suffix("_l") {
                let r = &FEATURE_POINTS[i + 1];
                assert_eq!(r.name, format!("{base}_r"));
                assert_eq!(r.group, l.group);
                assert_eq!(r.appendix_a, l.appendix_a);
            }
            if let Some(base) = l.name.strip_suffix("_r") {
                assert!(i > 0 && FEATURE_POINTS[i - 1].name == format!("{base}_l"));
            }
        }
    }

    #[test]
    fn lookup() {
        assert_eq!(by_name("prn").map(|l| l.vertex), Some(297));
        assert!(by_name("nonexistent").is_none());
    }
}
