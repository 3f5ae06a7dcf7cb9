//! The realism check of the population: anthropometric measurements taken on the true
//! surfaces, per sex, beside the published norms of `shared/anthropometry.md`.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use nalgebra::Point3;

use super::sampling::{Pose, Sex};

/// How a measurement is taken from the landmarks (in the standard posture).
#[derive(Debug, Clone, Copy)]
enum Kind {
    /// Straight-line distance; bilateral names average the two sides.
    Shortest(&'static str, &'static str),
    /// |Δz| between the two landmarks (depth).
    AxialZ(&'static str, &'static str),
    /// |Δy| between the two landmarks (height).
    AxialY(&'static str, &'static str),
    /// Widest x extent of the skull above the ears (eu–eu).
    HeadWidth,
    /// Largest distance from glabella to a midline point of the skull above the ears
    /// (g–op; lower down the neck would win).
    HeadLength,
    /// Distance between the front poles of the eyeballs (p–p).
    Interpupillary,
}

struct Norm {
    label: &'static str,
    landmarks: &'static str,
    kind: Kind,
    male: (f64, f64),
    female: (f64, f64),
    source: &'static str,
}

/// Norms quoted from `shared/anthropometry.md` (3DFN unless stated).
const NORMS: &[Norm] = &[
    Norm {
        label: "intercanthal width",
        landmarks: "en-en",
        kind: Kind::Shortest("en_l", "en_r"),
        male: (32.74, 2.90),
        female: (31.46, 2.70),
        source: "3DFN",
    },
    Norm {
        label: "biocular width",
        landmarks: "ex-ex",
        kind: Kind::Shortest("ex_l", "ex_r"),
        male: (88.85, 4.05),
        female: (85.64, 3.82),
        source: "3DFN",
    },
    Norm {
        label: "eye fissure length",
        landmarks: "ex-en",
        kind: Kind::Shortest("ex_*", "en_*"),
        male: (28.71, 1.95),
        female: (27.83, 1.97),
        source: "3DFN",
    },
    Norm {
        label: "eye fissure height",
        landmarks: "ps-pi",
        kind: Kind::Shortest("ps_*", "pi_*"),
        male: (11.55, 1.05),
        female: (11.94, 1.23),
        source: "HK",
    },
    Norm {
        label: "nose width",
        landmarks: "al-al",
        kind: Kind::Shortest("al_l", "al_r"),
        male: (35.91, 2.62),
        female: (32.67, 2.34),
        source: "3DFN",
    },
    Norm {
        label: "alar base width",
        landmarks: "sbal-sbal",
        kind: Kind::Shortest("sbal_l", "sbal_r"),
        male: (19.16, 2.62),
        female: (17.46, 2.26),
        source: "3DFN",
    },
    Norm {
        label: "nose height",
        landmarks: "n-sn",
        kind: Kind::Shortest("n", "sn"),
        male: (56.65, 3.93),
        female: (54.47, 3.56),
        source: "3DFN",
    },
    Norm {
        label: "nasal bridge length",
        landmarks: "n-prn",
        kind: Kind::Shortest("n", "prn"),
        male: (49.64, 3.88),
        female: (47.09, 3.40),
        source: "3DFN",
    },
    Norm {
        label: "nasal tip protrusion",
        landmarks: "sn-prn",
        kind: Kind::Shortest("sn", "prn"),
        male: (20.95, 1.97),
        female: (20.01, 1.83),
        source: "3DFN",
    },
    Norm {
        label: "ala length",
        landmarks: "ac-prn",
        kind: Kind::Shortest("ac_*", "prn"),
        male: (35.09, 2.21),
        female: (31.47, 1.83),
        source: "3DFN",
    },
    Norm {
        label: "nasal root depth",
        landmarks: "en-se",
        kind: Kind::AxialZ("en_*", "se"),
        male: (16.29, 2.20),
        female: (14.43, 1.82),
        source: "Farkas 1981",
    },
    Norm {
        label: "mouth width",
        landmarks: "ch-ch",
        kind: Kind::Shortest("ch_l", "ch_r"),
        male: (50.10, 3.84),
        female: (47.87, 3.54),
        source: "3DFN",
    },
    Norm {
        label: "upper lip height",
        landmarks: "sn-sto",
        kind: Kind::Shortest("sn", "sto"),
        male: (22.63, 2.54),
        female: (20.25, 2.44),
        source: "3DFN",
    },
    Norm {
        label: "upper vermilion height",
        landmarks: "ls-sto",
        kind: Kind::Shortest("ls", "sto"),
        male: (7.59, 1.61),
        female: (7.39, 1.41),
        source: "3DFN",
    },
    Norm {
        label: "lower vermilion height",
        landmarks: "sto-li",
        kind: Kind::Shortest("sto", "li"),
        male: (8.72, 2.12),
        female: (8.58, 1.74),
        source: "3DFN",
    },
    Norm {
        label: "philtrum length",
        landmarks: "sn-ls",
        kind: Kind::Shortest("sn", "ls"),
        male: (16.33, 2.49),
        female: (14.00, 2.35),
        source: "3DFN",
    },
    Norm {
        label: "philtrum width",
        landmarks: "cph-cph",
        kind: Kind::Shortest("cph_l", "cph_r"),
        male: (13.06, 1.74),
        female: (11.75, 1.71),
        source: "3DFN",
    },
    Norm {
        label: "cutaneous lower lip",
        landmarks: "li-sl",
        kind: Kind::Shortest("li", "sl"),
        male: (12.31, 2.51),
        female: (10.64, 2.16),
        source: "3DFN",
    },
    Norm {
        label: "face height",
        landmarks: "n-gn",
        kind: Kind::Shortest("n", "gn"),
        male: (126.64, 6.64),
        female: (118.03, 5.84),
        source: "3DFN",
    },
    Norm {
        label: "face height",
        landmarks: "se-me",
        kind: Kind::AxialY("se", "me"),
        male: (122.3, 6.7),
        female: (112.4, 6.0),
        source: "ANSUR II W",
    },
    Norm {
        label: "face width",
        landmarks: "zy-zy",
        kind: Kind::Shortest("zy_l", "zy_r"),
        male: (137.12, 6.27),
        female: (130.09, 5.30),
        source: "3DFN",
    },
    Norm {
        label: "mandible width",
        landmarks: "go-go",
        kind: Kind::Shortest("go_l", "go_r"),
        male: (103.69, 7.10),
        female: (96.96, 6.48),
        source: "3DFN",
    },
    Norm {
        label: "forehead width",
        landmarks: "ft-ft",
        kind: Kind::Shortest("ft_l", "ft_r"),
        male: (110.41, 8.37),
        female: (105.69, 7.83),
        source: "3DFN",
    },
    Norm {
        label: "head width",
        landmarks: "eu-eu",
        kind: Kind::HeadWidth,
        male: (154.0, 5.3),
        female: (147.1, 4.7),
        source: "ANSUR II W",
    },
    Norm {
        label: "head length",
        landmarks: "g-op",
        kind: Kind::HeadLength,
        male: (199.9, 6.7),
        female: (188.8, 6.6),
        source: "ANSUR II W",
    },
    Norm {
        label: "interpupillary distance",
        landmarks: "p-p",
        kind: Kind::Interpupillary,
        male: (63.3, 3.1),
        female: (60.2, 3.2),
        source: "ANSUR II W",
    },
];

/// What the report needs of one subject, in the standard (unposed) frame.
pub struct TrueHead {
    pub sex: Sex,
    pub landmarks: HashMap<String, Point3<f64>>,
    pub skin: Vec<Point3<f64>>,
    pub pupils: [Point3<f64>; 2],
}

fn measure(kind: Kind, head: &TrueHead) -> Result<f64> {
    let get = |n: &str| head.landmarks.get(n).copied().with_context(|| format!("landmark {n} missing"));
    // "x_*" means: measure both sides and average.
    let sides = |a: &str, b: &str, f: &dyn Fn(Point3<f64>, Point3<f64>) -> f64| -> Result<f64> {
        if a.ends_with("_*") || b.ends_with("_*") {
            let mut sum = 0.0;
            for s in ["l", "r"] {
                sum += f(get(&a.replace('*', s))?, get(&b.replace('*', s))?);
            }
            Ok(sum / 2.0)
        } else {
            Ok(f(get(a)?, get(b)?))
        }
    };
    // The ear's top is some 30 mm above the tragion; euryon lies above it.
    let tragion = (get("t_l")?.y + get("t_r")?.y) / 2.0;
    let above_ears = tragion + 35.0;
    match kind {
        Kind::Shortest(a, b) => sides(a, b, &|p, q| (p - q).norm()),
        Kind::AxialZ(a, b) => sides(a, b, &|p, q| (p.z - q.z).abs()),
        Kind::AxialY(a, b) => sides(a, b, &|p, q| (p.y - q.y).abs()),
        Kind::HeadWidth => {
            let xs = head.skin.iter().filter(|p| p.y > above_ears);
            let (lo, hi) = xs.fold((f64::MAX, f64::MIN), |(lo, hi), p| (lo.min(p.x), hi.max(p.x)));
            Ok(hi - lo)
        }
        Kind::HeadLength => {
            let g = get("g")?;
            Ok(head
                .skin
                .iter()
                .filter(|p| p.x.abs() < 8.0 && p.y > tragion)
                .map(|p| (p - g).norm())
                .fold(0.0, f64::max))
        }
        Kind::Interpupillary => Ok((head.pupils[0] - head.pupils[1]).norm()),
    }
}

/// Reads what the report needs from a population folder's truth files.
pub fn load_true_heads(dir: &Path, eye_vertices: &[Vec<u32>; 2], skin_vertices: &[u32]) -> Result<Vec<TrueHead>> {
    super::subject_ids(dir)?
        .iter()
        .map(|id| {
            let sub = dir.join(id);
            let spec: serde_json::Value = serde_json::from_slice(&std::fs::read(sub.join("subject.json"))?)?;
            let pose: Pose = serde_json::from_value(spec["pose"].clone())?;
            let sex: Sex = serde_json::from_value(spec["sex"].clone())?;
            let unpose = pose.isometry().inverse();
            let names: Vec<&str> = super::landmarks::FEATURE_POINTS.iter().map(|d| d.name).collect();
            let points = crate::fit::parse_landmarks(&std::fs::read(sub.join("truth/landmarks.json"))?, &names)
                .with_context(|| format!("subject {id}: truth/landmarks.json"))?;
            let landmarks: HashMap<String, Point3<f64>> =
                names.iter().zip(points).map(|(n, p)| (n.to_string(), unpose * p)).collect();
            let surface = crate::mesh::Mesh::read_ply(&sub.join("truth/surface.ply"))?;
            let at = |i: u32| unpose * surface.positions[i as usize];
            let skin = skin_vertices.iter().map(|&i| at(i)).collect();
            let pole = |verts: &Vec<u32>| {
                verts.iter().map(|&i| at(i)).max_by(|a, b| a.z.total_cmp(&b.z)).unwrap_or(Point3::origin())
            };
            Ok(TrueHead { sex, landmarks, skin, pupils: [pole(&eye_vertices[0]), pole(&eye_vertices[1])] })
        })
        .collect::<Result<_>>()
        .with_context(|| format!("reading the truth of {}", dir.display()))
}

pub struct Row {
    pub label: String,
    pub landmarks: String,
    pub source: String,
    /// Per sex: (norm mean, norm sd, measured mean, measured sd, n).
    pub male: (f64, f64, f64, f64, usize),
    pub female: (f64, f64, f64, f64, usize),
}

impl Row {
    /// Mean within half a norm SD and SD between half and twice the norm's, both sexes.
    pub fn passes(&self) -> bool {
        [self.male, self.female]
            .iter()
            .all(|&(nm, ns, m, s, _)| (m - nm).abs() <= 0.5 * ns && s >= 0.5 * ns && s <= 2.0 * ns)
    }
}

pub fn rows(heads: &[TrueHead]) -> Result<Vec<Row>> {
    NORMS
        .iter()
        .map(|norm| {
            let stats = |sex: Sex, (nm, ns): (f64, f64)| -> Result<(f64, f64, f64, f64, usize)> {
                let values: Vec<f64> =
                    heads.iter().filter(|h| h.sex == sex).map(|h| measure(norm.kind, h)).collect::<Result<_>>()?;
                let n = values.len();
                let mean = values.iter().sum::<f64>() / n.max(1) as f64;
                let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n.max(2) - 1) as f64;
                Ok((nm, ns, mean, var.sqrt(), n))
            };
            Ok(Row {
                label: norm.label.to_string(),
                landmarks: norm.landmarks.to_string(),
                source: norm.source.to_string(),
                male: stats(Sex::Male, norm.male)?,
                female: stats(Sex::Female, norm.female)?,
            })
        })
        .collect()
}

pub fn markdown(rows: &[Row], population: &str) -> String {
    let mut s = String::new();
    let passing = rows.iter().filter(|r| r.passes()).count();
    let _ = writeln!(s, "# Population realism\n");
    let _ = writeln!(s, "Measured on the true surfaces of `{population}` (standard posture, mm) beside the norms of `shared/anthropometry.md`.");
    let _ = writeln!(s, "A row passes when, for both sexes, the mean is within 0.5 norm SD of the norm and the SD is between 0.5× and 2× the norm's.\n");
    let _ = writeln!(s, "**{passing} of {} measurements pass** (target: at least 12).\n", rows.len());
    let _ = writeln!(
        s,
        "| measurement | landmarks | source | men: norm | men: measured | women: norm | women: measured | pass |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for r in rows {
        let cell = |(nm, ns, m, sd, n): (f64, f64, f64, f64, usize)| {
            (format!("{nm:.2} ± {ns:.2}"), format!("{m:.2} ± {sd:.2} (n={n}, {:+.2} SD)", (m - nm) / ns))
        };
        let (mn, mm) = cell(r.male);
        let (fnm, fm) = cell(r.female);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {mn} | {mm} | {fnm} | {fm} | {} |",
            r.label,
            r.landmarks,
            r.source,
            if r.passes() { "yes" } else { "no" }
        );
    }
    s
}
