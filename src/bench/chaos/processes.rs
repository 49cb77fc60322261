//! The processes a crash campaign kills: on SQLite one `bopah serve` with its own workers; on
//! PostgreSQL one API server (`serve --workers 0`) and two `bopah worker` processes on one
//! database and payload directory. Each is the real binary (this executable), started again on
//! the same port and directory after it is killed.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

use crate::http_client::Client;

/// Lease of the campaign's workers: short, so a killed worker's jobs come back soon.
pub const LEASE_SECONDS: u64 = 3;

/// One process of the cluster.
pub struct Member {
    pub role: Role,
    child: Option<Child>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// `serve` (with workers on SQLite, without on PostgreSQL).
    Api,
    Worker,
}

/// The running cluster.
pub struct Cluster {
    binary: PathBuf,
    dir: PathBuf,
    database_url: Option<String>,
    port: u16,
    pub members: Vec<Member>,
    pub client: Client,
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

impl Cluster {
    /// Start the cluster on `dir` (and `database_url`, if PostgreSQL) and wait until it answers.
    pub async fn start(binary: &Path, dir: &Path, database_url: Option<String>) -> anyhow::Result<Cluster> {
        let port = free_port()?;
        let mut members = vec![Member {
            role: Role::Api,
            child: None,
        }];
        if database_url.is_some() {
            for _ in 0..2 {
                members.push(Member {
                    role: Role::Worker,
                    child: None,
                });
            }
        }
        let mut cluster = Cluster {
            binary: binary.to_path_buf(),
            dir: dir.to_path_buf(),
            database_url,
            port,
            members,
            client: Client::new(&format!("http://127.0.0.1:{port}")),
        };
        for i in 0..cluster.members.len() {
            cluster.spawn(i)?;
        }
        cluster.wait_healthy().await?;
        Ok(cluster)
    }

    fn spawn(&mut self, i: usize) -> anyhow::Result<()> {
        let mut command = Command::new(&self.binary);
        let listen = format!("127.0.0.1:{}", self.port);
        match (self.members[i].role, &self.database_url) {
            (Role::Api, None) => command.args(["serve", "--workers", "2", "--listen", &listen, "--data-dir"]),
            (Role::Api, Some(_)) => command.args(["serve", "--workers", "0", "--listen", &listen, "--payload-dir"]),
            (Role::Worker, _) => command.args(["worker", "--workers", "1", "--payload-dir"]),
        };
        command.arg(&self.dir);
        if let Some(url) = &self.database_url {
            command.args(["--database-url", url, "--lease-seconds", &LEASE_SECONDS.to_string()]);
        }
        let child = command
            .args(["--log", "error"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .with_context(|| format!("starting {}", self.binary.display()))?;
        self.members[i].child = Some(child);
        Ok(())
    }

    /// Until `/healthz` answers 200 (at most 30 s).
    pub async fn wait_healthy(&self) -> anyhow::Result<()> {
        let start = Instant::now();
        loop {
            let answered = tokio::time::timeout(Duration::from_secs(2), self.client.get("/healthz")).await;
            if matches!(answered, Ok(Ok(ref r)) if r.status == 200) {
                return Ok(());
            }
            if start.elapsed() > Duration::from_secs(30) {
                bail!("the API server did not answer within 30 s");
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// SIGKILL member `i` and start it again (the API on the same port).
    pub async fn kill_and_restart(&mut self, i: usize) -> anyhow::Result<()> {
        if let Some(mut child) = self.members[i].child.take() {
            child.kill()?;
            child.wait()?;
        }
        self.spawn(i)?;
        self.wait_healthy().await
    }

    /// Stop every member gracefully (SIGTERM), waiting for each.
    pub fn stop(&mut self) {
        for m in &mut self.members {
            if let Some(mut child) = m.child.take() {
                let _ = Command::new("kill").args(["-TERM", &child.id().to_string()]).status();
                let _ = child.wait();
            }
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        for m in &mut self.members {
            if let Some(mut child) = m.child.take() {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
    }
}
