//! What a caller may ask of the synthesis core: the JSON vocabulary of `POST
//! /v1/synthesize` and `POST /v1/transfer` (docs/api.md, openapi.yaml). The types only
//! describe the shape of a request; names, ranges and examples are checked against the
//! model by [`crate::synth::Model`], which reports a [`RequestError`] naming the field by
//! JSON pointer (RFC 6901).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::anthropometry::MEASUREMENTS;
use crate::fit::generic::Region;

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

    /// The canonical request, tagged with its kind (`{"synthesize": …}`): what the
    /// ETag is computed from and what the provenance records. Requests that ask for the
    /// same face have the same canonical form (see [`FaceRequest::normalized`]), so a
    /// cache or a case file holds one face under one identity.
    pub fn canonical(&self) -> Value {
        let face = self.face().normalized();
        let request =
            SynthesizeRequest { base: face.base, features: face.features, random: face.random, output: self.output };
        json!({ "synthesize": request })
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

impl FaceRequest {
    /// The same face with every control that changes nothing left out: a caricature
    /// factor of 1, a feature entry with no controls, a `random.features` list in
    /// another order or with repeats (it is a set: sorted into the features' order, and
    /// left out when it names all four, its default), a random feature whose every
    /// measurement is given (nothing of it is drawn), and a `random` that names no
    /// feature. Only what is valid is rewritten (unknown feature ids stay as they
    /// are), so a request is valid exactly when its normal form is, and an invalid
    /// request never shares an ETag with a valid one.
    pub fn normalized(&self) -> FaceRequest {
        let mut features = self.features.clone();
        for feature in features.values_mut() {
            if feature.caricature == Some(1.0) {
                feature.caricature = None;
            }
            // −0 is 0: the same face, so the same canonical form (and ETag).
            for value in feature.measurements.values_mut().chain(feature.normalized.values_mut()) {
                *value += 0.0;
            }
            for value in feature.texture.values_mut() {
                *value += 0.0;
            }
        }
        features.retain(|id, feature| feature_index(id).is_none() || *feature != FeatureRequest::default());
        let random = self.random.as_ref().and_then(|random| {
            let listed: Option<Vec<usize>> = match &random.features {
                None => Some((0..Region::FEATURES.len()).collect()),
                Some(list) => list.iter().map(|id| feature_index(id)).collect(),
            };
            let Some(mut indices) = listed else { return Some(random.clone()) };
            // A random face draws measurements only: a feature with all of them given
            // draws nothing.
            indices.retain(|&i| !all_measurements_given(&features, Region::FEATURES[i]));
            indices.sort_unstable();
            indices.dedup();
            let seed = random.seed;
            match indices.len() {
                0 => None,
                n if n == Region::FEATURES.len() => Some(RandomRequest { seed, features: None }),
                _ => Some(RandomRequest {
                    seed,
                    features: Some(indices.iter().map(|&i| Region::FEATURES[i].name().to_string()).collect()),
                }),
            }
        });
        FaceRequest { base: self.base.clone(), features, random }
    }
}

/// Whether the request gives every measurement of `feature` (in real units or
/// normalized).
fn all_measurements_given(features: &BTreeMap<String, FeatureRequest>, feature: Region) -> bool {
    let Some(given) = features.get(feature.name()) else { return false };
    MEASUREMENTS
        .iter()
        .filter(|m| m.feature == feature)
        .all(|m| given.measurements.contains_key(m.id) || given.normalized.contains_key(m.id))
}

/// The index of a feature id (`eyes`, `nose`, `mouth`, `chin`) in [`Region::FEATURES`].
pub(crate) fn feature_index(id: &str) -> Option<usize> {
    Region::FEATURES.iter().position(|r| r.name() == id)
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
    #[serde(deserialize_with = "integer")]
    pub seed: u64,
    /// Default: all four features.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub features: Option<Vec<String>>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputOptions {
    /// Mesh level 0, 1 or 2.
    #[serde(default = "default_level", deserialize_with = "integer")]
    pub level: u8,
    #[serde(default)]
    pub texture: TextureOutput,
}

impl OutputOptions {
    /// The level and the JPEG quality in range. The handlers check this before the ETag
    /// (no 304 for options the model would refuse) and the model again for its own
    /// callers.
    pub fn check(&self) -> Result<(), RequestError> {
        if self.level as usize > crate::fit::LEVELS {
            return Err(RequestError::out_of_range(
                "/output/level",
                format!("the mesh level must be 0, 1 or 2, got {}", self.level),
            ));
        }
        if let TextureOutput::Jpeg { quality } = self.texture {
            if !(1..=100).contains(&quality) {
                return Err(RequestError::out_of_range(
                    "/output/texture/quality",
                    format!("the JPEG quality must be 1–100, got {quality}"),
                ));
            }
        }
        Ok(())
    }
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
        #[serde(default = "default_quality", deserialize_with = "integer")]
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

/// An unsigned integer member, also given as a number with no fraction (`1.0`, `4e1`):
/// JSON has one number type, and JSON Schema's `integer` (openapi.yaml) admits both, so
/// a client that writes `1.0` sends a valid request. A fraction, a negative number or one
/// beyond the type is refused with serde's usual message ("invalid type: floating point
/// `1.5`, expected u8"; `crate::http::body` puts it in the API's words). So is a number
/// written with a fraction or an exponent from 2^53 on: as a double it may already have
/// been rounded to a neighbouring integer (`9007199254740993.0` reads as …992), and a seed
/// must not change silently. Numbers are read as doubles, so `0.99999999999999999` is 1.
fn integer<'de, D, T>(deserializer: D) -> Result<T, D::Error>
where
    D: serde::Deserializer<'de>,
    T: TryFrom<u64>,
{
    struct Integer<T>(std::marker::PhantomData<T>);
    impl<T: TryFrom<u64>> serde::de::Visitor<'_> for Integer<T> {
        type Value = T;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            // The Rust type's name, as serde's own integer visitors say it.
            let name = std::any::type_name::<T>();
            f.write_str(name.rsplit("::").next().unwrap_or(name))
        }
        fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<T, E> {
            T::try_from(v).map_err(|_| E::invalid_value(serde::de::Unexpected::Unsigned(v), &self))
        }
        fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<T, E> {
            match u64::try_from(v) {
                Ok(v) => self.visit_u64(v),
                Err(_) => Err(E::invalid_value(serde::de::Unexpected::Signed(v), &self)),
            }
        }
        fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<T, E> {
            if v.fract() != 0.0 || !v.is_finite() {
                return Err(E::invalid_type(serde::de::Unexpected::Float(v), &self));
            }
            // Below 2^64, an integral f64 converts to u64 exactly.
            let Some(t) =
                (0.0..18_446_744_073_709_551_616.0).contains(&v).then(|| T::try_from(v as u64).ok()).flatten()
            else {
                return Err(E::invalid_value(serde::de::Unexpected::Float(v), &self));
            };
            if v >= EXACT_INTEGERS {
                return Err(E::custom(format_args!(
                    "the number {v:e} is 2^53 or more, where a number with a fraction or an exponent \
                     may have been rounded; write it as an integer (digits only)"
                )));
            }
            Ok(t)
        }
    }
    deserializer.deserialize_any(Integer(std::marker::PhantomData))
}

/// 2^53: below it, every integer is exactly a double and no other integer rounds to it.
const EXACT_INTEGERS: f64 = 9_007_199_254_740_992.0;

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

impl TransferRequest {
    /// The canonical request, tagged with its kind (`{"transfer": …}`); see
    /// [`SynthesizeRequest::canonical`]. The items are a set of features, one each:
    /// they are sorted into the features' order when every one names a known
    /// feature once (otherwise the request is refused anyway, pointing into the
    /// caller's own order).
    pub fn canonical(&self) -> Value {
        let mut features = self.features.clone();
        let mut indices: Vec<Option<usize>> = features.iter().map(|item| feature_index(&item.feature)).collect();
        indices.sort_unstable();
        let distinct = indices.windows(2).all(|w| w[0] != w[1]);
        if indices.iter().all(Option::is_some) && distinct {
            features.sort_by_key(|item| feature_index(&item.feature));
        }
        let request = TransferRequest { source: self.source.normalized(), features, output: self.output };
        json!({ "transfer": request })
    }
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

/// A number for a message: at most 6 significant digits, in scientific notation when
/// |x| ≥ 1e6 or |x| < 1e-3 (`1e20`, `1.84467e19`, `36.5`).
pub fn short_number(x: f64) -> String {
    let trim = |s: &str| -> String {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s.to_string()
        }
    };
    let a = x.abs();
    if x == 0.0 || !x.is_finite() {
        format!("{x}")
    } else if !(1e-3..1e6).contains(&a) {
        let s = format!("{x:.5e}");
        let (mantissa, exponent) = s.split_once('e').unwrap_or((&s, "0"));
        format!("{}e{exponent}", trim(mantissa))
    } else {
        let decimals = (5 - a.log10().floor() as i32).max(0) as usize;
        trim(&format!("{x:.decimals$}"))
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

    fn synthesize(body: &str) -> Value {
        serde_json::from_str::<SynthesizeRequest>(body).unwrap().canonical()
    }

    #[test]
    fn requests_for_the_same_face_have_one_canonical_form() {
        let same = |a: &str, b: &str| assert_eq!(synthesize(a), synthesize(b), "{a} and {b}");
        let nose = r#""nose": {"measurements": {"nose_width": 40}}"#;
        same(
            &format!(r#"{{"features": {{{nose}}}}}"#),
            r#"{"features": {"nose": {"measurements": {"nose_width": 40.0}, "caricature": 1}}}"#,
        );
        same("{}", r#"{"features": {"nose": {}, "chin": {"caricature": 1.0}}}"#);
        same(
            r#"{"features": {"mouth": {"measurements": {"upper_lip_inclination": 0}, "texture": {"mouth_skin_dark": 0.5}}}}"#,
            r#"{"features": {"mouth": {"measurements": {"upper_lip_inclination": -0.0}, "texture": {"mouth_skin_dark": 0.5}}}}"#,
        );
        same(
            r#"{"features": {"mouth": {"normalized": {"upper_lip_inclination": -0}}}}"#,
            r#"{"features": {"mouth": {"normalized": {"upper_lip_inclination": 0}}}}"#,
        );
        same("{}", r#"{"base": "average", "random": {"seed": 1, "features": []}, "output": {}}"#);
        same(
            r#"{"random": {"seed": 7}}"#,
            r#"{"random": {"seed": 7, "features": ["chin", "mouth", "nose", "eyes", "nose"]}}"#,
        );
        same(
            r#"{"random": {"seed": 7, "features": ["eyes", "nose"]}}"#,
            r#"{"random": {"seed": 7, "features": ["nose", "eyes", "nose"]}}"#,
        );
        assert_eq!(
            synthesize(r#"{"random": {"seed": 7, "features": ["nose", "eyes"]}}"#)["synthesize"]["random"]["features"],
            json!(["eyes", "nose"])
        );
        // A random feature with every measurement given (some normalized) draws nothing.
        let nose_ids: Vec<&str> = MEASUREMENTS.iter().filter(|m| m.feature == Region::Nose).map(|m| m.id).collect();
        let (real, normalized) = nose_ids.split_at(3);
        let given = format!(
            r#""nose": {{"measurements": {{{}}}, "normalized": {{{}}}}}"#,
            real.iter().map(|id| format!(r#""{id}": 30"#)).collect::<Vec<_>>().join(", "),
            normalized.iter().map(|id| format!(r#""{id}": 0.5"#)).collect::<Vec<_>>().join(", ")
        );
        same(
            &format!(r#"{{"features": {{{given}}}}}"#),
            &format!(r#"{{"features": {{{given}}}, "random": {{"seed": 7, "features": ["nose"]}}}}"#),
        );
        same(
            &format!(r#"{{"features": {{{given}}}, "random": {{"seed": 7, "features": ["eyes", "mouth", "chin"]}}}}"#),
            &format!(r#"{{"features": {{{given}}}, "random": {{"seed": 7}}}}"#),
        );
    }

    #[test]
    fn requests_for_different_faces_or_invalid_ones_keep_their_differences() {
        let differ = |a: &str, b: &str| assert_ne!(synthesize(a), synthesize(b), "{a} and {b}");
        differ("{}", r#"{"features": {"nose": {"caricature": 1.5}}}"#);
        differ("{}", r#"{"random": {"seed": 1}}"#);
        differ(r#"{"random": {"seed": 1}}"#, r#"{"random": {"seed": 2}}"#);
        differ(r#"{"random": {"seed": 1}}"#, r#"{"random": {"seed": 1, "features": ["nose"]}}"#);
        // One measurement short of all: the rest of the feature is still drawn.
        let almost: Vec<String> = MEASUREMENTS
            .iter()
            .filter(|m| m.feature == Region::Chin)
            .skip(1)
            .map(|m| format!(r#""{}": 30"#, m.id))
            .collect();
        let chin = format!(r#""chin": {{"measurements": {{{}}}}}"#, almost.join(", "));
        differ(
            &format!(r#"{{"features": {{{chin}}}}}"#),
            &format!(r#"{{"features": {{{chin}}}, "random": {{"seed": 1, "features": ["chin"]}}}}"#),
        );
        differ("{}", r#"{"output": {"level": 1}}"#);
        // An unknown feature id is kept, so the model refuses it (and it shares no ETag).
        differ("{}", r#"{"features": {"nosee": {}}}"#);
        differ(r#"{"random": {"seed": 1, "features": []}}"#, r#"{"random": {"seed": 1, "features": ["nosee"]}}"#);
    }

    #[test]
    fn transfer_items_are_a_set_in_the_canonical_form_unless_they_repeat_a_feature() {
        let item = |f: &str| format!(r#"{{"feature": "{f}", "from": {{"example": "S001"}}}}"#);
        let transfer = |items: &[&str]| {
            let body = format!(r#"{{"features": [{}]}}"#, items.iter().map(|f| item(f)).collect::<Vec<_>>().join(","));
            serde_json::from_str::<TransferRequest>(&body).unwrap().canonical()
        };
        assert_eq!(transfer(&["nose", "eyes"]), transfer(&["eyes", "nose"]));
        assert_eq!(transfer(&["chin", "nose"])["transfer"]["features"][0]["feature"], "nose");
        // Repeated or unknown features are refused by the model at the caller's index.
        assert_eq!(transfer(&["nose", "eyes", "nose"])["transfer"]["features"][0]["feature"], "nose");
        assert_eq!(transfer(&["nose", "eyes", "nose"])["transfer"]["features"][1]["feature"], "eyes");
        assert_eq!(transfer(&["nose", "ear"])["transfer"]["features"][1]["feature"], "ear");
        let source: TransferRequest =
            serde_json::from_str(r#"{"source": {"features": {"eyes": {"caricature": 1}}}, "features": []}"#).unwrap();
        assert_eq!(source.canonical(), TransferRequest::default().canonical());
    }

    #[test]
    fn integer_members_take_numbers_without_a_fraction() {
        let r: SynthesizeRequest = serde_json::from_str(
            r#"{"random": {"seed": 7.0}, "output": {"level": 1.0, "texture": {"format": "jpeg", "quality": 8e1}}}"#,
        )
        .unwrap();
        assert_eq!(r.random.as_ref().unwrap().seed, 7);
        assert_eq!(r.output.level, 1);
        assert_eq!(r.output.texture, TextureOutput::Jpeg { quality: 80 });
        assert_eq!(
            r.canonical(),
            serde_json::from_str::<SynthesizeRequest>(
                r#"{"random": {"seed": 7}, "output": {"level": 1, "texture": {"format": "jpeg", "quality": 80}}}"#,
            )
            .unwrap()
            .canonical()
        );
        let seed: RandomRequest = serde_json::from_str(r#"{"seed": 18446744073709551615}"#).unwrap();
        assert_eq!(seed.seed, u64::MAX);
        let seed: RandomRequest = serde_json::from_str(r#"{"seed": 9007199254740991.0}"#).unwrap();
        assert_eq!(seed.seed, (1 << 53) - 1);
        for (body, message) in [
            (r#"{"output": {"level": 1.5}}"#, "invalid type: floating point `1.5`, expected u8"),
            (r#"{"output": {"level": -1}}"#, "invalid value: integer `-1`, expected u8"),
            (r#"{"output": {"level": 256}}"#, "invalid value: integer `256`, expected u8"),
            (r#"{"output": {"level": 1e20}}"#, "invalid value: floating point `1e+20`, expected u8"),
            (r#"{"random": {"seed": 18446744073709551616}}"#, "expected u64"),
            (r#"{"random": {"seed": 9007199254740993.0}}"#, "is 2^53 or more"),
            (r#"{"random": {"seed": 1e19}}"#, "write it as an integer (digits only)"),
            (r#"{"random": {"seed": "7"}}"#, "invalid type: string \"7\", expected u64"),
        ] {
            let err = serde_json::from_str::<SynthesizeRequest>(body).unwrap_err().to_string();
            assert!(err.contains(message), "{body}: {err}");
        }
    }

    #[test]
    fn numbers_in_messages_are_short() {
        for (x, want) in [
            (1e308, "1e308"),
            (-1e20, "-1e20"),
            (18446744073709551616.0, "1.84467e19"),
            (1e-320, "9.99989e-321"),
            (0.0001234, "1.234e-4"),
            (36.5, "36.5"),
            (-1.0, "-1"),
            (0.001, "0.001"),
            (123456.7, "123457"),
            (2.0 / 3.0, "0.666667"),
            (0.0, "0"),
        ] {
            assert_eq!(short_number(x), want, "{x:e}");
        }
    }

    #[test]
    fn jpeg_quality_outside_1_to_100_is_refused() {
        let mut o = OutputOptions::default();
        assert!(o.check().is_ok());
        o.texture = TextureOutput::Jpeg { quality: 0 };
        assert_eq!(o.check().unwrap_err().pointer, "/output/texture/quality");
        o.texture = TextureOutput::Jpeg { quality: 100 };
        assert!(o.check().is_ok());
        o.level = 3;
        assert_eq!(o.check().unwrap_err().pointer, "/output/level");
    }

    #[test]
    fn pointer_tokens_are_escaped() {
        assert_eq!(pointer_token("a/b~c"), "a~1b~0c");
    }
}
