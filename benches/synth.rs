//! Criterion benchmarks of the synthesis core and the .glb encoding (design §6: one full
//! synthesis, level 2 with texture, ≤ 5 ms on one core).
//!
//! `FACESYNTH_BENCH_BUNDLE=path cargo bench --bench synth` (default: models/default.facesynth,
//! which `facesynth build` makes).

use std::path::PathBuf;

use criterion::{criterion_group, criterion_main, Criterion};
use facesynth::synth::{Model, SynthesizeRequest};
use serde_json::json;

fn bundle_path() -> PathBuf {
    std::env::var_os("FACESYNTH_BENCH_BUNDLE")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(facesynth::synth::DEFAULT_BUNDLE))
}

fn request(v: serde_json::Value) -> SynthesizeRequest {
    serde_json::from_value(v).unwrap()
}

fn benches(c: &mut Criterion) {
    let path = bundle_path();
    let model = match Model::open(&path) {
        Ok(m) => m,
        Err(e) => {
            panic!("cannot open {}: {e}; build it with `facesynth build` or set FACESYNTH_BENCH_BUNDLE", path.display())
        }
    };
    let m = |feature: &str, id: &str| {
        let f = model.description()["features"].as_array().unwrap().iter().find(|f| f["id"] == feature).unwrap();
        f["measurements"].as_array().unwrap().iter().find(|x| x["id"] == id).unwrap()["p90"].as_f64().unwrap()
    };
    // Every feature edited, shape and texture: the most work one request can ask for.
    let full = request(json!({"features": {
        "eyes": {"measurements": {"intercanthal_width": m("eyes", "intercanthal_width")}, "texture": {"eyes_brow_darkness": 0.8}},
        "nose": {"measurements": {"nose_width": m("nose", "nose_width")}, "texture": {"nose_redness": 0.7}},
        "mouth": {"measurements": {"mouth_width": m("mouth", "mouth_width")}, "texture": {"mouth_lip_dark": 0.6}},
        "chin": {"measurements": {"chin_prominence": m("chin", "chin_prominence")}, "texture": {"chin_beard_darkness": 0.4}}
    }}));
    let mut group = c.benchmark_group("synthesis");
    group.bench_function("average head, level 2 + texture", |b| {
        let r = SynthesizeRequest::default();
        b.iter(|| model.synthesize(&r).unwrap())
    });
    group.bench_function("all four features edited (shape + texture), level 2", |b| {
        b.iter(|| model.synthesize(&full).unwrap())
    });
    let mut uncorrected = Model::open(&path).unwrap();
    uncorrected.set_correction(false);
    group.bench_function("all four features edited, without the correction step", |b| {
        b.iter(|| uncorrected.synthesize(&full).unwrap())
    });
    // Skin colour on every feature: the whole head's tone moves (`skin_tone`), every
    // pixel written; on an example, the pixels near the cap's edge are split too.
    let skin = |base: Option<&str>| {
        let mut body = json!({"features": {
            "eyes": {"texture": {"eyes_skin_dark": 0.8}},
            "nose": {"texture": {"nose_skin_dark": 0.8}},
            "mouth": {"texture": {"mouth_skin_dark": 0.8}},
            "chin": {"texture": {"chin_skin_dark": 0.8}}
        }});
        if let Some(base) = base {
            body["base"] = json!(base);
        }
        request(body)
    };
    group.bench_function("skin colour on all four features, average head", |b| {
        let r = skin(None);
        b.iter(|| model.synthesize(&r).unwrap())
    });
    group.bench_function("skin colour on all four features, an example", |b| {
        let r = skin(Some(model.example_ids()[0]));
        b.iter(|| model.synthesize(&r).unwrap())
    });
    group.bench_function("random face (joint Gaussian draw), level 2", |b| {
        let r = request(json!({"random": {"seed": 42}}));
        b.iter(|| model.synthesize(&r).unwrap())
    });
    group.finish();

    // The response: texture encoding and the .glb around it (what the service adds).
    let face = model.synthesize(&full).unwrap();
    let mut group = c.benchmark_group("glb");
    group.bench_function("encode the 800 × 505 texture as PNG", |b| {
        b.iter(|| facesynth::gltf::encode_texture(&face.texture, facesynth::synth::TextureOutput::Png {}).unwrap())
    });
    group.bench_function("encode the texture as JPEG (quality 90)", |b| {
        let jpeg = facesynth::synth::TextureOutput::Jpeg { quality: 90 };
        b.iter(|| facesynth::gltf::encode_texture(&face.texture, jpeg).unwrap())
    });
    let (png, mime) = facesynth::gltf::encode_texture(&face.texture, facesynth::synth::TextureOutput::Png {}).unwrap();
    group.bench_function("write the level-2 .glb (PNG given)", |b| {
        let level = model.level(face.level);
        b.iter(|| {
            facesynth::gltf::write_glb(&facesynth::gltf::GlbInput {
                positions_mm: &face.positions,
                triangles: &level.triangles,
                split: &level.split,
                image: &png,
                image_mime: mime,
                generator: "facesynth bench",
                provenance: &face.provenance,
            })
            .unwrap()
        })
    });
    group.finish();
    c.bench_function("open the bundle (verified) and load the model", |b| b.iter(|| Model::open(&path).unwrap()));
    c.bench_function("open the bundle (header checked, array checksums skipped) and load the model", |b| {
        b.iter(|| Model::from_bundle(facesynth::bundle::Bundle::open_unverified(&path).unwrap()).unwrap())
    });
    c.bench_function("open the bundle (every checksum verified), no model", |b| {
        b.iter(|| facesynth::bundle::Bundle::open(&path).unwrap())
    });
}

criterion_group!(name = synth; config = Criterion::default().sample_size(30); targets = benches);
criterion_main!(synth);
