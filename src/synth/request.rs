//! What a caller may ask of the synthesis core: the JSON vocabulary of `POST
//! /v1/synthesize` and `POST /v1/transfer` (docs/api.md, openapi.yaml). The types only
//! describe the shape of a request; names, ranges and examples are checked against the
//! model by [`crate::synth::Model`], which reports a [`RequestError`] naming the field by
//! JSON pointer (RFC 6901).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// The id of the average head as a base.
pub const AVERAGE: &str = "average";
/// Mesh level of the paper's output (§5.3: 36 k triangles).
pub const DEFAULT_LEVEL: u8 = 2;
pub const DEFAULT_JPEG_QUALITY: u8 = 90;

fn average() -> String {
    AVERAGE.to_string()
}

fn is_average(base: &str) -> bool {
    base == AVERAGE
}

/// `POST /v1/synthesize`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthesizeRequest {
    /// `"average"` or an example id.
    #[serde(default = "average", skip_serializing_if = "is_average")]
    pub base: String,
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub features: BTreeMap<String, FeatureRequest>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub random: Option<RandomRequest>,
    #[serde(default)]
    pub output: OutputOptions,
}

impl Default for SynthesizeRequest {
    fn default() -> Self {
        SynthesizeRequest::from(FaceRequest::default())
    }
}

impl From<FaceRequest> for SynthesizeRequest {
    fn from(face: FaceRequest) -> Self {
        SynthesizeRequest {
            base: face.base,
            features: face.features,
            random: face.random,
            output: OutputOptions::default(),
        }
    }
}

impl SynthesizeRequest {
    /// The face part (everything but `output`). (serde cannot flatten a struct into one
    /// that refuses unknown fields, so the members are repeated.)
    pub fn face(&self) -> FaceRequest {
        FaceRequest { base: self.base.clone(), features: self.features.clone(), random: self.random.clone() }
    }
}

/// A face: a base and per-feature controls; the part of a synthesize request that a
/// transfer takes as its source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaceRequest {
    /// `"average"` or an example id.
    #[serde(default = "average", skip_serializing_if = "is_average")]
    pub base: String,
    /// Feature id (`eyes`, `nose`, `mouth`, `chin`) → its controls.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub features: BTreeMap<String, FeatureRequest>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub random: Option<RandomRequest>,
}

impl Default for FaceRequest {
    fn default() -> Self {
        FaceRequest { base: average(), features: BTreeMap::new(), random: None }
    }
}

/// One feature's controls; every member optional.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeatureRequest {
    /// Measurement id → value in its unit (mm or degrees).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub measurements: BTreeMap<String, f64>,
    /// Measurement id → value divided by the population maximum (eq. 4).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub normalized: BTreeMap<String, f64>,
    /// Texture attribute id → value in (0, 1].
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub texture: BTreeMap<String, f64>,
    /// Caricature factor η > 0 on the shape coefficients (§6.3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub caricature: Option<f64>,
}

/// Random controls: the unspecified controls of the listed features drawn from the
/// examples' joint Gaussian, conditioned on the specified ones.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomRequest {
    pub seed: u64,
    /// Default: all four features.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub features: Option<Vec<String>>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputOptions {
    /// Mesh level 0, 1 or 2.
    #[serde(default = "default_level")]
    pub level: u8,
    #[serde(default)]
    pub texture: TextureOutput,
}

fn default_level() -> u8 {
    DEFAULT_LEVEL
}

impl Default for OutputOptions {
    fn default() -> Self {
        OutputOptions { level: DEFAULT_LEVEL, texture: TextureOutput::default() }
    }
}

/// How the texture is embedded in the .glb.
///
/// `Png {}` is a struct variant, not a unit one: serde ignores `deny_unknown_fields` on
/// the unit variants of an internally tagged enum, so `{"format": "png", "x": 1}` would
/// otherwise pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "format", rename_all = "lowercase", deny_unknown_fields)]
pub enum TextureOutput {
    Png {},
    Jpeg {
        /// 1–100.
        #[serde(default = "default_quality")]
        quality: u8,
    },
}

impl Default for TextureOutput {
    fn default() -> Self {
        TextureOutput::Png {}
    }
}

fn default_quality() -> u8 {
    DEFAULT_JPEG_QUALITY
}

/// `POST /v1/transfer`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransferRequest {
    /// The face the features are transferred into (default: the average head).
    #[serde(default)]
    pub source: FaceRequest,
    pub features: Vec<TransferItem>,
    #[serde(default)]
    pub output: OutputOptions,
}

fn yes() -> bool {
    true
}

/// One feature taken from an example or a preset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransferItem {
    pub feature: String,
    pub from: TransferFrom,
    #[serde(default = "yes")]
    pub shape: bool,
    #[serde(default = "yes")]
    pub texture: bool,
    #[serde(default)]
    pub mode: TransferMode,
}

/// Exactly one of the two.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransferFrom {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub example: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TransferMode {
    /// The paper's transfer: the source's controls coerced to the target's values.
    #[default]
    Measurements,
    /// The target's own feature copied in.
    Exact,
}

/// Why a request cannot be served; maps one-to-one onto an HTTP status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RequestErrorKind {
    /// A name, type or combination the API does not accept (422).
    InvalidField,
    /// A number outside the accepted range, or not finite (422).
    OutOfRange,
    /// An unknown example or preset (404).
    NotFound,
}

/// A refused request: what is wrong and where (a JSON pointer into the request body).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{pointer}: {detail}")]
pub struct RequestError {
    pub kind: RequestErrorKind,
    pub pointer: String,
    pub detail: String,
}

impl RequestError {
    pub fn invalid(pointer: impl Into<String>, detail: impl Into<String>) -> Self {
        RequestError { kind: RequestErrorKind::InvalidField, pointer: pointer.into(), detail: detail.into() }
    }
    pub fn out_of_range(pointer: impl Into<String>, detail: impl Into<String>) -> Self {
        RequestError { kind: RequestErrorKind::OutOfRange, pointer: pointer.into(), detail: detail.into() }
    }
    pub fn not_found(pointer: impl Into<String>, detail: impl Into<String>) -> Self {
        RequestError { kind: RequestErrorKind::NotFound, pointer: pointer.into(), detail: detail.into() }
    }
}

/// Escapes one reference token of a JSON pointer (RFC 6901 §3).
pub fn pointer_token(token: &str) -> String {
    token.replace('~', "~0").replace('/', "~1")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_empty_request_is_the_average_head_at_level_2_as_png() {
        let r: SynthesizeRequest = serde_json::from_str("{}").unwrap();
        assert_eq!(r, SynthesizeRequest::default());
        assert_eq!(r.base, AVERAGE);
        assert_eq!(r.output.level, 2);
        assert_eq!(r.output.texture, TextureOutput::Png {});
    }

    #[test]
    fn unknown_fields_are_refused_at_every_level() {
        for body in [
            r#"{"bsae": "average"}"#,
            r#"{"features": {"nose": {"measurments": {}}}}"#,
            r#"{"output": {"levle": 1}}"#,
            r#"{"output": {"texture": {"format": "jpeg", "qualty": 3}}}"#,
            r#"{"random": {"seed": 1, "sed": 2}}"#,
            r#"{"output": {"texture": {"format": "png", "x": 1}}}"#,
        ] {
            assert!(serde_json::from_str::<SynthesizeRequest>(body).is_err(), "{body} was accepted");
        }
        assert!(serde_json::from_str::<TransferRequest>(r#"{"features": [], "extra": 1}"#).is_err());
    }

    #[test]
    fn canonical_form_round_trips_and_drops_defaults() {
        let body = r#"{"base": "S003", "features": {"nose": {"measurements": {"nose_width": 35.5}, "caricature": 1.2}},
                       "random": {"seed": 9}, "output": {"level": 1, "texture": {"format": "jpeg"}}}"#;
        let r: SynthesizeRequest = serde_json::from_str(body).unwrap();
        assert_eq!(r.output.texture, TextureOutput::Jpeg { quality: DEFAULT_JPEG_QUALITY });
        let text = serde_json::to_string(&r).unwrap();
        assert_eq!(serde_json::from_str::<SynthesizeRequest>(&text).unwrap(), r);
        let avg = serde_json::to_string(&FaceRequest::default()).unwrap();
        assert_eq!(avg, "{}");
    }

    #[test]
    fn pointer_tokens_are_escaped() {
        assert_eq!(pointer_token("a/b~c"), "a~1b~0c");
    }
}
