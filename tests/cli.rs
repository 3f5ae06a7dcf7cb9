//! The command-line tool's answers to bad invocations: what an operator or a script sees.

use std::process::Command;

const EXE: &str = env!("CARGO_BIN_EXE_facesynth");

/// A `FACESYNTH_*` variable exported empty is refused, and the refusal names the variable
/// (clap alone names only the flag, which the operator never wrote).
#[test]
fn an_empty_environment_variable_is_named() {
    let out = Command::new(EXE)
        .args(["serve", "--bundle", "/nonexistent/default.facesynth"])
        .env("FACESYNTH_WORKERS", "")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("--workers"), "{stderr}");
    assert!(stderr.contains("set but empty in the environment: FACESYNTH_WORKERS"), "{stderr}");
}

/// A bad flag value with no empty variable around gets clap's message alone.
#[test]
fn a_bad_flag_value_gets_no_environment_note() {
    let out = Command::new(EXE).args(["serve", "--workers", "x"]).env_clear().output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("invalid value 'x' for '--workers"), "{stderr}");
    assert!(!stderr.contains("set but empty"), "{stderr}");
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn names_in(dir: &std::path::Path) -> Vec<String> {
    let mut names: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    names
}

/// M5: `generic --out` is staged like every output folder: a non-empty folder is refused
/// without --force, --force replaces only an earlier generic model, a failed run keeps
/// the earlier one whole. (In a temporary folder: never the committed models/generic.)
#[test]
fn generic_writes_whole_folders_and_replaces_only_its_own() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |out: &std::path::Path, extra: &[&str]| {
        Command::new(EXE)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .args(["generic", "--count", "2", "--seed", "3", "--out"])
            .arg(out)
            .args(extra)
            .output()
            .unwrap()
    };
    let theirs = tmp.path().join("theirs");
    std::fs::create_dir(&theirs).unwrap();
    std::fs::write(theirs.join("notes.txt"), "mine").unwrap();
    let refused = run(&theirs, &[]);
    assert_eq!(refused.status.code(), Some(1), "{}", stderr(&refused));
    assert!(stderr(&refused).contains("is not empty") && stderr(&refused).contains("--force"), "{}", stderr(&refused));
    let refused = run(&theirs, &["--force"]);
    let e = stderr(&refused);
    assert_eq!(refused.status.code(), Some(1), "{e}");
    assert!(e.contains("theirs") && e.contains("generic.json") && e.contains("facesynth generic"), "{e}");
    assert_eq!(names_in(&theirs), ["notes.txt"]);

    let model = tmp.path().join("model");
    let made = run(&model, &[]);
    assert!(made.status.success(), "{}", stderr(&made));
    assert_eq!(names_in(&model), ["generic.json", "generic.ply", "truth-map.json"]);
    let before = std::fs::read(model.join("generic.ply")).unwrap();
    let failed = Command::new(EXE)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["generic", "--count", "0", "--force", "--out"])
        .arg(&model)
        .output()
        .unwrap();
    assert_eq!(failed.status.code(), Some(1), "{}", stderr(&failed));
    assert_eq!(std::fs::read(model.join("generic.ply")).unwrap(), before);
    let again = run(&model, &["--force"]);
    assert!(again.status.success(), "{}", stderr(&again));
    assert_eq!(names_in(&model), ["generic.json", "generic.ply", "truth-map.json"]);
    assert_eq!(names_in(tmp.path()), ["model", "theirs"], "a staging folder was left");
}

/// 8a: a folder given as the bundle is named as a folder.
#[test]
fn a_folder_is_not_a_bundle() {
    let tmp = tempfile::tempdir().unwrap();
    let out = Command::new(EXE).arg("inspect").arg(tmp.path()).output().unwrap();
    let e = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{e}");
    assert!(e.contains("is a folder, not a bundle file") && !e.contains("os error"), "{e}");
}

/// 8c: `build --population nope` names the missing folder before doing anything.
#[test]
fn build_names_a_missing_population_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("m.facesynth");
    let run = Command::new(EXE)
        .current_dir(tmp.path())
        .args(["build", "--population", "nope", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let e = stderr(&run);
    assert_eq!(run.status.code(), Some(1), "{e}");
    assert!(e.contains("the population folder nope (--population) does not exist"), "{e}");
    assert_eq!(names_in(tmp.path()), Vec::<String>::new(), "something was written");
}

/// `render`'s bad arguments are refused before any work, naming what is wrong: a size
/// out of range, an output that is not a PNG file, a texture for a mesh without
/// texture coordinates (the committed generic mesh has none).
#[test]
fn render_refuses_bad_arguments() {
    let generic = concat!(env!("CARGO_MANIFEST_DIR"), "/models/generic/generic.ply");
    let tmp = tempfile::tempdir().unwrap();
    let png = tmp.path().join("out.png");
    let run = |args: &[&str]| {
        let out = Command::new(EXE).arg("render").arg(generic).args(args).output().unwrap();
        (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let png_arg = png.to_str().unwrap();
    let (code, e) = run(&["--out", png_arg, "--size", "0"]);
    assert!(code == Some(2) && e.contains("--size") && e.contains("16..=8192"), "{e}");
    let (code, e) = run(&["--out", tmp.path().to_str().unwrap()]);
    assert!(code == Some(1) && e.contains(".png file"), "{e}");
    let texture = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/mean-texture.png");
    let (code, e) = run(&["--out", png_arg, "--texture", texture]);
    assert!(code == Some(1) && e.contains("no texture coordinates"), "{e}");
    assert!(!png.exists(), "a refused render wrote its output");
    let (code, e) = run(&["--out", png_arg, "--size", "32"]);
    assert_eq!(code, Some(0), "{e}");
    assert_eq!(image::image_dimensions(&png).unwrap().1, 32);
}

/// `render --ply-uv-origin` reads a PLY's texture coordinates from the named corner: a
/// square facing the camera, whose image is red above and blue below, shows red at its
/// top read as facesynth writes PLY (t down the image) and blue read as v up.
#[test]
fn render_reads_ply_texture_coordinates_from_the_named_origin() {
    let tmp = tempfile::tempdir().unwrap();
    let (ply, texture) = (tmp.path().join("square.ply"), tmp.path().join("square.png"));
    let corners = [[-50.0, -50.0], [50.0, -50.0], [50.0, 50.0], [-50.0, 50.0]];
    let mut square = facesynth::mesh::Mesh::new(
        corners.iter().map(|&[x, y]| nalgebra::Point3::new(x, y, 0.0)).collect(),
        vec![[0, 1, 2], [0, 2, 3]],
    );
    // t = 0 at the top (y = 50), as facesynth writes PLY.
    square.uvs = Some(corners.iter().map(|&[x, y]| [(x as f32 + 50.0) / 100.0, (50.0 - y as f32) / 100.0]).collect());
    square.write_ply(&ply).unwrap();
    image::RgbImage::from_fn(4, 4, |_, y| if y < 2 { image::Rgb([255, 0, 0]) } else { image::Rgb([0, 0, 255]) })
        .save(&texture)
        .unwrap();
    let top_colour = |origin: &str| {
        let png = tmp.path().join(format!("{origin}.png"));
        let out = Command::new(EXE)
            .arg("render")
            .arg(&ply)
            .arg("--texture")
            .arg(&texture)
            .args(["--size", "200", "--ply-uv-origin", origin, "--out"])
            .arg(&png)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let image = image::open(&png).unwrap().to_rgb8();
        // The front view is the left half; a point a quarter of the way down its middle.
        image.get_pixel(image.width() / 4, image.height() / 4).0
    };
    let (top_left, bottom_left) = (top_colour("top-left"), top_colour("bottom-left"));
    assert!(top_left[0] > 150 && top_left[2] < 100, "top-left: {top_left:?}");
    assert!(bottom_left[2] > 150 && bottom_left[0] < 100, "bottom-left: {bottom_left:?}");
}

/// A zero worker count names both the flag and its variable.
#[test]
fn a_zero_setting_names_the_flag_and_the_variable() {
    let out =
        Command::new(EXE).args(["serve", "--workers", "0", "--bundle", "/nonexistent"]).env_clear().output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("--workers (FACESYNTH_WORKERS) must be at least 1"), "{stderr}");
}

/// The note names only an empty variable of a flag the error is about: an unrelated empty
/// one is left out.
#[test]
fn an_unrelated_empty_variable_is_not_blamed() {
    let out = Command::new(EXE)
        .args(["serve", "--workers", "x"])
        .env_clear()
        .env("FACESYNTH_CORS_ORIGINS", "")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(!stderr.contains("set but empty"), "{stderr}");
}
