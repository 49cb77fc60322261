//! The PostgreSQL server the tests may run against: `BOPAH_TEST_DATABASE_URL` names an admin
//! URL of a server (`scripts/postgres.sh start DIR` prints one; `.ci/run` sets it), and each
//! test gets a database of its own on it. Unset: the tests run on the embedded SQLite store.

use sqlx::{Connection, Executor};

/// The admin URL, if the tests are to run on PostgreSQL.
pub fn admin_url() -> Option<String> {
    std::env::var("BOPAH_TEST_DATABASE_URL").ok().filter(|u| !u.is_empty())
}

/// `url` with its database name replaced by `name` (`postgres://u@h/OLD?q` -> `.../name?q`).
pub fn with_database(url: &str, name: &str) -> String {
    let (base, query) = match url.split_once('?') {
        Some((b, q)) => (b, Some(q)),
        None => (url, None),
    };
    let scheme_end = base.find("://").map_or(0, |i| i + 3);
    let root = match base[scheme_end..].find('/') {
        Some(i) => &base[..scheme_end + i],
        None => base,
    };
    match query {
        Some(q) => format!("{root}/{name}?{q}"),
        None => format!("{root}/{name}"),
    }
}

/// A new, empty database on the test server; its URL. None without a test server.
pub async fn fresh_database() -> Option<String> {
    let admin = admin_url()?;
    let name = format!("bopah_test_{}", uuid::Uuid::new_v4().simple());
    let mut conn = sqlx::PgConnection::connect(&admin)
        .await
        .unwrap_or_else(|e| panic!("BOPAH_TEST_DATABASE_URL does not connect: {e}"));
    conn.execute(format!("CREATE DATABASE {name}").as_str())
        .await
        .expect("CREATE DATABASE");
    conn.close().await.ok();
    Some(with_database(&admin, &name))
}
