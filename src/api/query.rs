//! Typed query strings: a handler's query parameters parsed once into its type (unknown
//! parameters and repeated ones refused), and on failure a 400 naming the parameter, with the
//! code the type gives it (by default `invalid_query`). The reading of serde's errors is
//! [`super::body`]'s.

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use serde::de::DeserializeOwned;

use super::body::{locate, Failure};
use super::error::ApiError;
use crate::vocabulary::ErrorCode;

/// A query-string type.
pub trait QueryParameters: DeserializeOwned {
    fn code_of(_field: &str, _failure: &Failure) -> ErrorCode {
        ErrorCode::InvalidQuery
    }
}

/// The request's query string parsed into `T`.
#[derive(Debug)]
pub struct QueryParams<T>(pub T);

impl<T: QueryParameters> QueryParams<T> {
    pub fn parse(query: &str) -> Result<T, ApiError> {
        if let Ok(typed) = serde_urlencoded::from_str::<T>(query) {
            return Ok(typed);
        }
        let pairs = serde_urlencoded::Deserializer::new(form_urlencoded::parse(query.as_bytes()));
        let error = match serde_path_to_error::deserialize::<_, T>(pairs) {
            Ok(typed) => return Ok(typed),
            Err(e) => e,
        };
        let (field, failure, message) = locate(&error);
        let field = if field == "body" { "query".to_string() } else { field };
        Err(ApiError::BadParameter {
            code: T::code_of(&field, &failure),
            field,
            message: message.replace("unknown field", "unknown parameter"),
        })
    }
}

impl<S: Send + Sync, T: QueryParameters> FromRequestParts<S> for QueryParams<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, ApiError> {
        QueryParams::parse(parts.uri.query().unwrap_or("")).map(QueryParams)
    }
}

/// A page size: 1 to 1000.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(try_from = "u64")]
pub struct Limit(pub i64);

impl TryFrom<u64> for Limit {
    type Error = String;
    fn try_from(n: u64) -> Result<Limit, String> {
        if (1..=1000).contains(&n) {
            Ok(Limit(n as i64))
        } else {
            Err(format!("expected an integer in [1, 1000], got {n}"))
        }
    }
}

/// A page offset: 0 to 2^63 - 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(try_from = "u64")]
pub struct Offset(pub i64);

impl TryFrom<u64> for Offset {
    type Error = String;
    fn try_from(n: u64) -> Result<Offset, String> {
        i64::try_from(n)
            .map(Offset)
            .map_err(|_| format!("expected an integer in [0, 2^63 - 1], got {n}"))
    }
}

/// A page of a listing: `limit` 1 to 1000 (default 50) and `offset` (default 0).
#[derive(Debug, serde::Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct PageQuery {
    /// Page size, 1 to 1000 (default 50).
    #[param(value_type = Option<u64>, minimum = 1, maximum = 1000)]
    pub limit: Option<Limit>,
    /// Items to skip (default 0).
    #[param(value_type = Option<u64>)]
    pub offset: Option<Offset>,
}

impl QueryParameters for PageQuery {}

impl PageQuery {
    /// `(limit, offset)` with the defaults.
    pub fn resolve(&self) -> (i64, i64) {
        (self.limit.map_or(50, |l| l.0), self.offset.map_or(0, |o| o.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Page {
        limit: Option<Limit>,
        name: String,
    }

    impl QueryParameters for Page {}

    fn refusal(q: &str) -> (String, String) {
        match QueryParams::<Page>::parse(q).unwrap_err() {
            ApiError::BadParameter { field, message, code } => {
                assert_eq!(code, ErrorCode::InvalidQuery);
                (field, message)
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn each_refusal_names_its_parameter() {
        let page = QueryParams::<Page>::parse("name=a&limit=5").unwrap();
        assert_eq!((page.limit, page.name.as_str()), (Some(Limit(5)), "a"));
        assert_eq!(refusal("name=a&limit=0").0, "limit");
        assert_eq!(refusal("name=a&limit=x").0, "limit");
        assert_eq!(refusal("limit=3").0, "name");
        let (field, message) = refusal("name=a&colour=red");
        assert_eq!(field, "colour");
        assert!(message.contains("unknown parameter 'colour'"), "{message}");
        assert_eq!(
            refusal("name=a&name=b"),
            ("name".to_string(), "given more than once".to_string())
        );
    }
}
