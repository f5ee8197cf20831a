//! Request extractors with the API's error mapping, all as problem+json:
//!
//! * [`ApiJson`]: malformed JSON is a 400, a well-formed body with a wrong field (type,
//!   unknown field, unknown variant, missing field) is a 422 naming the field path, a body
//!   over the limit is a 413, anything but `application/json` is a 415.
//! * [`ApiQuery`]: a query string that does not fit (unknown parameter, wrong type, a value
//!   outside an enum) is a 422 naming the parameter.

use axum::body::Bytes;
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::header::CONTENT_TYPE;
use axum::http::request::Parts;
use serde::de::DeserializeOwned;

use super::error::ApiError;

#[derive(Debug)]
pub struct ApiJson<T>(pub T);

#[derive(Debug)]
pub struct ApiQuery<T>(pub T);

/// Field path of a serde error. The path of an unknown field already ends with the key;
/// a missing field's path is its parent, so the key is appended; a field given twice (a
/// repeated query parameter, a JSON key twice) is named whichever its path holds.
fn field_path(path: &str, msg: &str) -> String {
    let base = if path == "." { "" } else { path };
    let key = |prefix: &str| msg.strip_prefix(prefix).and_then(|r| r.split_once('`')).map(|(k, _)| k);
    let (missing, unknown) = (key("missing field `"), key("unknown field `"));
    if let Some(k) = key("duplicate field `") {
        return match base {
            "" => k.to_string(),
            b if b == k || b.ends_with(&format!(".{k}")) => b.to_string(),
            b => format!("{b}.{k}"),
        };
    }
    match (missing, unknown) {
        (Some(k), _) if base.is_empty() => k.to_string(),
        (Some(k), _) => format!("{base}.{k}"),
        (None, Some(k)) if base.is_empty() => k.to_string(),
        _ if base.is_empty() => "body".to_string(),
        _ => base.to_string(),
    }
}

/// Parses JSON bytes into `T` with the API's error mapping.
pub fn parse<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    let de = &mut serde_json::Deserializer::from_slice(bytes);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let msg = inner.to_string();
        match inner.classify() {
            serde_json::error::Category::Data => {
                let msg = msg.split(" at line ").next().unwrap_or(&msg).to_string();
                ApiError::invalid(field_path(&path, &msg), msg)
            }
            _ => ApiError::BadRequest(format!("malformed JSON: {msg}")),
        }
    })
}

/// Parses a query string into `T`: any mismatch is a 422 naming the parameter.
pub fn parse_query<T: DeserializeOwned>(query: &str) -> Result<T, ApiError> {
    let de = serde_urlencoded::Deserializer::new(form_urlencoded::parse(query.as_bytes()));
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let msg = e.into_inner().to_string();
        let field = field_path(&path, &msg);
        let field = if field == "body" { "query".to_string() } else { field };
        ApiError::invalid(field, format!("{msg} (see the OpenAPI document for this route's parameters)"))
    })
}

impl<S, T> FromRequestParts<S> for ApiQuery<T>
where
    S: Send + Sync,
    T: DeserializeOwned,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        Ok(Self(parse_query(parts.uri.query().unwrap_or(""))?))
    }
}

impl<S, T> FromRequest<S> for ApiJson<T>
where
    S: Send + Sync,
    T: DeserializeOwned,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let ct = req.headers().get(CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("");
        if !ct.split(';').next().unwrap_or("").trim().eq_ignore_ascii_case("application/json") {
            return Err(ApiError::Unsupported("the body must be JSON (Content-Type: application/json)".into()));
        }
        let bytes = Bytes::from_request(req, state).await.map_err(|e| {
            if e.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::PayloadTooLarge("the request body is larger than the gateway accepts".into())
            } else {
                ApiError::BadRequest(format!("cannot read the body: {e}"))
            }
        })?;
        // Every body of the API is an object: serde would also read a struct from an array
        // of its fields in order (`[null, null]`), which no client means.
        if bytes.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'[') {
            return Err(ApiError::invalid("body", "must be a JSON object, got an array"));
        }
        Ok(Self(parse(&bytes)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dto::ExperimentRequest;
    use crate::http::analysis::ModelQuery;

    #[test]
    fn errors_name_the_field() {
        let e = parse::<ExperimentRequest>(br#"{"rig":"sim","gains":{"alpha":"x"}}"#).unwrap_err();
        assert!(matches!(&e, ApiError::Invalid { field, .. } if field == "gains.alpha"), "{e:?}");
        let e = parse::<ExperimentRequest>(br#"{"rig":"sim","gains":{"alhpa":0.1}}"#).unwrap_err();
        assert!(matches!(&e, ApiError::Invalid { field, .. } if field == "gains.alhpa"), "{e:?}");
        let e = parse::<ExperimentRequest>(br#"{"controller":"irc"}"#).unwrap_err();
        assert!(matches!(&e, ApiError::Invalid { field, .. } if field == "rig"), "{e:?}");
        let e = parse::<ExperimentRequest>(br#"{"rig":"sim","controller":"lqr"}"#).unwrap_err();
        assert!(matches!(&e, ApiError::Invalid { field, .. } if field == "controller"), "{e:?}");
        let e = parse::<ExperimentRequest>(br#"{"rig":"sim","#).unwrap_err();
        assert!(matches!(e, ApiError::BadRequest(_)));
        let e = parse_query::<ModelQuery>("plant=table2").unwrap_err();
        assert!(matches!(&e, ApiError::Invalid { field, .. } if field == "plant"), "{e:?}");
        let e = parse_query::<ModelQuery>("payload_kg=abc").unwrap_err();
        assert!(matches!(&e, ApiError::Invalid { field, .. } if field == "payload_kg"), "{e:?}");
        let e = parse_query::<ModelQuery>("colour=red").unwrap_err();
        assert!(matches!(&e, ApiError::Invalid { field, .. } if field == "colour"), "{e:?}");
        assert!(parse_query::<ModelQuery>("plant=eq24&payload_kg=0.3").is_ok());
        // A parameter or key given twice is named, not "query" or "body".
        let e = parse_query::<ModelQuery>("plant=eq24&plant=table1").unwrap_err();
        assert!(matches!(&e, ApiError::Invalid { field, .. } if field == "plant"), "{e:?}");
        let e = parse::<ExperimentRequest>(br#"{"rig":"sim","rig":"sim"}"#).unwrap_err();
        assert!(matches!(&e, ApiError::Invalid { field, .. } if field == "rig"), "{e:?}");
        let e = parse::<ExperimentRequest>(br#"{"rig":"sim","gains":{"alpha":0.1,"alpha":0.2}}"#).unwrap_err();
        assert!(matches!(&e, ApiError::Invalid { field, .. } if field == "gains.alpha"), "{e:?}");
    }
}
