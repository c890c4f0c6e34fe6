//! The configuration of a cell (configs/local.toml): one file every service of the cell reads,
//! each taking its own table.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CellConfig {
    /// Name of the cell; processes of different cells never see each other.
    pub cell: String,
    /// "iceoryx2": shared memory, one host. "zenoh": TCP through the cell's router, one host
    /// or many (`[zenoh]` says where the router is).
    pub transport: TransportKind,
    /// Checkpoint the scorers load; empty picks the shipped default model.
    pub model: PathBuf,
    /// Scorer processes `grasp up` starts.
    pub scorers: usize,
    pub supervisor: SupervisorConfig,
    pub orchestrator: OrchestratorConfig,
    pub scorer: ScorerConfig,
    pub zenoh: ZenohConfig,
    pub metrics: MetricsConfig,
}

/// Prometheus metrics of the cell, served by its swarm-orchestrator (the head).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MetricsConfig {
    /// Where `GET /metrics` is served, e.g. "127.0.0.1:9464"; empty: not served.
    pub listen: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TransportKind {
    Iceoryx2,
    Zenoh,
}

/// Where a zenoh cell's members meet: one router (run by the head host's launcher) that every
/// member connects to as a client. One address to open in a firewall, one place for access
/// control, and members never need each other's addresses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohConfig {
    /// Endpoints the router listens on, e.g. "tcp/0.0.0.0:7447" on a head host.
    pub listen: Vec<String>,
    /// Endpoints members connect to: the router as the other hosts see it.
    pub connect: Vec<String>,
    /// How long a member keeps trying to reach the router when it starts, ms.
    pub connect_timeout_ms: u64,
    /// A member silent this long (a host cut off) is dropped from the cell, ms; zenoh sends
    /// keep-alives four times per lease.
    pub lease_ms: u64,
    /// This member's user name for the router's user/password check; empty: no credentials.
    pub user: String,
    /// File holding `user`'s password (one line), so that no password sits in a config or on
    /// a command line. Relative paths are relative to the config file.
    pub password_file: PathBuf,
    /// On the head: `user:password` lines of everyone who may connect. Set, the router turns
    /// away peers without valid credentials, and only `members` may publish, subscribe to or
    /// announce anything of this cell (zenoh access control, default deny).
    pub users_file: PathBuf,
    /// Users that are members of the cell (default: `user`).
    pub members: Vec<String>,
    /// TLS (endpoints `tls/host:port`): the CA that signed the router's certificate (and, with
    /// `tls_mtls`, the members'). Relative paths are relative to the config file.
    pub tls_ca_file: PathBuf,
    /// This host's certificate and key: the router's, or a member's for mTLS.
    pub tls_cert_file: PathBuf,
    pub tls_key_file: PathBuf,
    /// Mutual TLS: the router admits only members with a certificate the CA signed.
    pub tls_mtls: bool,
    /// Direct links between members. Empty (the default): every message goes through the
    /// router. Endpoints such as "tcp/127.0.0.1:0": members are zenoh peers that also listen
    /// there and connect to each other as the router tells them about one another, so a frame
    /// crosses one link instead of two. Not with `users_file` or TLS: direct links would
    /// bypass the router's checks.
    pub peer_listen: Vec<String>,
    /// Small messages a service sends in one go (a scorer's answers to a merged pass, the
    /// orchestrator's batches of one loop) travel as one zenoh put ((`grasp_wire::bundle`)): fewer
    /// sends and wake-ups per image: 1.07-1.08x over TCP, 1.00-1.03x with shared memory on one
    /// host (BENCHMARKS.md, "zenoh on one host").
    pub coalesce: bool,
    /// zenoh shared memory between processes that share /dev/shm (one host): large messages
    /// (3 KB and more) travel as references instead of bytes; across hosts zenoh falls back to
    /// the network.
    pub shared_memory: bool,
}

impl Default for ZenohConfig {
    fn default() -> Self {
        ZenohConfig {
            listen: vec!["tcp/127.0.0.1:7447".into()],
            connect: vec!["tcp/127.0.0.1:7447".into()],
            connect_timeout_ms: 10_000,
            lease_ms: 10_000,
            user: String::new(),
            password_file: PathBuf::new(),
            users_file: PathBuf::new(),
            members: Vec::new(),
            tls_ca_file: PathBuf::new(),
            tls_cert_file: PathBuf::new(),
            tls_key_file: PathBuf::new(),
            tls_mtls: false,
            peer_listen: Vec::new(),
            coalesce: true,
            shared_memory: true,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RestartPolicy {
    /// A scorer that dies is restarted, and so is the swarm-orchestrator (which resumes the
    /// job it was running); camera-ingest or preprocess dying stops the cell.
    Scorers,
    /// Any process dying stops the cell.
    Never,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisorConfig {
    pub restart: RestartPolicy,
    /// Restarts allowed over the cell's life before it stops.
    pub max_restarts: usize,
    /// How long children get to exit after SIGTERM before SIGKILL, ms.
    pub stop_timeout_ms: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OrchestratorConfig {
    /// Swarms (frames) searched at once; 0 picks 16 per live scorer plus 8, at most
    /// `[scorer] cache_frames`.
    pub frames_in_flight: usize,
    /// Candidate rows per Parquet row group (each group is flushed to disk when full).
    pub candidate_row_group: usize,
    /// Result rows per row group.
    pub result_row_group: usize,
    /// Finished frames reach disk (as Parquet parts, fsynced) at most this long after they
    /// finish, ms: what a crash can cost beyond the frames in flight.
    pub flush_ms: u64,
    /// A batch unanswered this long (ms) is sent to another scorer (a hung scorer).
    pub batch_timeout_ms: u64,
    /// When a run's Parquet writes fail (a full disk, an I/O error), it takes no new frames and
    /// retries them with back-off for this long, ms, losing nothing if the disk recovers in
    /// time; then the run ends with the error, and `grasp run --resume` finishes it.
    pub store_retry_ms: u64,
    /// Sleep when idle, us: starts at `idle_sleep_us` and doubles up to `idle_sleep_max_us`
    /// (the loop spins briefly after work before it sleeps).
    pub idle_sleep_us: u64,
    pub idle_sleep_max_us: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScorerConfig {
    /// Cores per scorer; 0 divides the cores among the scorers. A CPU scorer with more than
    /// one runs a worker per core, each with its own network copy and one torch thread.
    pub threads: usize,
    /// Batches (of any frames) merged into one forward pass at most.
    pub max_merged_batches: usize,
    /// Frames cached at most (least recently used are dropped; the orchestrator resends them).
    pub cache_frames: usize,
    pub idle_sleep_us: u64,
    pub idle_sleep_max_us: u64,
    /// Inference precision: "auto" (bf16 where the CPU has bf16 units, else f32), "f32" or
    /// "bf16". `grasp run` and `grasp eval` resolve "auto" the same way on the same host.
    pub precision: String,
}

impl Default for CellConfig {
    fn default() -> Self {
        CellConfig {
            cell: "local".into(),
            transport: TransportKind::Iceoryx2,
            model: PathBuf::new(),
            scorers: 1,
            supervisor: SupervisorConfig::default(),
            orchestrator: OrchestratorConfig::default(),
            scorer: ScorerConfig::default(),
            zenoh: ZenohConfig::default(),
            metrics: MetricsConfig::default(),
        }
    }
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        SupervisorConfig { restart: RestartPolicy::Scorers, max_restarts: 10, stop_timeout_ms: 5000 }
    }
}

impl Default for OrchestratorConfig {
    fn default() -> Self {
        OrchestratorConfig {
            frames_in_flight: 0,
            candidate_row_group: 65_536,
            result_row_group: 1024,
            flush_ms: 2000,
            batch_timeout_ms: 30_000,
            store_retry_ms: 30_000,
            idle_sleep_us: 100,
            idle_sleep_max_us: 2000,
        }
    }
}

impl Default for ScorerConfig {
    fn default() -> Self {
        ScorerConfig { threads: 0, max_merged_batches: 8, cache_frames: 64, idle_sleep_us: 100, idle_sleep_max_us: 2000, precision: "auto".into() }
    }
}

/// Cell names become iceoryx2 file-name prefixes (`grasp_<cell>_`) and zenoh key chunks: short
/// and plain, and without `_`, which ends the prefix: with it allowed, cleaning cell `a`
/// (prefix `grasp_a_`) would delete the shared memory of a live cell `a_b`.
pub fn validate_cell_name(cell: &str) -> Result<(), String> {
    if cell.is_empty() || cell.len() > 40 || !cell.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-') {
        return Err(format!("cell name {cell:?} must be 1-40 characters of A-Z a-z 0-9 and -"));
    }
    Ok(())
}

impl CellConfig {
    /// Reads and checks a cell config; errors name the file (and the key TOML complains about).
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read cell config {}: {e}", path.display()))?;
        let mut cfg: CellConfig = toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        cfg.validate().map_err(|e| format!("{}: {e}", path.display()))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let z = &mut cfg.zenoh;
        for p in [&mut z.password_file, &mut z.users_file, &mut z.tls_ca_file, &mut z.tls_cert_file, &mut z.tls_key_file] {
            if !p.as_os_str().is_empty() && p.is_relative() {
                *p = dir.join(&*p);
            }
        }
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), String> {
        validate_cell_name(&self.cell)?;
        if self.transport == TransportKind::Zenoh && (self.zenoh.connect.is_empty() || self.zenoh.listen.is_empty()) {
            return Err("[zenoh] listen and connect need at least one endpoint each (e.g. \"tcp/127.0.0.1:7447\")".into());
        }
        if self.zenoh.user.is_empty() != self.zenoh.password_file.as_os_str().is_empty() {
            return Err("[zenoh] user and password_file go together".into());
        }
        let z = &self.zenoh;
        let secured = !z.users_file.as_os_str().is_empty() || !z.tls_ca_file.as_os_str().is_empty();
        if !z.peer_listen.is_empty() && secured {
            return Err(
                "[zenoh] peer_listen: direct links between members bypass the router's user and TLS checks; use it without users_file and TLS".into(),
            );
        }
        if self.scorers > 64 {
            return Err(format!("scorers = {}: must be 0..=64 (0 only for a head host that has none)", self.scorers));
        }
        let positive = [
            ("[scorer] max_merged_batches", self.scorer.max_merged_batches),
            ("[scorer] cache_frames", self.scorer.cache_frames),
            ("[orchestrator] candidate_row_group", self.orchestrator.candidate_row_group),
            ("[orchestrator] result_row_group", self.orchestrator.result_row_group),
        ];
        if let Some((key, v)) = positive.iter().find(|(_, v)| *v == 0) {
            return Err(format!("{key} = {v}: must be > 0"));
        }
        Ok(())
    }

    /// Swarms in flight for `scorers` live scorers.
    pub fn frames_in_flight(&self, scorers: usize) -> usize {
        match self.orchestrator.frames_in_flight {
            // 16 per scorer + 8: each round trip (scores back, swarms stepped, next batches
            // out) then hides behind other frames' forward passes, and each scorer's merged
            // passes stay full. With the faster forward pass, 4 + 4 left 1 scorer at 33-35
            // images/s against 38-40 with 24, and 2 scorers at 48-51 against 53-58 with 36-66
            // (scripts/config_vs.sh, BENCHMARKS.md "The distributed pipeline"). At most as many as
            // a scorer caches, so a scorer that gets batches of every frame keeps them all.
            0 => (16 * scorers.max(1) + 8).min(self.scorer.cache_frames.max(1)),
            n => n,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_local_config_is_valid_and_equals_the_defaults() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/local.toml");
        assert_eq!(CellConfig::load(&p).unwrap(), CellConfig::default());
    }

    #[test]
    fn direct_links_are_refused_where_the_router_checks_users_or_certificates() {
        let direct = |z: ZenohConfig| CellConfig {
            transport: TransportKind::Zenoh,
            zenoh: ZenohConfig { peer_listen: vec!["tcp/127.0.0.1:0".into()], ..z },
            ..Default::default()
        };
        assert!(direct(ZenohConfig::default()).validate().is_ok());
        for z in
            [ZenohConfig { users_file: "users".into(), ..Default::default() }, ZenohConfig { tls_ca_file: "ca.pem".into(), ..Default::default() }]
        {
            let e = direct(z).validate().unwrap_err();
            assert!(e.contains("peer_listen"), "{e}");
        }
    }

    #[test]
    fn shipped_zenoh_config_is_the_local_cell_over_zenoh() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/zenoh-local.toml");
        let cfg = CellConfig::load(&p).unwrap();
        assert_eq!(cfg.transport, TransportKind::Zenoh);
        assert_eq!(CellConfig { transport: TransportKind::Iceoryx2, cell: "local".into(), ..cfg }, CellConfig::default());
    }

    #[test]
    fn bad_cell_configs_name_the_file_and_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cell.toml");
        std::fs::write(&p, "scorers = 2\n[scorer]\nthreds = 1\n").unwrap();
        let e = CellConfig::load(&p).unwrap_err();
        assert!(e.contains("cell.toml") && e.contains("threds"), "{e}");
        std::fs::write(&p, "cell = \"a b\"\n").unwrap();
        assert!(CellConfig::load(&p).unwrap_err().contains("cell name"));
        std::fs::write(&p, "transport = \"carrier-pigeon\"\n").unwrap();
        assert!(CellConfig::load(&p).unwrap_err().contains("carrier-pigeon"));
        std::fs::write(&p, "transport = \"zenoh\"\n[zenoh]\nconnect = []\n").unwrap();
        assert!(CellConfig::load(&p).unwrap_err().contains("[zenoh]"));
        std::fs::write(&p, "scorers = 65\n").unwrap();
        assert!(CellConfig::load(&p).unwrap_err().contains("scorers = 65"));
    }
}
