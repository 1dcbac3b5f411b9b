//! Who may talk to the viewer: a random session token on every `/api/` call, and Host / Origin
//! checks on every request.
//!
//! - Host: its name must be `localhost` or an IP literal, and its port the one the server listens
//!   on. A DNS-rebinding page reaches the server under its own domain name, which is refused.
//! - Origin (sent by browsers on cross-origin requests and on same-origin POSTs): when present it
//!   must be `http://` + the request's own Host, so another site's page cannot call the API.
//! - Token: 128 random bits, hex, in the `x-cranio-token` header or the `token` query parameter
//!   (for links such as downloads), compared in constant time.

use anyhow::{Context, Result};
use axum::extract::{Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;

/// The header that carries the session token.
pub const TOKEN_HEADER: &str = "x-cranio-token";

/// The session token and the address the server listens on.
#[derive(Debug)]
pub struct Guard {
    token: String,
    address: SocketAddr,
}

impl Guard {
    /// A guard with a fresh random token for a server bound to `address`.
    ///
    /// # Errors
    /// If the operating system's random source fails.
    pub fn new(address: SocketAddr) -> Result<Self> {
        let mut bytes = [0u8; 16];
        getrandom::fill(&mut bytes).context("the operating system's random source")?;
        let token = bytes.iter().map(|b| format!("{b:02x}")).collect();
        Ok(Guard { token, address })
    }

    pub fn token(&self) -> &str {
        &self.token
    }

    /// `host:port` for the printed URL: the bound address, or 127.0.0.1 when bound to all
    /// addresses.
    pub fn authority(&self) -> String {
        let ip = match self.address.ip() {
            ip if ip.is_unspecified() => IpAddr::V4(std::net::Ipv4Addr::LOCALHOST),
            ip => ip,
        };
        SocketAddr::new(ip, self.address.port()).to_string()
    }

    /// Whether `host` (a Host header value) names this server: `localhost` or an IP literal,
    /// with this server's port.
    fn is_allowed_host(&self, host: &str) -> bool {
        let Some((name, port)) = host.rsplit_once(':') else {
            return false;
        };
        if port.parse::<u16>().ok() != Some(self.address.port()) {
            return false;
        }
        let name = name
            .strip_prefix('[')
            .and_then(|n| n.strip_suffix(']'))
            .unwrap_or(name);
        name.eq_ignore_ascii_case("localhost") || name.parse::<IpAddr>().is_ok()
    }

    /// Whether `candidate` equals the token (constant time in the candidate's content).
    fn is_token(&self, candidate: &str) -> bool {
        let (a, b) = (self.token.as_bytes(), candidate.as_bytes());
        a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
    }
}

/// A 4xx response whose body is the one-line `reason`.
pub fn reject(status: StatusCode, reason: impl Into<String>) -> Response {
    let mut line: String = reason.into();
    line.retain(|c| c != '\n' && c != '\r');
    line.push('\n');
    (
        status,
        [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
        line,
    )
        .into_response()
}

/// The token in the request's query string (`token=…`), if any.
fn query_token(query: &str) -> Option<&str> {
    query
        .split('&')
        .find_map(|pair| pair.strip_prefix("token="))
}

/// Middleware: refuses requests with a foreign Host or Origin (403), and `/api/` calls without
/// the token (401).
pub async fn check(State(guard): State<Arc<Guard>>, request: Request, next: Next) -> Response {
    let headers = request.headers();
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok());
    let Some(host) = host.filter(|h| guard.is_allowed_host(h)) else {
        return reject(
            StatusCode::FORBIDDEN,
            "the Host header does not name this server",
        );
    };
    if let Some(origin) = headers.get(header::ORIGIN) {
        let same = origin
            .to_str()
            .ok()
            .and_then(|o| o.strip_prefix("http://"))
            .is_some_and(|o| o.eq_ignore_ascii_case(host));
        if !same {
            return reject(StatusCode::FORBIDDEN, "cross-origin requests are refused");
        }
    }
    if request.uri().path().starts_with("/api/") {
        let token = headers
            .get(TOKEN_HEADER)
            .and_then(|t| t.to_str().ok())
            .or_else(|| request.uri().query().and_then(query_token));
        if !token.is_some_and(|t| guard.is_token(t)) {
            return reject(
                StatusCode::UNAUTHORIZED,
                "missing or wrong token (use the URL the server printed)",
            );
        }
    }
    next.run(request).await
}

#[cfg(test)]
mod tests {
    use super::*;

    fn guard() -> Guard {
        Guard::new("127.0.0.1:8137".parse().unwrap()).unwrap()
    }

    #[test]
    fn hosts_are_loopback_names_or_ip_literals_on_our_port() {
        let g = guard();
        for good in [
            "127.0.0.1:8137",
            "localhost:8137",
            "[::1]:8137",
            "10.0.0.2:8137",
        ] {
            assert!(g.is_allowed_host(good), "{good}");
        }
        for bad in [
            "evil.example:8137",
            "127.0.0.1:80",
            "127.0.0.1",
            "localhost.evil.example:8137",
            "",
        ] {
            assert!(!g.is_allowed_host(bad), "{bad}");
        }
    }

    #[test]
    fn tokens_are_random_and_compared_exactly() {
        let (a, b) = (guard(), guard());
        assert_eq!(a.token().len(), 32);
        assert_ne!(a.token(), b.token());
        assert!(a.is_token(a.token()));
        assert!(!a.is_token(b.token()));
        assert!(!a.is_token(&a.token()[..31]));
        assert_eq!(query_token("x=1&token=abc"), Some("abc"));
        assert_eq!(query_token("x=1"), None);
    }
}
