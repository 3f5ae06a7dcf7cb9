//! The simulated scan database (paper §4): MakeHuman heads sampled with the USF
//! demographics, painted with recorded texture attributes, and scanned by a simulated
//! Cyberware scanner. Each subject keeps its ground truth beside the scan for reports
//! and tests; the pipeline never reads it.

pub mod head;
pub mod landmarks;
pub mod paint;
pub mod realism;
pub mod sampling;
pub mod scanner;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::json;

use crate::assets::{self, Assets};
use crate::cylinder::{CylinderGrid, Hit};
use crate::mesh::Mesh;
use head::{HeadModel, Part};
use paint::{AttributeValues, Demographics, Painter};
use sampling::{Axis, Sex, SubjectSpec};
use scanner::{Scan, ScannerConfig};

/// Folders of face targets sampled for local variation (design §2).
const LOCAL_FOLDERS: [&str; 9] = ["eyes", "eyebrows", "nose", "mouth", "chin", "cheek", "forehead", "head", "ears"];
/// Landmark placement noise (mm), tangential to the skin: the paper tuned feature points
/// by hand on the scan, which is about this accurate.
pub const LANDMARK_NOISE_MM: f64 = 0.5;
/// Mixed into a subject's seed for its painter, so texture randomness is independent of
/// the other streams drawn from the same seed.
const PAINT_STREAM: u64 = 0x7061_696e_7400;
/// See [`Generator::canonical_surface`].
const FEMALE_SIZE_CORRECTION: f64 = 0.015;
/// Bumped whenever the generator's output for a given seed changes.
pub const GENERATOR_VERSION: u32 = 1;

/// Everything that is the same for every subject: the morphable head, its axes of
/// variation, the reference (undeformed) surface and the scanner.
pub struct Generator {
    head: HeadModel,
    axes: Vec<Axis>,
    /// The canonical frame's origin in hm08 millimetres (the rest head's box centre).
    origin: Vector3<f64>,
    /// The undeformed refined head in the canonical frame: where texture regions live.
    reference: Mesh,
    reference_normals: Vec<Vector3<f64>>,
    reference_landmarks: HashMap<String, Point3<f64>>,
    landmark_vertices: Vec<(&'static str, u32)>,
    eye_centres: [Point3<f64>; 2],
    pub scanner: ScannerConfig,
}

/// One generated subject, in memory.
pub struct Subject {
    pub spec: SubjectSpec,
    pub attributes: AttributeValues,
    pub scan: Scan,
    /// The 86 feature points as a person would tag them (with placement noise).
    pub landmarks: Vec<(String, Point3<f64>)>,
    pub truth_surface: Mesh,
    pub truth_landmarks: Vec<(String, Point3<f64>)>,
    pub target_weights: Vec<(String, f64)>,
}

impl Generator {
    pub fn new(assets: &mut Assets) -> Result<Generator> {
        Generator::holding_at_mean(assets, &[])
    }

    /// The generator with every local axis that has a target whose name (`folder/name`)
    /// contains one of `patterns` held at its population mean, for ablation studies: which
    /// part of the variation costs the fit what (docs/fitting-ablation.md). The held axes'
    /// random draws are still made and thrown away, so each subject keeps all its other
    /// weights, its pose and its texture: an ablated population pairs subject by subject
    /// with the full one. A pattern that is empty or matches no axis is an error, so
    /// neither a stray comma nor a typo can pass for a finding.
    pub fn holding_at_mean(assets: &mut Assets, patterns: &[String]) -> Result<Generator> {
        let names_by_folder: Vec<(String, Vec<String>)> =
            LOCAL_FOLDERS.iter().map(|f| (f.to_string(), assets.target_names(f))).collect();
        let mut axes = sampling::local_axes(&names_by_folder);
        for pattern in patterns {
            if pattern.trim().is_empty() {
                bail!("--hold-at-mean: an empty pattern would hold every axis; name the targets");
            }
            if !axes.iter().any(|a| a.matches(pattern)) {
                bail!("--hold-at-mean: no axis of variation has a target whose name contains '{pattern}'");
            }
        }
        for axis in &mut axes {
            axis.held_at_mean = patterns.iter().any(|p| axis.matches(p));
        }
        let mut targets = sampling::all_macro_names();
        targets.extend(axes.iter().flat_map(|a| a.sides.iter().flat_map(|(n, p)| [n.clone(), p.clone()])));
        let head = HeadModel::load(assets, &targets)?;
        let (lo, hi) = head.coarse_mesh(&head.rest).bounding_box().context("empty head")?;
        let origin = (lo.coords + hi.coords) / 2.0;
        let rest: Vec<Point3<f64>> = head.rest.iter().map(|p| p - origin).collect();
        let reference = head.refine(&rest);
        let reference_normals = reference.vertex_normals();
        let mut landmark_vertices = Vec::new();
        for def in landmarks::FEATURE_POINTS.iter() {
            let local = head
                .local(def.vertex)
                .with_context(|| format!("landmark {} (hm08 vertex {}) is not on the head", def.name, def.vertex))?;
            landmark_vertices.push((def.name, local));
        }
        let reference_landmarks =
            landmark_vertices.iter().map(|&(n, v)| (n.to_string(), reference.positions[v as usize])).collect();
        let (bottom, top) = reference.bounding_box().context("empty head")?;
        let defaults = ScannerConfig::default();
        // The head sits in the middle of the scanner's field.
        let field = defaults.grid.rows as f64 * defaults.grid.row_pitch;
        let top_y = (top.y + bottom.y) / 2.0 + field / 2.0;
        let scanner = ScannerConfig { grid: CylinderGrid { top_y, ..defaults.grid }, ..defaults };
        let mut generator = Generator {
            head,
            axes,
            origin,
            reference,
            reference_normals,
            reference_landmarks,
            landmark_vertices,
            eye_centres: [Point3::origin(); 2],
            scanner,
        };
        let (eyes, _) = generator.vertex_sets();
        let centre = |verts: &[u32]| {
            Point3::from(
                verts.iter().fold(Vector3::zeros(), |a, &v| a + generator.reference.positions[v as usize].coords)
                    / verts.len().max(1) as f64,
            )
        };
        generator.eye_centres = [centre(&eyes[0]), centre(&eyes[1])];
        Ok(generator)
    }

    /// Refined-surface vertex indices of the left and right eyeballs, and of the skin.
    pub fn vertex_sets(&self) -> ([Vec<u32>; 2], Vec<u32>) {
        let mut part_of = vec![Part::Skin; self.reference.vertex_count()];
        for (tri, part) in self.reference.triangles.iter().zip(self.head.refined_parts()) {
            for &v in tri {
                if *part != Part::Skin {
                    part_of[v as usize] = *part;
                }
            }
        }
        let select =
            |want: Part| (0..part_of.len() as u32).filter(|&v| part_of[v as usize] == want).collect::<Vec<u32>>();
        ([select(Part::LeftEye), select(Part::RightEye)], select(Part::Skin))
    }

    pub fn axes(&self) -> &[Axis] {
        &self.axes
    }

    /// Landmarks on the undeformed head, canonical frame (mm).
    pub fn reference_landmarks(&self) -> &HashMap<String, Point3<f64>> {
        &self.reference_landmarks
    }

    /// The subject's true head in the canonical (unposed) frame.
    pub fn canonical_surface(&self, spec: &SubjectSpec) -> Result<(Mesh, Vec<(String, f64)>)> {
        let weights = sampling::all_weights(spec);
        let morphed = self.head.morph(&weights)?;
        // The macros change stature, which moves the whole head; put every subject's
        // landmark centroid where the reference head has it, so the scanner sees each
        // head centred on its axis before the subject's own small pose.
        let centroid = |points: &mut dyn Iterator<Item = Vector3<f64>>| {
            points.fold(Vector3::zeros(), |a, p| a + p) / self.landmark_vertices.len() as f64
        };
        let subject_centre = centroid(&mut self.landmark_vertices.iter().map(|&(_, v)| morphed[v as usize].coords));
        let reference_centre =
            centroid(&mut self.landmark_vertices.iter().map(|&(_, v)| self.head.rest[v as usize].coords));
        // MakeHuman's female macros shrink the face some 1–2 % more than the norms' sex
        // difference (n–gn, zy–zy, eu–eu in `population-report`); undo that part.
        let scale = 1.0 + FEMALE_SIZE_CORRECTION * (1.0 - spec.sex_value);
        let placed: Vec<Point3<f64>> = morphed
            .into_iter()
            .map(|p| Point3::from(reference_centre - self.origin + (p.coords - subject_centre) * scale))
            .collect();
        Ok((self.head.refine(&placed), weights))
    }

    pub fn demographics(spec: &SubjectSpec) -> Demographics {
        Demographics { male: spec.sex == Sex::Male, age: spec.age, ethnic: spec.ethnic_mix }
    }

    /// Generates one subject: morph, pose, paint, scan.
    pub fn subject(&self, spec: &SubjectSpec, attributes: Option<AttributeValues>) -> Result<Subject> {
        let stream = |k: u64| {
            let mut r = ChaCha8Rng::seed_from_u64(spec.seed);
            r.set_stream(k);
            r
        };
        let demo = Self::demographics(spec);
        let attributes = attributes.unwrap_or_else(|| paint::sample_attributes(&demo, &mut stream(1)));
        let painter = Painter::new(&self.reference_landmarks, &attributes, &demo, spec.seed ^ PAINT_STREAM)?;
        let (canonical, target_weights) = self.canonical_surface(spec)?;
        let pose = spec.pose.isometry();
        let mut truth_surface = canonical;
        for p in &mut truth_surface.positions {
            *p = pose * *p;
        }
        let normals = truth_surface.vertex_normals();
        let mut grid = self.scanner.cast(&truth_surface);
        self.scanner.drop_unseen(&mut grid, &truth_surface, &normals);
        let parts = self.head.refined_parts();
        let scan = self.scanner.assemble(&grid, &mut stream(2), |hit: &Hit| {
            let tri = truth_surface.triangles[hit.triangle as usize];
            let reference_point = interpolate(&self.reference.positions, tri, hit.barycentric);
            let reference_normal = interpolate_vec(&self.reference_normals, tri, hit.barycentric);
            let albedo = match parts[hit.triangle as usize] {
                Part::Skin => painter.color(&reference_point, &reference_normal.normalize()),
                Part::LeftEye => eye_color(&reference_point, &self.eye_centres[0], spec),
                Part::RightEye => eye_color(&reference_point, &self.eye_centres[1], spec),
            };
            // The scanner's lamp sits beside its camera: a little shading is baked in,
            // as in a real Cyberware colour image.
            let n = interpolate_vec(&normals, tri, hit.barycentric).normalize();
            let p = interpolate(&truth_surface.positions, tri, hit.barycentric);
            let outward = Vector3::new(p.x, 0.0, p.z).normalize();
            let shade = 0.78 + 0.22 * n.dot(&outward).max(0.0);
            albedo.map(|c| (c as f64 * shade).round().clamp(0.0, 255.0) as u8)
        });
        let truth_landmarks: Vec<(String, Point3<f64>)> =
            self.landmark_vertices.iter().map(|&(n, v)| (n.to_string(), truth_surface.positions[v as usize])).collect();
        let mut noise_rng = stream(3);
        let normal = Normal::new(0.0, LANDMARK_NOISE_MM / 2f64.sqrt()).expect("valid");
        let landmarks = self
            .landmark_vertices
            .iter()
            .map(|&(n, v)| {
                let p = truth_surface.positions[v as usize];
                let nrm = normals[v as usize];
                let raw = Vector3::new(
                    normal.sample(&mut noise_rng),
                    normal.sample(&mut noise_rng),
                    normal.sample(&mut noise_rng),
                );
                // Tangential only: a hand-placed point still sits on the skin.
                (n.to_string(), p + (raw - nrm * raw.dot(&nrm)))
            })
            .collect();
        Ok(Subject { spec: spec.clone(), attributes, scan, landmarks, truth_surface, truth_landmarks, target_weights })
    }
}

fn interpolate(values: &[Point3<f64>], tri: [u32; 3], w: [f64; 3]) -> Point3<f64> {
    Point3::from(
        values[tri[0] as usize].coords * w[0]
            + values[tri[1] as usize].coords * w[1]
            + values[tri[2] as usize].coords * w[2],
    )
}

fn interpolate_vec(values: &[Vector3<f64>], tri: [u32; 3], w: [f64; 3]) -> Vector3<f64> {
    values[tri[0] as usize] * w[0] + values[tri[1] as usize] * w[1] + values[tri[2] as usize] * w[2]
}

/// The visible eyeball: pupil, iris (brown for most, lighter for some Caucasians), and
/// sclera, by the angle from the eye's forward axis.
fn eye_color(p: &Point3<f64>, centre: &Point3<f64>, spec: &SubjectSpec) -> [u8; 3] {
    let d = (p - centre).normalize();
    let angle = d.z.clamp(-1.0, 1.0).acos().to_degrees();
    let iris = match (spec.ethnic_mix[2] > 0.85, spec.seed % 3) {
        (true, 0) => [70, 105, 140],
        (true, 1) => [95, 110, 70],
        _ => [70, 45, 25],
    };
    if angle < 9.0 {
        [15, 12, 12]
    } else if angle < 27.0 {
        iris
    } else {
        [225, 215, 205]
    }
}

fn landmarks_json(subject: &str, frame: &str, points: &[(String, Point3<f64>)]) -> serde_json::Value {
    json!({
        "subject": subject,
        "units": "mm",
        "frame": frame,
        "landmarks": points.iter().map(|(n, p)| json!({"name": n, "position": [r4(p.x), r4(p.y), r4(p.z)]})).collect::<Vec<_>>(),
    })
}

fn r4(x: f64) -> f64 {
    sampling::round(x, 4)
}

fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
    let mut bytes = serde_json::to_vec_pretty(value)?;
    bytes.push(b'\n');
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

impl Subject {
    /// Writes the subject's folder (scan, texture, landmarks, attributes, subject, truth).
    pub fn write(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir.join("truth")).with_context(|| format!("creating {}", dir.display()))?;
        let id = &self.spec.id;
        self.scan.mesh.write_ply(&dir.join("scan.ply"))?;
        self.scan.texture.save(dir.join("texture.png")).with_context(|| format!("writing {id} texture"))?;
        write_json(&dir.join("landmarks.json"), &landmarks_json(id, "scan", &self.landmarks))?;
        let attributes: serde_json::Map<String, serde_json::Value> = paint::ATTRIBUTES
            .iter()
            .zip(&self.attributes.0)
            .map(|(def, v)| (def.id.to_string(), json!(r4(*v))))
            .collect();
        write_json(&dir.join("attributes.json"), &json!({"subject": id, "attributes": attributes}))?;
        let spec = &self.spec;
        let weights: serde_json::Map<String, serde_json::Value> =
            self.target_weights.iter().map(|(n, w)| (n.clone(), json!(sampling::round(*w, 6)))).collect();
        write_json(
            &dir.join("subject.json"),
            &json!({
                "id": id,
                "sex": spec.sex,
                "age": spec.age,
                "ancestry": spec.ancestry,
                "ethnic_mix": {"african": spec.ethnic_mix[0], "asian": spec.ethnic_mix[1], "caucasian": spec.ethnic_mix[2]},
                "makehuman": {"sex": spec.sex_value, "muscle": spec.muscle, "weight": spec.weight},
                "target_weights": weights,
                "pose": spec.pose,
                "seed": spec.seed,
                "scan": {"points": self.scan.mesh.vertex_count(), "triangles": self.scan.mesh.triangle_count()},
            }),
        )?;
        self.truth_surface.write_ply(&dir.join("truth/surface.ply"))?;
        write_json(&dir.join("truth/landmarks.json"), &landmarks_json(id, "scan", &self.truth_landmarks))?;
        Ok(())
    }
}

#[derive(Debug, Clone)]
pub struct PopulationOptions {
    pub count: usize,
    pub seed: u64,
    pub out: PathBuf,
    pub force: bool,
    /// Hold the axes of variation whose targets match any of these at their mean (see
    /// [`Generator::holding_at_mean`]); empty for the population everything else uses.
    pub hold_at_mean: Vec<String>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ManifestEntry {
    pub id: String,
    pub sex: Sex,
    pub age: f64,
    pub ancestry: sampling::Ancestry,
    pub scan_points: usize,
}

/// Builds the whole population into `opts.out`, all or nothing (see [`crate::output`]).
pub fn build_population(opts: &PopulationOptions) -> Result<Vec<ManifestEntry>> {
    if opts.count == 0 {
        bail!("--count must be at least 1");
    }
    let target = crate::output::Target {
        out: &opts.out,
        force: opts.force,
        command: "population",
        marker: "population.json",
        inputs: &[],
    };
    crate::output::staged_dir(&target, |dir| build_into(opts, dir))
}

fn build_into(opts: &PopulationOptions, dir: &Path) -> Result<Vec<ManifestEntry>> {
    let wheel = assets::locate_wheel()?;
    let mut assets = Assets::open(&wheel)?;
    let generator = Generator::holding_at_mean(&mut assets, &opts.hold_at_mean)?;
    let specs = sampling::sample_population(opts.count, opts.seed, generator.axes());
    let entries: Vec<ManifestEntry> = specs
        .par_iter()
        .map(|spec| {
            let subject = generator.subject(spec, None).with_context(|| format!("subject {}", spec.id))?;
            subject.write(&dir.join(&spec.id)).with_context(|| format!("writing subject {}", spec.id))?;
            Ok(ManifestEntry {
                id: spec.id.clone(),
                sex: spec.sex,
                age: spec.age,
                ancestry: spec.ancestry,
                scan_points: subject.scan.mesh.vertex_count(),
            })
        })
        .collect::<Result<_>>()?;
    let scanner = &generator.scanner;
    let mut generator_info = json!({"name": "facesynth population", "version": GENERATOR_VERSION, "assets": assets::WHEEL_REQUIREMENT, "assets_sha256": assets::WHEEL_SHA256});
    let held: Vec<&str> = generator
        .axes()
        .iter()
        .filter(|a| a.held_at_mean)
        .flat_map(|a| a.sides.iter().flat_map(|(n, p)| [n.as_str(), p.as_str()]))
        .collect();
    if !held.is_empty() {
        // Only an ablation says so, which keeps the default manifest as it was.
        generator_info["held_at_mean"] = json!({"patterns": opts.hold_at_mean, "targets": held});
    }
    write_json(
        &dir.join("population.json"),
        &json!({
            "generator": generator_info,
            "seed": opts.seed,
            "count": opts.count,
            "units": "mm",
            "scanner": {"columns": scanner.grid.columns, "rows": scanner.grid.rows, "top_y_mm": r4(scanner.grid.top_y), "row_pitch_mm": scanner.grid.row_pitch, "range_noise_mm": scanner.range_noise_mm},
            "landmark_noise_mm": LANDMARK_NOISE_MM,
            "subjects": entries,
        }),
    )?;
    Ok(entries)
}

/// The subject ids of a population folder, in the order its `population.json` lists
/// them. Errors name the file and what is wrong. The ids become folder names, so each
/// must be a plain name ([`valid_subject_id`]) and no two may be the same; a population
/// with no subject is refused too.
pub fn subject_ids(dir: &Path) -> Result<Vec<String>> {
    let file = dir.join("population.json");
    let manifest: serde_json::Value = serde_json::from_slice(
        &std::fs::read(&file).with_context(|| format!("{} has no population.json", dir.display()))?,
    )
    .with_context(|| format!("{} is not valid JSON", file.display()))?;
    let subjects =
        manifest["subjects"].as_array().with_context(|| format!("{} has no subjects list", file.display()))?;
    if subjects.is_empty() {
        bail!("{} lists no subjects (\"subjects\": [])", file.display());
    }
    let mut seen: HashMap<&str, usize> = HashMap::new();
    subjects
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let id = s["id"].as_str().with_context(|| format!("{}: subject #{i} has no id", file.display()))?;
            if !valid_subject_id(id) {
                bail!(
                    "{}: subject #{i} has the id {id:?}, which is not a plain folder name \
                     (letters, digits, '.', '_' and '-' only, and not \".\" or \"..\")",
                    file.display()
                );
            }
            if let Some(first) = seen.insert(id, i) {
                bail!(
                    "{}: subject #{i} has the id {id:?}, as subject #{first} does; ids must be unique",
                    file.display()
                );
            }
            Ok(id.to_string())
        })
        .collect()
}

/// Whether `id` can name a subject's folder: `[A-Za-z0-9._-]+`, not `.` or `..`.
pub fn valid_subject_id(id: &str) -> bool {
    !id.is_empty()
        && id != "."
        && id != ".."
        && id.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

/// A contact sheet of the first `count` subjects of a population folder: each scan,
/// textured, front and profile (for `docs/population.png`).
pub fn contact_sheet(dir: &Path, count: usize, tile_height: u32) -> Result<image::RgbImage> {
    let ids: Vec<String> = subject_ids(dir)?.into_iter().take(count).collect();
    let opts = crate::render::RenderOptions { height: tile_height, textured: true, ..Default::default() };
    let tiles = ids
        .par_iter()
        .map(|id| {
            let scan = Mesh::read_ply(&dir.join(id).join("scan.ply"))?;
            let texture = image::open(dir.join(id).join("texture.png"))?.to_rgb8();
            Ok(crate::render::render_front_and_profile(&scan, Some(&texture), &opts))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(crate::render::contact_sheet(&tiles, 4, 4, [255, 255, 255]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids_of(subjects: serde_json::Value) -> Result<Vec<String>> {
        let tmp = tempfile::tempdir().unwrap();
        write_json(&tmp.path().join("population.json"), &json!({ "subjects": subjects })).unwrap();
        subject_ids(tmp.path()).map_err(|e| anyhow::anyhow!("{e:#}"))
    }

    /// H4: ids become folder names, so anything that is not a plain name is refused,
    /// naming the file, the entry's index and its value.
    #[test]
    fn subject_ids_must_be_plain_unique_names() {
        assert_eq!(ids_of(json!([{"id": "S001"}, {"id": "a.b_c-9"}])).unwrap(), ["S001", "a.b_c-9"]);
        for bad in ["../escape", "/abs/path", "", ".", "..", "a/b", "a\\b", "S 1", "é"] {
            let e = ids_of(json!([{"id": "S001"}, {"id": bad}])).unwrap_err().to_string();
            assert!(e.contains("population.json") && e.contains("#1") && e.contains(&format!("{bad:?}")), "{bad}: {e}");
        }
        let e = ids_of(json!([{"id": "S001"}, {"id": "S002"}, {"id": "S001"}])).unwrap_err().to_string();
        assert!(e.contains("#2") && e.contains("#0") && e.contains("\"S001\"") && e.contains("unique"), "{e}");
        let e = ids_of(json!([])).unwrap_err().to_string();
        assert!(e.contains("population.json") && e.contains("no subjects"), "{e}");
    }
}
