//! Request bodies: media type, size and JSON, each failure a [`Problem`] naming the member
//! at fault by JSON pointer.
//!
//! Parsing runs in two passes over the (at most 64 KiB) body:
//! 1. a syntax scan that tracks the pointer of every value, so that a literal `NaN`,
//!    `Infinity` or `-Infinity` (which serde_json reports as a syntax error) or a number
//!    beyond f64 becomes `422 out-of-range` at that member, a duplicate object member
//!    (serde_json would silently keep the last) becomes `422 invalid-field`, and anything
//!    else that is not JSON becomes `400 malformed-json`;
//! 2. the typed parse (serde_path_to_error for the path): on JSON that is known to be
//!    well-formed, every error is a shape error, `422 invalid-field` (or `out-of-range`
//!    for an integer beyond its type), its message put in the API's words by
//!    `api_detail` (no Rust type names) and its pointer completed below an internally
//!    tagged enum, whose members serde_path_to_error cannot see (`buffered_member`);
//! 3. serde's derived structs also accept a JSON array of their fields in order
//!    (`"output": [1]` would be level 1); the API is objects only, so where the parsed
//!    request re-serializes to an object the body must have had an object (checked only
//!    when the body holds an array at all); where the parse failed inside such an array
//!    (or at a texture object given as one), the error names the array, not one of its
//!    elements (`misplaced_array`).
//!
//! The ETag and the provenance come from the parsed request's canonical form
//! (`SynthesizeRequest::canonical`, `TransferRequest::canonical`), not from the body.

use std::cell::RefCell;
use std::collections::BTreeSet;
use std::fmt;

use axum::body::Bytes;
use axum::body::HttpBody;
use axum::extract::rejection::BytesRejection;
use axum::extract::Request;
use axum::http::header::{CONNECTION, CONTENT_ENCODING, CONTENT_TYPE, TRANSFER_ENCODING};
use axum::http::{HeaderMap, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde::de::{self, DeserializeOwned, DeserializeSeed, Deserializer, MapAccess, SeqAccess, Visitor};
use serde::Serialize;
use serde_json::Value;

use crate::http::problem::Problem;
use crate::synth::{pointer_token, short_number};

/// Largest accepted request body.
pub const MAX_BODY_BYTES: usize = 64 * 1024;

/// `Content-Type` must be `application/json`; parameters are allowed, but a charset other
/// than UTF-8 is not (JSON is UTF-8, RFC 8259 §8.1).
pub fn check_content_type(headers: &HeaderMap) -> Result<(), Problem> {
    // Content-Type takes one value (RFC 9110 §8.3): two of them are ambiguous, and which
    // one a proxy on the way believed is anyone's guess.
    if headers.get_all(CONTENT_TYPE).iter().nth(1).is_some() {
        return Err(Problem::unsupported_media_type("the request has more than one Content-Type; send one"));
    }
    let Some(value) = headers.get(CONTENT_TYPE) else {
        return Err(Problem::unsupported_media_type("the request has no Content-Type; send `application/json`"));
    };
    let text = value.to_str().unwrap_or("");
    let mut parts = text.split(';');
    let essence = parts.next().unwrap_or("").trim();
    if !essence.eq_ignore_ascii_case("application/json") {
        return Err(Problem::unsupported_media_type(format!(
            "Content-Type `{}` is not accepted; send `application/json`",
            text.chars().take(100).collect::<String>()
        )));
    }
    for param in parts {
        let (name, value) = param.split_once('=').unwrap_or((param, ""));
        let value = value.trim().trim_matches('"');
        if name.trim().eq_ignore_ascii_case("charset") && !value.eq_ignore_ascii_case("utf-8") {
            return Err(Problem::unsupported_media_type(format!("charset `{value}` is not accepted; JSON is UTF-8")));
        }
    }
    Ok(())
}

/// Layer of the routes that take a JSON body: a request whose media type or content
/// coding is wrong, or whose declared length is more than [`MAX_BODY_BYTES`], is
/// answered at once, before any of its body is read. Otherwise the service waited for the whole body (up
/// to the request timeout, then 408) before saying 415 or 413, and answered
/// `Expect: 100-continue` with `100 Continue`, inviting a 100 MB upload it would refuse.
pub async fn refuse_before_reading(request: Request, next: Next) -> Response {
    // hyper's reading of Content-Length (a list of equal values included).
    let declared = Some(request.body().size_hint().lower()).filter(|&n| n > 0);
    let early = check_content_type(request.headers())
        .and_then(|()| check_content_encoding(request.headers()))
        .and_then(|()| match declared {
            Some(length) if length > MAX_BODY_BYTES as u64 => Err(Problem::body_too_large(MAX_BODY_BYTES)),
            _ => Ok(()),
        });
    match early {
        Ok(()) => next.run(request).await,
        // The body is left unread, so what follows it on the connection is not a request:
        // say so (RFC 9112 §9.6), as the 408 does, rather than just closing.
        Err(problem) if declared.is_some() || request.headers().contains_key(TRANSFER_ENCODING) => {
            problem.with_header(CONNECTION, "close").into_response()
        }
        Err(problem) => problem.into_response(),
    }
}

/// The body is read as sent: a compressed one (`Content-Encoding: gzip`) would be
/// reported as malformed JSON, and a plain one labelled compressed served as if it were
/// not, so any coding but `identity` is refused by name (RFC 9110 §15.5.16).
fn check_content_encoding(headers: &HeaderMap) -> Result<(), Problem> {
    for value in headers.get_all(CONTENT_ENCODING) {
        let text = value.to_str().unwrap_or("?");
        // Empty list elements count for nothing (RFC 9110 §5.6.1).
        let mut codings = text.split(',').map(str::trim).filter(|c| !c.is_empty());
        if codings.any(|coding| !coding.eq_ignore_ascii_case("identity")) {
            return Err(Problem::unsupported_media_type(format!(
                "Content-Encoding `{}` is not accepted; send the JSON uncompressed",
                text.chars().take(100).collect::<String>()
            )));
        }
    }
    Ok(())
}

/// The body of a JSON request: media type, size, then [`parse`].
pub fn read_json<T: DeserializeOwned + Serialize>(
    headers: &HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<T, Problem> {
    check_content_type(headers)?;
    let bytes = match body {
        Ok(b) => b,
        Err(r) if r.status() == StatusCode::PAYLOAD_TOO_LARGE => return Err(Problem::body_too_large(MAX_BODY_BYTES)),
        Err(r) => {
            return Err(Problem::malformed_json(format!("the request body could not be read: {}", r.body_text())))
        }
    };
    if bytes.len() > MAX_BODY_BYTES {
        return Err(Problem::body_too_large(MAX_BODY_BYTES));
    }
    parse(&bytes)
}

/// Parses a request body into `T`; see the module documentation.
pub fn parse<T: DeserializeOwned + Serialize>(bytes: &[u8]) -> Result<T, Problem> {
    // serde_json would say "EOF while parsing a value" and "invalid unicode code point":
    // true, but neither says what the caller sent.
    if bytes.iter().all(u8::is_ascii_whitespace) {
        return Err(Problem::malformed_json(
            "the request body is empty: send a JSON object (openapi.yaml has the fields)",
        ));
    }
    if let Err(e) = std::str::from_utf8(bytes) {
        return Err(Problem::malformed_json(format!(
            "the body is not UTF-8 (byte {} is 0x{:02X}); JSON must be sent as UTF-8 (RFC 8259 §8.1)",
            e.valid_up_to(),
            bytes[e.valid_up_to()]
        )));
    }
    let has_arrays = scan(bytes)?;
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value: T = serde_path_to_error::deserialize(&mut de).map_err(|e| shape_problem(bytes, &e))?;
    if has_arrays {
        let reserialized = serde_json::to_value(&value)
            .map_err(|e| Problem::invalid_field("", format!("the request cannot be represented: {e}")))?;
        let original: Value = serde_json::from_slice(bytes).map_err(|e| Problem::malformed_json(e.to_string()))?;
        objects_where_expected(&original, &reserialized, &mut String::new())?;
    }
    Ok(value)
}

/// Pass 3: wherever `reserialized` has an object, `original` must not have had an array.
fn objects_where_expected(original: &Value, reserialized: &Value, pointer: &mut String) -> Result<(), Problem> {
    match (original, reserialized) {
        (Value::Array(_), Value::Object(_)) => Err(Problem::invalid_field(pointer.clone(), ARRAY_FOR_OBJECT)),
        (Value::Object(o), Value::Object(c)) => {
            for (key, value) in o {
                if let Some(canonical) = c.get(key) {
                    let len = pointer.len();
                    pointer.push('/');
                    pointer.push_str(&pointer_token(key));
                    objects_where_expected(value, canonical, pointer)?;
                    pointer.truncate(len);
                }
            }
            Ok(())
        }
        (Value::Array(o), Value::Array(c)) => {
            for (i, (value, canonical)) in o.iter().zip(c).enumerate() {
                let len = pointer.len();
                pointer.push_str(&format!("/{i}"));
                objects_where_expected(value, canonical, pointer)?;
                pointer.truncate(len);
            }
            Ok(())
        }
        _ => Ok(()),
    }
}

/// serde_json's message without its " at line L column C" suffix.
fn message(e: &serde_json::Error) -> String {
    let text = e.to_string();
    match text.rfind(" at line ") {
        Some(i) if e.line() > 0 => text[..i].to_string(),
        _ => text,
    }
}

/// The name between the first pair of backticks after `prefix`, e.g. the field of
/// "unknown field `x`, expected …".
fn quoted_after<'a>(text: &'a str, prefix: &str) -> Option<&'a str> {
    let rest = text.strip_prefix(prefix)?.strip_prefix('`')?;
    rest.split('`').next()
}

fn shape_problem(bytes: &[u8], e: &serde_path_to_error::Error<serde_json::Error>) -> Problem {
    let mut pointer = path_pointer(e.path());
    let msg = message(e.inner());
    // An internally tagged enum buffers its content, so the path stops at the object: name the member.
    for prefix in ["unknown field ", "missing field ", "duplicate field "] {
        if let Some(field) = quoted_after(&msg, prefix) {
            let token = format!("/{}", pointer_token(field));
            if !pointer.ends_with(&token) {
                pointer.push_str(&token);
            }
        }
    }
    // The body is known to be well-formed JSON (pass 1), so this parse only fails on a bug.
    let original: Option<Value> = serde_json::from_slice(bytes).ok();
    if let Some(array) = original.as_ref().and_then(|v| misplaced_array(v, &pointer)) {
        return Problem::invalid_field(array, ARRAY_FOR_OBJECT);
    }
    let at = |pointer: &str| original.as_ref().and_then(|v| v.pointer(pointer));
    if let Some(member) = at(&pointer).and_then(|v| buffered_member(v, &pointer, &msg)) {
        pointer.push('/');
        pointer.push_str(&pointer_token(&member));
    }
    let (out_of_range, detail) = api_detail(&msg, &pointer, at(&pointer));
    if out_of_range {
        Problem::out_of_range(pointer, detail)
    } else {
        Problem::invalid_field(pointer, detail)
    }
}

/// The detail of an array given where the API has an object.
const ARRAY_FOR_OBJECT: &str = "invalid type: array, expected an object";

/// Where the API has arrays: a transfer's items and a `random`'s feature list (in a
/// synthesize request or a transfer's source). (`/features` of a synthesize request is
/// an object, but serde refuses an array there at `/features` itself.)
const ARRAYS: [&str; 3] = ["/features", "/random/features", "/source/random/features"];

/// The pointer of an array in `original` at or above `pointer` that the API has as an
/// object: serde reads an array into a struct field by field, so an error inside it
/// would otherwise point at one of its elements (`/output/1` for `"output": [1, 2]`).
/// At `pointer` itself only a texture object counts: serde reads it buffered, so its
/// errors stop there (`buffered_member`) whatever the element at fault.
fn misplaced_array(original: &Value, pointer: &str) -> Option<String> {
    let above = pointer.match_indices('/').map(|(i, _)| &pointer[..i]);
    let texture = pointer.ends_with("/output/texture").then_some(pointer);
    above.chain(texture).find_map(|at| {
        let misplaced = matches!(original.pointer(at), Some(Value::Array(_))) && !ARRAYS.contains(&at);
        misplaced.then(|| at.to_string())
    })
}

/// The name of [`crate::synth::TextureOutput`]'s tag, the one internally tagged enum of the
/// requests.
const TEXTURE_TAG: &str = "format";

/// The members of a texture object besides its tag (a jpeg's).
const TEXTURE_MEMBERS: [&str; 1] = ["quality"];

/// The member of a texture object (`…/output/texture`) that a type or value error raised
/// inside it is about.
///
/// serde reads an internally tagged enum into a buffer first and the variant from that, so
/// serde_path_to_error sees no member below the object and the path stops there. Inside
/// the object, such an error is about a member other than the tag (an error in the tag is
/// tracked to `…/format`); when there are several, the one holding the value the message
/// names, and of those the one the texture knows.
fn buffered_member(value: &Value, pointer: &str, msg: &str) -> Option<String> {
    let Value::Object(members) = value else { return None };
    if !pointer.ends_with("/output/texture") {
        return None;
    }
    let (unexpected, expected) = split_type_error(msg)?;
    if expected.starts_with("internally tagged enum") || expected == "variant identifier" {
        return None;
    }
    let mut candidates: Vec<&String> = members.keys().filter(|k| *k != TEXTURE_TAG).collect();
    if candidates.len() > 1 {
        candidates.retain(|k| matches_unexpected(unexpected, &members[k.as_str()]));
    }
    if candidates.len() > 1 {
        // An unknown member is refused as unknown, so a type error is about a known one.
        candidates.retain(|k| TEXTURE_MEMBERS.contains(&k.as_str()));
    }
    match candidates[..] {
        [only] => Some(only.clone()),
        _ => None,
    }
}

/// serde's "invalid type: U, expected E" or "invalid value: U, expected E" as (U, E).
fn split_type_error(msg: &str) -> Option<(&str, &str)> {
    let rest = msg.strip_prefix("invalid type: ").or_else(|| msg.strip_prefix("invalid value: "))?;
    // U may be a string holding ", expected "; E (a type's description) never does.
    rest.rsplit_once(", expected ")
}

/// Whether serde's description of an unexpected value (`string "x"`, `integer `3``,
/// `floating point `1.5``, `boolean `true``, `sequence`, `map`) is of `value`.
fn matches_unexpected(unexpected: &str, value: &Value) -> bool {
    let quoted = |prefix: &str| unexpected.strip_prefix(prefix).and_then(|r| r.strip_prefix('`')?.strip_suffix('`'));
    match value {
        Value::String(s) => unexpected.strip_prefix("string ") == Some(format!("{s:?}").as_str()),
        Value::Bool(b) => quoted("boolean ") == Some(if *b { "true" } else { "false" }),
        Value::Number(n) => {
            if let Some(i) = quoted("integer ").and_then(|t| t.parse::<i128>().ok()) {
                n.as_i64().map(i128::from).or(n.as_u64().map(i128::from)) == Some(i)
            } else if let Some(x) = quoted("floating point ").and_then(|t| t.parse::<f64>().ok()) {
                n.as_f64() == Some(x)
            } else {
                false
            }
        }
        Value::Array(_) => unexpected == "sequence",
        Value::Object(_) => unexpected == "map",
        Value::Null => unexpected == "null" || unexpected == "unit value",
    }
}

/// An integer member of the requests: its name and the values it accepts.
struct IntegerMember {
    name: &'static str,
    /// As in "… must be 0, 1 or 2".
    accepted: &'static str,
    /// As in "expected an integer: 0, 1 or 2".
    expected: &'static str,
}

/// The integer member at `pointer`, by its place in the requests (`/output/level` of
/// either route, `/random/seed` of a synthesize request or a transfer's source).
fn integer_member(pointer: &str) -> Option<IntegerMember> {
    if pointer.ends_with("/output/level") {
        Some(IntegerMember { name: "the mesh level", accepted: "0, 1 or 2", expected: "an integer: 0, 1 or 2" })
    } else if pointer.ends_with("/output/texture/quality") {
        Some(IntegerMember { name: "the JPEG quality", accepted: "1–100", expected: "an integer from 1 to 100" })
    } else if pointer.ends_with("/random/seed") {
        Some(IntegerMember {
            name: "the seed",
            accepted: "an integer from 0 to 18446744073709551615",
            expected: "an integer from 0 to 18446744073709551615",
        })
    } else {
        None
    }
}

/// The largest value of a Rust unsigned integer type, by serde's name for it.
fn unsigned_max(type_name: &str) -> Option<u64> {
    Some(match type_name {
        "u8" => u8::MAX.into(),
        "u16" => u16::MAX.into(),
        "u32" => u32::MAX.into(),
        "u64" | "usize" => u64::MAX,
        _ => return None,
    })
}

/// What serde expects, in the API's words.
fn expected_words(expected: &str, pointer: &str) -> String {
    let words = match expected {
        "f64" | "f32" => "a number",
        "a sequence" => "an array",
        "a map" => "an object",
        "internally tagged enum TextureOutput" => "an object with a `format` of \"png\" or \"jpeg\"",
        "variant identifier" if pointer.ends_with("/format") => "\"png\" or \"jpeg\"",
        "variant identifier" | "field identifier" => "a string",
        e if unsigned_max(e).is_some() => {
            return integer_member(pointer).map_or("a non-negative integer", |m| m.expected).to_string()
        }
        e if e.starts_with("struct ") || e.starts_with("tuple struct ") || e.starts_with("internally tagged enum ") => {
            "an object"
        }
        e if e.starts_with("enum ") => "a string",
        e => e,
    };
    words.to_string()
}

/// serde's description of the value it got, in the API's words.
fn unexpected_words(unexpected: &str) -> String {
    match unexpected {
        "sequence" => "array".to_string(),
        "map" => "object".to_string(),
        "unit value" => "null".to_string(),
        u => match u.strip_prefix("floating point ") {
            Some(x) => format!("number {x}"),
            None => u.to_string(),
        },
    }
}

/// A JSON value described as [`unexpected_words`] would.
fn describe(value: &Value) -> String {
    match value {
        Value::String(s) => format!("string {s:?}"),
        Value::Bool(b) => format!("boolean `{b}`"),
        Value::Number(n) if n.is_f64() => format!("number `{n}`"),
        Value::Number(n) => format!("integer `{n}`"),
        Value::Array(_) => "array".to_string(),
        Value::Object(_) => "object".to_string(),
        Value::Null => "null".to_string(),
    }
}

/// serde's message for a shape error at `pointer` in the API's words (no Rust type
/// names), and whether it is an out-of-range value rather than a wrong type. `found` is
/// the request's value at `pointer`, when it has one.
fn api_detail(msg: &str, pointer: &str, found: Option<&Value>) -> (bool, String) {
    if let Some((unexpected, expected)) = split_type_error(msg) {
        if let Some(max) = unsigned_max(expected) {
            // An integer beyond the type (serde_json reads an integer beyond 64 bits as a
            // float, so an integral float beyond it is one too).
            let got = if let Some(i) = unexpected.strip_prefix("integer `").and_then(|r| r.strip_suffix('`')) {
                i.parse::<i128>().ok().filter(|&i| i < 0 || i > i128::from(max)).map(|_| i.to_string())
            } else {
                unexpected
                    .strip_prefix("floating point `")
                    .and_then(|r| r.strip_suffix('`'))
                    .and_then(|x| x.parse::<f64>().ok())
                    .filter(|x| x.fract() == 0.0 && (*x < 0.0 || *x >= max as f64 + 1.0))
                    .map(|x| match x == 18_446_744_073_709_551_616.0 && max == u64::MAX {
                        // The largest seeds, written with a fraction or an exponent, are
                        // read as 2^64: say why they are refused.
                        true => format!(
                            "{} as read (numbers are read as doubles: a seed near 2^64 written with a \
                             fraction or an exponent, 18446744073709551615.0, is rounded to 2^64 and must be \
                             written as digits only; 18446744073709551616 and above are out of range)",
                            short_number(x)
                        ),
                        false => short_number(x),
                    })
            };
            if let Some(got) = got {
                let detail = match integer_member(pointer) {
                    Some(m) => format!("{} must be {}, got {got}", m.name, m.accepted),
                    None => format!("the value must be an integer from 0 to {max}, got {got}"),
                };
                return (true, detail);
            }
        }
        let kind = msg.split(':').next().unwrap_or("invalid type");
        return (
            false,
            format!("{kind}: {}, expected {}", unexpected_words(unexpected), expected_words(expected, pointer)),
        );
    }
    if let Some(field) = msg.strip_prefix("unknown field `").and_then(|r| r.strip_suffix("`, there are no fields")) {
        let parent = pointer.rsplit_once('/').map_or("", |(p, _)| p);
        let detail = if !parent.ends_with("/output/texture") {
            format!("unknown field `{field}`: this object takes no members")
        } else if field == "quality" {
            "a png texture takes no members besides `format` (`quality` applies to jpeg)".to_string()
        } else {
            format!("unknown field `{field}`: a png texture takes no members besides `format`")
        };
        return (false, detail);
    }
    if msg.starts_with("invalid length ") && msg.contains(", expected struct ") {
        // serde's derived structs also read an array of their fields.
        return (false, ARRAY_FOR_OBJECT.to_string());
    }
    if msg == "expected value" {
        // serde_json's word for an externally tagged enum given neither a string nor an object.
        let expected = if pointer.ends_with("/mode") { "\"measurements\" or \"exact\"" } else { "a string" };
        return (false, format!("invalid type: {}, expected {expected}", found.map_or("a value".into(), describe)));
    }
    (false, msg.to_string())
}

/// A serde_path_to_error path as a JSON pointer.
pub fn path_pointer(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let mut pointer = String::new();
    for segment in path.iter() {
        match segment {
            Segment::Map { key } => {
                pointer.push('/');
                pointer.push_str(&pointer_token(key));
            }
            Segment::Seq { index } => {
                pointer.push('/');
                pointer.push_str(&index.to_string());
            }
            Segment::Enum { variant } => {
                pointer.push('/');
                pointer.push_str(&pointer_token(variant));
            }
            Segment::Unknown => {}
        }
    }
    pointer
}

/// Byte offset of serde_json's (1-based line, 1-based byte column), clamped to the input.
fn offset_of(bytes: &[u8], line: usize, column: usize) -> usize {
    let mut start = 0;
    if line > 1 {
        let mut seen = 1;
        for (i, &b) in bytes.iter().enumerate() {
            if b == b'\n' {
                seen += 1;
                if seen == line {
                    start = i + 1;
                    break;
                }
            }
        }
    }
    (start + column.saturating_sub(1)).min(bytes.len())
}

/// The non-finite literal (`NaN`, `Infinity`, `-Infinity`, `+Infinity`) that the token
/// around `offset` spells, if it is one.
fn non_finite_token(bytes: &[u8], offset: usize) -> Option<&str> {
    let is_delim = |b: u8| b" \t\r\n:,[]{}\"".contains(&b);
    let mut start = offset.min(bytes.len());
    while start > 0 && !is_delim(bytes[start - 1]) {
        start -= 1;
    }
    let end = bytes[start..].iter().position(|&b| is_delim(b)).map_or(bytes.len(), |n| start + n);
    let token = std::str::from_utf8(&bytes[start..end]).ok()?;
    ["NaN", "-NaN", "Infinity", "-Infinity", "+Infinity"].contains(&token).then_some(token)
}

/// The first of the numbers read as zero (`zeros`: place among the body's numbers,
/// pointer) whose literal has a non-zero digit before its exponent: one that underflowed.
fn underflow<'b>(bytes: &'b [u8], zeros: &[(usize, String)]) -> Option<(String, &'b str)> {
    if zeros.is_empty() {
        return None;
    }
    // The body is well-formed JSON here: outside strings, a token that starts with `-`
    // or a digit is a number, and the numbers come in the order serde_json read them.
    let mut literals = Vec::new();
    let (mut i, mut in_string) = (0, false);
    while i < bytes.len() {
        let b = bytes[i];
        if in_string {
            match b {
                b'\\' => i += 1,
                b'"' => in_string = false,
                _ => {}
            }
        } else if b == b'"' {
            in_string = true;
        } else if b == b'-' || b.is_ascii_digit() {
            let end = bytes[i..].iter().position(|c| !b"0123456789+-.eE".contains(c)).map_or(bytes.len(), |n| i + n);
            literals.push(&bytes[i..end]);
            i = end;
            continue;
        }
        i += 1;
    }
    zeros.iter().find_map(|(place, pointer)| {
        let literal = *literals.get(*place)?;
        let mantissa = literal.split(|&c| c == b'e' || c == b'E').next().unwrap_or(literal);
        mantissa
            .iter()
            .any(|c| (b'1'..=b'9').contains(c))
            .then(|| (pointer.clone(), std::str::from_utf8(literal).unwrap_or("?")))
    })
}

/// Where the syntax scan failed, and why, when it was not plain bad syntax.
#[derive(Default)]
struct ScanState {
    /// Pointer of the innermost value whose parse failed.
    failed_at: Option<String>,
    /// Pointer of a member that repeats a name in its object.
    duplicate: Option<String>,
    /// Whether the body holds an array anywhere.
    arrays: bool,
    /// Pointer of the first `null`: no member takes one (serde would read it as "absent"
    /// for an optional member but refuse it for others).
    null: Option<String>,
    /// How many numbers have been read, in the body's order.
    numbers: usize,
    /// The numbers read as a float zero: (their place in that order, pointer). A literal
    /// too small for a double (`1e-400`) is read as 0 without a word from serde_json,
    /// and the caller would be told of a 0 they never wrote.
    zeros: Vec<(usize, String)>,
}

struct Scan<'s> {
    pointer: String,
    state: &'s RefCell<ScanState>,
}

impl<'de> DeserializeSeed<'de> for Scan<'_> {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        let state = self.state;
        let pointer = self.pointer.clone();
        d.deserialize_any(self).inspect_err(|_| {
            let mut s = state.borrow_mut();
            if s.failed_at.is_none() {
                s.failed_at = Some(pointer);
            }
        })
    }
}

impl<'de> Visitor<'de> for Scan<'_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a JSON value")
    }
    fn visit_bool<E>(self, _: bool) -> Result<(), E> {
        Ok(())
    }
    fn visit_i64<E>(self, _: i64) -> Result<(), E> {
        self.state.borrow_mut().numbers += 1;
        Ok(())
    }
    fn visit_u64<E>(self, _: u64) -> Result<(), E> {
        self.state.borrow_mut().numbers += 1;
        Ok(())
    }
    fn visit_f64<E>(self, v: f64) -> Result<(), E> {
        let mut state = self.state.borrow_mut();
        if v == 0.0 {
            let place = state.numbers;
            state.zeros.push((place, self.pointer));
        }
        state.numbers += 1;
        Ok(())
    }
    fn visit_str<E>(self, _: &str) -> Result<(), E> {
        Ok(())
    }
    fn visit_unit<E>(self) -> Result<(), E> {
        self.state.borrow_mut().null.get_or_insert(self.pointer);
        Ok(())
    }
    fn visit_none<E>(self) -> Result<(), E> {
        self.state.borrow_mut().null.get_or_insert(self.pointer);
        Ok(())
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        self.state.borrow_mut().arrays = true;
        let mut index = 0usize;
        while seq.next_element_seed(Scan { pointer: format!("{}/{index}", self.pointer), state: self.state })?.is_some()
        {
            index += 1;
        }
        Ok(())
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let mut seen = BTreeSet::new();
        while let Some(key) = map.next_key::<String>()? {
            let pointer = format!("{}/{}", self.pointer, pointer_token(&key));
            if !seen.insert(key) {
                self.state.borrow_mut().duplicate = Some(pointer);
                return Err(de::Error::custom("duplicate member"));
            }
            map.next_value_seed(Scan { pointer, state: self.state })?;
        }
        Ok(())
    }
}

/// Pass 1: is the body one well-formed JSON value with finite numbers and unique names?
/// Returns whether it holds an array.
fn scan(bytes: &[u8]) -> Result<bool, Problem> {
    let state = RefCell::new(ScanState::default());
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let result = Scan { pointer: String::new(), state: &state }.deserialize(&mut de).and_then(|()| de.end());
    let state = state.into_inner();
    let Err(e) = result else {
        if let Some(pointer) = state.null {
            return Err(Problem::invalid_field(
                pointer,
                "`null` is not accepted: leave the member out for its default",
            ));
        }
        if let Some((pointer, token)) = underflow(bytes, &state.zeros) {
            return Err(Problem::out_of_range(
                pointer,
                format!(
                    "`{token}` is too small for a 64-bit float (the smallest is about 5e-324) and would be read as 0"
                ),
            ));
        }
        return Ok(state.arrays);
    };
    if let Some(pointer) = state.duplicate {
        let name = pointer.rsplit('/').next().unwrap_or("").replace("~1", "/").replace("~0", "~");
        return Err(Problem::invalid_field(pointer, format!("member `{name}` appears more than once in its object")));
    }
    let pointer = state.failed_at.unwrap_or_default();
    let msg = message(&e);
    if let Some(token) = non_finite_token(bytes, offset_of(bytes, e.line(), e.column())) {
        return Err(Problem::out_of_range(pointer, format!("`{token}` is not a number: values must be finite")));
    }
    if msg == "number out of range" {
        return Err(Problem::out_of_range(pointer, "the number is too large for a 64-bit float"));
    }
    // serde_json stops at 128 levels of nesting; no request is more than 5 deep, so such
    // a body is well-formed JSON but no request, and saying "malformed" would mislead.
    if msg == "recursion limit exceeded" {
        // The pointer to where the limit was hit is 128 tokens long; the top-level member
        // that holds it is what the caller has to change.
        let top = match bytes.iter().find(|b| !b.is_ascii_whitespace()) {
            Some(b'{') => pointer.split('/').take(2).collect::<Vec<_>>().join("/"),
            _ => String::new(),
        };
        return Err(Problem::invalid_field(
            top,
            "the JSON is nested more than 128 levels deep; no request of this API is nested more than 5",
        ));
    }
    // Some editors and Windows tools write one; RFC 8259 §8.1 says a JSON text must not
    // start with it, and "expected value at line 1 column 1" does not say what is there.
    if bytes.starts_with(b"\xEF\xBB\xBF") {
        return Err(Problem::malformed_json(
            "the body starts with a UTF-8 byte order mark (EF BB BF), which JSON does not allow (RFC 8259 §8.1); \
             send the JSON without it",
        ));
    }
    Err(Problem::malformed_json(if e.line() > 0 {
        format!("{msg} at line {} column {}", e.line(), e.column())
    } else {
        msg
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{SynthesizeRequest, TransferRequest};
    use axum::http::HeaderValue;

    fn synth(body: &str) -> Result<SynthesizeRequest, Problem> {
        parse(body.as_bytes())
    }

    fn refused(body: &str) -> (u16, String, Option<String>) {
        let p = synth(body).expect_err(body);
        (p.status.as_u16(), p.kind.to_string(), p.pointer)
    }

    #[test]
    fn well_formed_requests_parse() {
        assert_eq!(synth("{}").unwrap(), SynthesizeRequest::default());
        assert_eq!(synth(" {\"base\" : \"S001\"}\n").unwrap().base, "S001");
    }

    #[test]
    fn bad_syntax_is_400_with_the_position() {
        for body in ["", "{", r#"{"base": "x"} x"#, r#"{"base": 'x'}"#, "{\"base\": \"average\",}", "\u{feff}{}"] {
            let p = synth(body).expect_err(body);
            assert_eq!(p.status, StatusCode::BAD_REQUEST, "{body}: {p:?}");
            assert_eq!(p.kind, "malformed-json");
            assert_eq!(p.pointer, None);
        }
        let p = synth("{\n  \"base\": x}").unwrap_err();
        assert!(p.detail.contains("line 2 column 11"), "{}", p.detail);
        assert!(synth("\u{feff}{}").unwrap_err().detail.contains("byte order mark"));
        assert!(synth(" \n").unwrap_err().detail.starts_with("the request body is empty"));
        let not_utf8 = parse::<SynthesizeRequest>(b"{\"base\": \"S\xff01\"}").unwrap_err();
        assert_eq!(not_utf8.kind, "malformed-json");
        assert!(not_utf8.detail.starts_with("the body is not UTF-8 (byte 11 is 0xFF)"), "{}", not_utf8.detail);
    }

    #[test]
    fn a_number_too_small_for_a_double_is_named_not_read_as_zero() {
        let body = r#"{"features": {"nose": {"measurements": {"nose_width": 0.0, "nose_height": 0e5},
            "texture": {"nose_redness": 2.5e-400}}, "eyes": {"caricature": 1}}, "base": "-1e-9 \" 3e-999"}"#;
        let p = synth(body).unwrap_err();
        assert_eq!(p.kind, "out-of-range", "{p:?}");
        assert_eq!(p.pointer.as_deref(), Some("/features/nose/texture/nose_redness"));
        assert!(p.detail.contains("`2.5e-400` is too small"), "{}", p.detail);
        // Zeros written as zeros, and the digits of strings, are not numbers that underflowed.
        assert!(synth(r#"{"features": {"nose": {"caricature": -0.0e-400}}, "base": "1e-400"}"#).is_ok());
    }

    #[test]
    fn deep_nesting_is_named_as_such_not_as_malformed() {
        let deep = format!("{{\"base\": {}1{}}}", "[".repeat(200), "]".repeat(200));
        let p = synth(&deep).unwrap_err();
        assert_eq!((p.status, p.kind), (StatusCode::UNPROCESSABLE_ENTITY, "invalid-field"), "{}", p.detail);
        assert!(p.detail.contains("nested more than 128 levels"), "{}", p.detail);
        assert_eq!(p.pointer.as_deref(), Some("/base"));
        assert_eq!(synth(&"[".repeat(300)).unwrap_err().pointer.as_deref(), Some(""));
        // Unbalanced, it is still malformed.
        assert_eq!(synth(&format!("{{\"base\": {}", "[".repeat(5))).unwrap_err().kind, "malformed-json");
    }

    #[test]
    fn non_finite_literals_are_out_of_range_at_their_member() {
        for (body, pointer) in [
            (
                r#"{"features": {"nose": {"measurements": {"nose_width": NaN}}}}"#,
                "/features/nose/measurements/nose_width",
            ),
            (
                r#"{"features": {"nose": {"measurements": {"nose_width": -Infinity}}}}"#,
                "/features/nose/measurements/nose_width",
            ),
            (
                r#"{"features": {"nose": {"measurements": {"nose_width": Infinity }}}}"#,
                "/features/nose/measurements/nose_width",
            ),
            ("{\"features\": {\"a/b\": {\"caricature\":\n NaN}}}", "/features/a~1b/caricature"),
            (r#"{"random": {"seed": 1, "features": ["eyes", NaN]}}"#, "/random/features/1"),
            (
                r#"{"features": {"nose": {"measurements": {"nose_width": 1e999}}}}"#,
                "/features/nose/measurements/nose_width",
            ),
            ("NaN", ""),
        ] {
            assert_eq!(refused(body), (422, "out-of-range".into(), Some(pointer.into())), "{body}");
        }
        // A word that merely starts like one is still bad syntax.
        assert_eq!(refused(r#"{"features": {"nose": {"caricature": Nope}}}"#).0, 400);
    }

    #[test]
    fn shape_errors_are_422_invalid_field_at_the_member() {
        for (body, pointer) in [
            (r#"{"bsae": "average"}"#, "/bsae"),
            (r#"{"features": {"nose": {"measurments": {}}}}"#, "/features/nose/measurments"),
            (r#"{"features": {"nose": {"caricature": "x"}}}"#, "/features/nose/caricature"),
            (r#"{"output": {"texture": {"format": "gif"}}}"#, "/output/texture/format"),
            (r#"{"output": {"texture": {"format": "jpeg", "qualty": 3}}}"#, "/output/texture/qualty"),
            (r#"{"output": {"texture": {"quality": 3}}}"#, "/output/texture/format"),
            (r#"{"random": {"seed": 1.5}}"#, "/random/seed"),
            (r#"{"random": {}}"#, "/random/seed"),
            (r#"{"base": 1}"#, "/base"),
            (r#"{"base": null}"#, "/base"),
            (r#"{"random": {"seed": 1, "features": null}}"#, "/random/features"),
            (r#"{"features": {"nose": {"caricature": null}}}"#, "/features/nose/caricature"),
            (r#"{"random": null}"#, "/random"),
            ("null", ""),
            (
                r#"{"features": {"nose": {"measurements": {"nose_width": 1, "nose_width": 2}}}}"#,
                "/features/nose/measurements/nose_width",
            ),
            (r#"{"base": "S001", "base": "S002"}"#, "/base"),
            (r#"[]"#, ""),
            (r#"["S001"]"#, ""),
            (r#""average""#, ""),
            (r#"{"output": [1]}"#, "/output"),
            (r#"{"output": {"texture": ["png"]}}"#, "/output/texture"),
            (r#"{"features": {"nose": []}}"#, "/features/nose"),
            (r#"{"random": [5]}"#, "/random"),
        ] {
            assert_eq!(refused(body), (422, "invalid-field".into(), Some(pointer.into())), "{body}");
        }
        assert_eq!(
            refused(r#"{"output": {"level": 300}}"#),
            (422, "out-of-range".into(), Some("/output/level".into()))
        );
        assert_eq!(refused(r#"{"output": {"level": -1}}"#), (422, "out-of-range".into(), Some("/output/level".into())));
    }

    #[test]
    fn transfer_errors_point_into_the_list() {
        let p = parse::<TransferRequest>(br#"{"features": [{"feature": "nose", "from": {}, "mode": 3}]}"#).unwrap_err();
        assert_eq!((p.status.as_u16(), p.pointer.as_deref()), (422, Some("/features/0/mode")));
        let p =
            parse::<TransferRequest>(br#"{"features": [{"feature": "nose", "from": {}}, {"fro": 1}]}"#).unwrap_err();
        assert_eq!(p.pointer.as_deref(), Some("/features/1/fro"));
        let p = parse::<TransferRequest>(b"{}").unwrap_err();
        assert_eq!((p.kind, p.pointer.as_deref()), ("invalid-field", Some("/features")));
        let p = parse::<TransferRequest>(br#"{"features": [{"feature": "nose", "from": ["S001"]}]}"#).unwrap_err();
        assert_eq!(p.pointer.as_deref(), Some("/features/0/from"));
        let r =
            parse::<TransferRequest>(br#"{"features": [{"feature": "nose", "from": {"example": "S001"}}]}"#).unwrap();
        assert_eq!(r.features[0].from.example.as_deref(), Some("S001"));
        let canonical = r.canonical();
        assert_eq!(canonical["transfer"]["features"][0]["mode"], "measurements");
        assert_eq!(canonical["transfer"]["output"]["level"], 2);
    }

    #[test]
    fn content_types() {
        let mut h = HeaderMap::new();
        assert_eq!(check_content_type(&h).unwrap_err().status, StatusCode::UNSUPPORTED_MEDIA_TYPE);
        for ok in [
            "application/json",
            "Application/JSON",
            "application/json; charset=utf-8",
            "application/json;charset=\"UTF-8\"",
        ] {
            h.insert(CONTENT_TYPE, HeaderValue::from_static(ok));
            assert!(check_content_type(&h).is_ok(), "{ok}");
        }
        for bad in
            ["text/plain", "application/jsonx", "application/x-www-form-urlencoded", "application/json; charset=latin1"]
        {
            h.insert(CONTENT_TYPE, HeaderValue::from_static(bad));
            assert_eq!(check_content_type(&h).unwrap_err().status, StatusCode::UNSUPPORTED_MEDIA_TYPE, "{bad}");
        }
        // Two, in either order, even if one is right.
        for (first, second) in [("application/json", "text/plain"), ("text/plain", "application/json")] {
            let mut h = HeaderMap::new();
            h.append(CONTENT_TYPE, HeaderValue::from_static(first));
            h.append(CONTENT_TYPE, HeaderValue::from_static(second));
            let p = check_content_type(&h).unwrap_err();
            assert!(p.detail.contains("more than one"), "{}", p.detail);
        }
    }

    fn refused_detail(body: &str) -> (&'static str, String, String) {
        let p = synth(body).expect_err(body);
        (p.kind, p.pointer.unwrap_or_default(), p.detail)
    }

    #[test]
    fn serde_messages_are_put_in_api_words() {
        for (msg, pointer, want) in [
            (
                r#"invalid type: string "x", expected f64"#,
                "/features/nose/caricature",
                r#"invalid type: string "x", expected a number"#,
            ),
            (
                r#"invalid type: string "x", expected u8"#,
                "/output/level",
                r#"invalid type: string "x", expected an integer: 0, 1 or 2"#,
            ),
            (
                r#"invalid type: string "x", expected u8"#,
                "/output/texture/quality",
                r#"invalid type: string "x", expected an integer from 1 to 100"#,
            ),
            (
                r#"invalid type: string "x", expected u64"#,
                "/random/seed",
                r#"invalid type: string "x", expected an integer from 0 to 18446744073709551615"#,
            ),
            (
                r#"invalid type: string "x", expected u64"#,
                "/elsewhere",
                r#"invalid type: string "x", expected a non-negative integer"#,
            ),
            (
                "invalid type: integer `42`, expected struct SynthesizeRequest",
                "",
                "invalid type: integer `42`, expected an object",
            ),
            (
                "invalid type: integer `5`, expected struct variant TextureOutput::Jpeg",
                "/output/texture",
                "invalid type: integer `5`, expected an object",
            ),
            (
                r#"invalid type: string "png", expected internally tagged enum TextureOutput"#,
                "/output/texture",
                r#"invalid type: string "png", expected an object with a `format` of "png" or "jpeg""#,
            ),
            (
                "invalid type: integer `5`, expected variant identifier",
                "/output/texture/format",
                r#"invalid type: integer `5`, expected "png" or "jpeg""#,
            ),
            ("invalid type: map, expected a sequence", "/random/features", "invalid type: object, expected an array"),
            ("invalid type: sequence, expected a map", "/features", "invalid type: array, expected an object"),
            (
                "invalid type: floating point `1.5`, expected u64",
                "/random/seed",
                "invalid type: number `1.5`, expected an integer from 0 to 18446744073709551615",
            ),
            // A string that holds serde's own words is left alone.
            (
                r#"invalid type: string "a, expected f64", expected a string"#,
                "/base",
                r#"invalid type: string "a, expected f64", expected a string"#,
            ),
            (
                "invalid length 0, expected struct RandomRequest with 2 elements",
                "/random",
                "invalid type: array, expected an object",
            ),
            ("missing field `format`", "/output/texture/format", "missing field `format`"),
        ] {
            let (out_of_range, detail) = api_detail(msg, pointer, None);
            assert_eq!(detail, want, "{msg}");
            assert!(!out_of_range, "{msg}");
            for rust in ["f64", "u8", "u64", "struct", "enum", "sequence", "map", "floating point"] {
                assert!(!detail.contains(rust) || msg.contains("a, expected f64"), "{detail}");
            }
        }
    }

    #[test]
    fn integers_beyond_their_type_are_out_of_range_with_the_accepted_values() {
        for (msg, pointer, want) in [
            ("invalid value: integer `-1`, expected u8", "/output/level", "the mesh level must be 0, 1 or 2, got -1"),
            ("invalid value: integer `300`, expected u8", "/output/level", "the mesh level must be 0, 1 or 2, got 300"),
            (
                "invalid type: floating point `1e+20`, expected u8",
                "/output/level",
                "the mesh level must be 0, 1 or 2, got 1e20",
            ),
            (
                "invalid value: integer `300`, expected u8",
                "/output/texture/quality",
                "the JPEG quality must be 1–100, got 300",
            ),
            (
                "invalid type: floating point `1.8446744073709552e+19`, expected u64",
                "/source/random/seed",
                "the seed must be an integer from 0 to 18446744073709551615, got 1.84467e19 as read (numbers are \
                 read as doubles: a seed near 2^64 written with a fraction or an exponent, 18446744073709551615.0, \
                 is rounded to 2^64 and must be written as digits only; 18446744073709551616 and above are out of \
                 range)",
            ),
            (
                "invalid value: integer `-1`, expected u64",
                "/random/seed",
                "the seed must be an integer from 0 to 18446744073709551615, got -1",
            ),
            ("invalid value: integer `256`, expected u8", "/x", "the value must be an integer from 0 to 255, got 256"),
        ] {
            assert_eq!(api_detail(msg, pointer, None), (true, want.to_string()), "{msg}");
        }
        // An integral float within the type is a float where an integer belongs.
        assert!(!api_detail("invalid type: floating point `2.0`, expected u8", "/output/level", None).0);
    }

    #[test]
    fn the_review_cases_read_in_api_words_at_the_right_member() {
        for (body, kind, pointer, want) in [
            (
                r#"{"features": {"nose": {"caricature": "x"}}}"#,
                "invalid-field",
                "/features/nose/caricature",
                r#"invalid type: string "x", expected a number"#,
            ),
            ("42", "invalid-field", "", "invalid type: integer `42`, expected an object"),
            (
                r#"{"output": {"texture": "png"}}"#,
                "invalid-field",
                "/output/texture",
                r#"invalid type: string "png", expected an object with a `format` of "png" or "jpeg""#,
            ),
            (
                r#"{"output": {"texture": {"format": "png", "quality": 50}}}"#,
                "invalid-field",
                "/output/texture/quality",
                "a png texture takes no members besides `format` (`quality` applies to jpeg)",
            ),
            (
                r#"{"output": {"level": -1}}"#,
                "out-of-range",
                "/output/level",
                "the mesh level must be 0, 1 or 2, got -1",
            ),
            (
                r#"{"output": {"level": 99999999999999999999}}"#,
                "out-of-range",
                "/output/level",
                "the mesh level must be 0, 1 or 2, got 1e20",
            ),
            (
                r#"{"random": {"seed": 18446744073709551616}}"#,
                "out-of-range",
                "/random/seed",
                "the seed must be an integer from 0 to 18446744073709551615, got 1.84467e19 as read (numbers are \
                 read as doubles: a seed near 2^64 written with a fraction or an exponent, 18446744073709551615.0, \
                 is rounded to 2^64 and must be written as digits only; 18446744073709551616 and above are out of \
                 range)",
            ),
            (
                r#"{"output": {"texture": {"format": "jpeg", "quality": 50.5}}}"#,
                "invalid-field",
                "/output/texture/quality",
                "invalid type: number `50.5`, expected an integer from 1 to 100",
            ),
            (
                r#"{"output": {"texture": {"quality": "jpeg", "format": "jpeg"}}}"#,
                "invalid-field",
                "/output/texture/quality",
                r#"invalid type: string "jpeg", expected an integer from 1 to 100"#,
            ),
            (
                r#"{"output": {"texture": {"format": "jpeg", "quality": {}}}}"#,
                "invalid-field",
                "/output/texture/quality",
                "invalid type: object, expected an integer from 1 to 100",
            ),
            (
                r#"{"output": {"texture": {"format": "jpeg", "quality": 300}}}"#,
                "out-of-range",
                "/output/texture/quality",
                "the JPEG quality must be 1–100, got 300",
            ),
            // Two members hold the value the message names: the known one is at fault.
            (
                r#"{"output": {"texture": {"format": "jpeg", "quality": "x", "y": "x"}}}"#,
                "invalid-field",
                "/output/texture/quality",
                r#"invalid type: string "x", expected an integer from 1 to 100"#,
            ),
            // Only the texture's members are looked for below the path serde reports.
            (
                r#"{"features": {"nose": {"caricature": {"a": {}}}}}"#,
                "invalid-field",
                "/features/nose/caricature",
                "invalid type: object, expected a number",
            ),
        ] {
            assert_eq!(refused_detail(body), (kind, pointer.to_string(), want.to_string()), "{body}");
        }
        let p = parse::<TransferRequest>(br#"{"features": [{"feature": "nose", "from": {}, "mode": 3}]}"#).unwrap_err();
        assert_eq!(p.detail, r#"invalid type: integer `3`, expected "measurements" or "exact""#);
    }

    #[test]
    fn an_array_for_an_object_is_pointed_at_not_one_of_its_elements() {
        for (body, pointer) in [
            (r#"{"output": [1, 2, 3]}"#, "/output"),
            (r#"{"output": [0, {"format": 7}]}"#, "/output"),
            (r#"{"features": {"nose": [1]}}"#, "/features/nose"),
            (r#"{"features": {"nose": {"measurements": [{"nose_width": "x"}]}}}"#, "/features/nose/measurements"),
            (r#"[{"features": 1}]"#, ""),
        ] {
            assert_eq!(
                refused_detail(body),
                ("invalid-field", pointer.to_string(), ARRAY_FOR_OBJECT.to_string()),
                "{body}"
            );
        }
        // A texture object given as an array, and a feature that happens to be called
        // `features` (unknown, but its array is still not the API's).
        for (body, pointer) in [
            (r#"{"output": {"texture": ["jpeg", "x"]}}"#, "/output/texture"),
            (r#"{"features": {"features": [1]}}"#, "/features/features"),
        ] {
            assert_eq!(refused_detail(body).1, pointer, "{body}");
            assert_eq!(refused_detail(body).2, ARRAY_FOR_OBJECT, "{body}");
        }
        // The API's own arrays keep pointing at the element at fault.
        assert_eq!(refused_detail(r#"{"random": {"features": [1]}}"#).1, "/random/features/0");
        let p = parse::<TransferRequest>(br#"{"features": [{"feature": 5, "from": {}}]}"#).unwrap_err();
        assert_eq!(p.pointer.as_deref(), Some("/features/0/feature"));
        let p = parse::<TransferRequest>(br#"{"source": {"random": {"seed": 1, "features": [2]}}, "features": []}"#)
            .unwrap_err();
        assert_eq!(p.pointer.as_deref(), Some("/source/random/features/0"));
    }

    #[test]
    fn offsets_count_lines_and_bytes() {
        let text = b"ab\ncd\nef";
        assert_eq!(offset_of(text, 1, 2), 1);
        assert_eq!(offset_of(text, 3, 1), 6);
        assert_eq!(offset_of(text, 9, 9), text.len());
    }
}
