//! API keys and tenants, without I/O: the key format, the server secret, roles, and what a
//! role may do.
//!
//! A key is `bopah_<id>_<secret>`: `id` is 16 hex digits that name the key's row, and `secret`
//! 64 hex digits (256 random bits). Only `HMAC-SHA256(server secret, secret)` is stored. Why an
//! HMAC and not a slow password hash: the secret is random, not chosen by a person, so there
//! is nothing to guess that a slow hash would slow down, and a slow hash would cost tens of
//! milliseconds on every request; the HMAC costs a microsecond, and a copy of the database
//! without the server's secret (`DATA_DIR/auth.secret`, mode 0600) cannot check a key offline.

use hmac::{Hmac, Mac};
use rand::RngCore;
use sha2::Sha256;

use crate::store::files::hex;

/// The tenant of everything made with `--auth none`, and of rows from before tenants.
pub const DEFAULT_TENANT: &str = "default";
/// What every key starts with.
pub const KEY_PREFIX: &str = "bopah_";
/// Bytes of the server secret.
pub const SECRET_BYTES: usize = 32;

pub use crate::vocabulary::Role;

/// Who is calling: the tenant whose resources the request sees, and the role it has there.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    pub tenant: String,
    pub role: Role,
    /// The key's id (`None` under `--auth none`).
    pub key_id: Option<String>,
}

impl Caller {
    /// Everything, as the one tenant of `--auth none`.
    pub fn unauthenticated_admin() -> Caller {
        Caller {
            tenant: DEFAULT_TENANT.into(),
            role: Role::Admin,
            key_id: None,
        }
    }

    pub fn may(&self, needed: Role) -> bool {
        self.role >= needed
    }
}

/// A tenant name: 1 to 63 of `[a-z0-9_-]`, starting with a letter or digit.
pub fn check_tenant_name(name: &str) -> Result<(), String> {
    let ok = !name.is_empty()
        && name.len() <= 63
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-')
        && name.as_bytes()[0].is_ascii_alphanumeric();
    if ok {
        Ok(())
    } else {
        Err(format!(
            "tenant name {name:?} must be 1 to 63 of a-z, 0-9, '_' and '-', starting with a letter or digit"
        ))
    }
}

/// A new key: its id, the whole key to hand out once, and the secret part.
#[derive(Debug, Clone)]
pub struct NewKey {
    pub id: String,
    pub key: String,
    secret: String,
}

impl NewKey {
    pub fn generate() -> NewKey {
        let mut id = [0u8; 8];
        let mut secret = [0u8; 32];
        rand::rngs::OsRng.fill_bytes(&mut id);
        rand::rngs::OsRng.fill_bytes(&mut secret);
        let (id, secret) = (hex(&id), hex(&secret));
        NewKey {
            key: format!("{KEY_PREFIX}{id}_{secret}"),
            id,
            secret,
        }
    }

    /// The HMAC to store.
    pub fn secret_hmac(&self, server_secret: &[u8]) -> String {
        hex(&mac(server_secret, &self.secret).finalize().into_bytes())
    }
}

/// A presented key split into `(id, secret)`, or why it is not one.
pub fn parse_key(key: &str) -> Result<(&str, &str), &'static str> {
    let rest = key.strip_prefix(KEY_PREFIX).ok_or("an API key starts with bopah_")?;
    let (id, secret) = rest.split_once('_').ok_or("an API key is bopah_<id>_<secret>")?;
    let hex_of =
        |s: &str, n: usize| s.len() == n && s.bytes().all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase());
    if !hex_of(id, 16) || !hex_of(secret, 64) {
        return Err("an API key is bopah_<16 hex digits>_<64 hex digits>");
    }
    Ok((id, secret))
}

/// Whether `secret` is the one whose HMAC is `stored_hmac` (hex), in constant time.
pub fn secret_matches(server_secret: &[u8], secret: &str, stored_hmac: &str) -> bool {
    match unhex(stored_hmac) {
        Some(expected) => mac(server_secret, secret).verify_slice(&expected).is_ok(),
        None => false,
    }
}

fn mac(server_secret: &[u8], secret: &str) -> Hmac<Sha256> {
    let mut m = <Hmac<Sha256> as Mac>::new_from_slice(server_secret).expect("HMAC takes a key of any length");
    m.update(secret.as_bytes());
    m
}

/// A fresh server secret.
pub fn generate_server_secret() -> [u8; SECRET_BYTES] {
    let mut s = [0u8; SECRET_BYTES];
    rand::rngs::OsRng.fill_bytes(&mut s);
    s
}

pub fn unhex(s: &str) -> Option<Vec<u8>> {
    if !s.len().is_multiple_of(2) {
        return None;
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(s.get(i..i + 2)?, 16).ok())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_generated_key_parses_and_matches_only_its_own_hmac_under_its_own_server_secret() {
        let (server, other_server) = (generate_server_secret(), generate_server_secret());
        let key = NewKey::generate();
        let stored = key.secret_hmac(&server);
        let (id, secret) = parse_key(&key.key).unwrap();
        assert_eq!(id, key.id);
        assert!(secret_matches(&server, secret, &stored));
        assert!(
            !secret_matches(&other_server, secret, &stored),
            "another server's secret"
        );
        let other = NewKey::generate();
        let (_, other_secret) = parse_key(&other.key).unwrap();
        assert!(!secret_matches(&server, other_secret, &stored), "another key's secret");
        assert!(!secret_matches(&server, secret, "zz"), "a damaged stored hmac");
        // The HMAC is RFC 2104's: against an independent computation from sha2 alone.
        use sha2::Digest;
        let mut k = [0u8; 64];
        k[..server.len()].copy_from_slice(&server);
        let pad = |b: u8| k.iter().map(|x| x ^ b).collect::<Vec<u8>>();
        let inner = Sha256::new()
            .chain_update(pad(0x36))
            .chain_update(secret.as_bytes())
            .finalize();
        let outer = Sha256::new().chain_update(pad(0x5c)).chain_update(inner).finalize();
        assert_eq!(stored, hex(&outer));
    }

    #[test]
    fn malformed_keys_and_tenant_names_are_refused() {
        let good = NewKey::generate().key;
        assert!(parse_key(&good).is_ok());
        for bad in [
            "",
            "bopah_",
            &good[1..],
            &good[..good.len() - 1],
            &good.to_uppercase(),
            &good.replacen('_', "-", 2),
            &format!("{good}0"),
        ] {
            assert!(parse_key(bad).is_err(), "{bad:?}");
        }
        for ok in ["default", "acme", "team-7", "a_b", "0"] {
            assert!(check_tenant_name(ok).is_ok(), "{ok}");
        }
        for bad in ["", "Acme", "-x", "a b", "é", &"a".repeat(64)] {
            assert!(check_tenant_name(bad).is_err(), "{bad:?}");
        }
        let caller = |role| Caller {
            tenant: "t".into(),
            role,
            key_id: None,
        };
        assert!(caller(Role::Admin).may(Role::Member) && caller(Role::Member).may(Role::Reader));
        assert!(!caller(Role::Reader).may(Role::Member) && !caller(Role::Member).may(Role::Admin));
    }
}
