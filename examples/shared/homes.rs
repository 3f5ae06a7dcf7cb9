//! One fitted subject beside its truth, for the examples that measure the correspondence
//! error vertex by vertex (docs/fitting-ablation.md).

use std::path::Path;

use anyhow::{bail, Context, Result};
use facesynth::fit::generic::{GenericModel, TruthMap};
use facesynth::fit::report::posed_truth;
use facesynth::mesh::Mesh;
use nalgebra::Point3;

/// A subject's generic vertices: where they truly belong, and where the fit put them.
pub type HomesAndFit = (Vec<Point3<f64>>, Vec<Point3<f64>>);

/// The true homes and the fitted base positions of one subject's generic vertices.
pub fn homes_and_fit(
    generic: &GenericModel,
    truth_map: &TruthMap,
    population: &Path,
    fits: &Path,
    id: &str,
) -> Result<HomesAndFit> {
    let truth = posed_truth(&population.join(id), &fits.join(id))?;
    let fitted = Mesh::read_ply(&fits.join(id).join("base.ply")).with_context(|| format!("subject {id}: base.ply"))?;
    let expected = generic.mesh.vertex_count();
    if fitted.positions.len() != expected {
        bail!(
            "subject {id}: {}/base.ply has {} vertices, the generic model {expected}; was it fitted with another --generic?",
            fits.join(id).display(),
            fitted.positions.len()
        );
    }
    Ok((truth_map.homes_on(&truth), fitted.positions))
}
