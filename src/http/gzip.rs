//! The gzip content coding (RFC 9110 §8.4.1) for bodies the service holds ready: the web
//! page's files and `GET /v1/model`. Each is compressed once, when it is loaded; a
//! response picks the coded variant when the client takes it. The .glb files are not
//! coded: their bulk is the texture, already PNG or JPEG.

use std::io::Write;

use axum::http::header::ACCEPT_ENCODING;
use axum::http::HeaderMap;

/// The gzip variant of `body`, when it is worth sending: a body of at least 1 KiB that
/// shrinks by a tenth or more.
pub fn variant(body: &[u8]) -> Option<Vec<u8>> {
    if body.len() < 1024 {
        return None;
    }
    let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    encoder.write_all(body).ok()?;
    encoder.finish().ok().filter(|g| g.len() * 10 < body.len() * 9)
}

/// Whether the client takes gzip (RFC 9110 §12.5.3: `gzip` or `x-gzip`, else `*`, with a
/// q-value above 0).
pub fn accepted(headers: &HeaderMap) -> bool {
    let mut explicit = None;
    let mut any = None;
    for item in headers.get_all(ACCEPT_ENCODING).iter().filter_map(|v| v.to_str().ok()).flat_map(|v| v.split(',')) {
        let mut parts = item.split(';');
        let coding = parts.next().unwrap_or("").trim();
        let q = parts
            .filter_map(|p| p.trim().strip_prefix("q=").or_else(|| p.trim().strip_prefix("Q=")))
            .map(|q| q.trim().parse::<f32>().unwrap_or(0.0))
            .next()
            .unwrap_or(1.0);
        if coding.eq_ignore_ascii_case("gzip") || coding.eq_ignore_ascii_case("x-gzip") {
            explicit = Some(explicit.map_or(q, |e: f32| e.max(q)));
        } else if coding == "*" {
            any = Some(q);
        }
    }
    explicit.or(any).is_some_and(|q| q > 0.0)
}

#[cfg(test)]
mod tests {
    use std::io::Read;

    use axum::http::HeaderValue;

    use super::*;

    #[test]
    fn accept_encoding_is_read_with_its_q_values() {
        let h = |v: &str| {
            let mut m = HeaderMap::new();
            m.insert(ACCEPT_ENCODING, HeaderValue::from_str(v).unwrap());
            accepted(&m)
        };
        assert!(!accepted(&HeaderMap::new()));
        assert!(h("gzip") && h("GZip;q=0.5") && h("deflate, x-gzip") && h("*") && h("br;q=1, gzip;q=0.001"));
        assert!(!h("br") && !h("gzip;q=0") && !h("gzip;q=0, *") && !h("identity") && !h("*;q=0"));
        assert!(h("br, *;q=0.1"));
    }

    #[test]
    fn only_bodies_that_shrink_get_a_variant() {
        let text = "the quick brown fox jumps over the lazy dog. ".repeat(100);
        let coded = variant(text.as_bytes()).expect("repetitive text compresses");
        let mut back = String::new();
        flate2::read::GzDecoder::new(coded.as_slice()).read_to_string(&mut back).unwrap();
        assert_eq!(back, text);
        assert_eq!(variant(&text.as_bytes()[..1000]), None, "under 1 KiB");
        // Bytes that do not repeat (a xorshift stream) do not shrink.
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let noise: Vec<u8> = (0..4096)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x as u8
            })
            .collect();
        assert_eq!(variant(&noise), None);
    }
}
