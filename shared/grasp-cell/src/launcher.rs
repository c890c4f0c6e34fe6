//! The launcher of a local cell (`grasp up`, and `grasp run` when no cell is up): starts
//! camera-ingest, preprocess, swarm-orchestrator and N cnn-scorers, supervises them (reaps
//! every child, restarts scorers or stops loudly per the cell config) and stops them cleanly,
//! leaving no stale shared memory.

use anyhow::{Context, Result, bail};
use grasp_cell_config::{CellConfig, RestartPolicy, TransportKind};
use grasp_transport::{CellView, Router};
use grasp_wire::topics;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The part of a cell a launcher runs on its host.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Role {
    /// The whole cell on this host (zenoh: with its router).
    All,
    /// camera-ingest, preprocess, swarm-orchestrator and `scorers` scorers (0 allowed), and a
    /// zenoh cell's router: the host the others connect to.
    Head,
    /// `scorers` cnn-scorers that join the cell's head.
    Scorers,
    /// One camera-ingest that joins the cell's head.
    Camera,
}

impl Role {
    fn stages(self) -> &'static [&'static str] {
        match self {
            Role::All | Role::Head => &["camera-ingest", "preprocess", "swarm-orchestrator"],
            Role::Camera => &["camera-ingest"],
            Role::Scorers => &[],
        }
    }

    fn runs_scorers(self) -> bool {
        self != Role::Camera
    }

    /// Runs the zenoh router (and owns the cell's start: refuses a second orchestrator).
    fn is_head(self) -> bool {
        matches!(self, Role::All | Role::Head)
    }
}

/// What this host's camera-ingest replays: its camera id and, optionally, its own folder.
#[derive(Debug, Clone, Default)]
pub struct CameraArgs {
    pub id: Option<u32>,
    pub source: Option<PathBuf>,
}

struct Proc {
    role: &'static str,
    /// Scorer id (scorers only).
    id: Option<String>,
    child: Child,
}

pub struct Cell {
    pub cfg: CellConfig,
    role: Role,
    camera: CameraArgs,
    /// Scorer ids are `<prefix><n>`: `s` for a whole cell, host and launcher for a scorer host,
    /// so that several hosts' scorers never share an id.
    scorer_prefix: String,
    config_path: Option<PathBuf>,
    model: PathBuf,
    bin_dir: PathBuf,
    log: Option<PathBuf>,
    threads: usize,
    procs: Vec<Proc>,
    next_scorer: usize,
    restarts: usize,
    /// Restarts (scorers, the orchestrator) waiting for their time, and the delay the next one
    /// waits: it doubles from 100 ms to 5 s, so a process that dies at once is not respawned in
    /// a hot loop.
    pending_restarts: Vec<(Instant, &'static str)>,
    restart_delay: Duration,
    stopped: bool,
    /// A zenoh cell's router (every member connects to it): stopped after the members.
    router: Option<Router>,
    view: CellView,
}

/// The service exit code for a bad configuration (grasp_service): restarting cannot help.
const EXIT_BAD_CONFIG: i32 = 2;
const FIRST_RESTART_DELAY: Duration = Duration::from_millis(100);
const MAX_RESTART_DELAY: Duration = Duration::from_secs(5);

/// Where the service binaries are: next to this `grasp` binary (one workspace build).
fn bin_dir() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot locate the grasp binary")?;
    let dir = exe.parent().context("grasp binary has no parent folder")?.to_path_buf();
    // Test binaries live in target/<profile>/deps; the services are one level up.
    Ok(if dir.ends_with("deps") { dir.parent().unwrap_or(&dir).to_path_buf() } else { dir })
}

impl Cell {
    /// Cleans what a crashed earlier cell of this name left, refuses to start beside a live
    /// one, and starts every process.
    pub fn start(cfg: CellConfig, config_path: Option<PathBuf>, model: PathBuf, log: Option<PathBuf>) -> Result<Cell> {
        Self::start_role(cfg, Role::All, CameraArgs::default(), config_path, model, log)
    }

    /// Starts this host's part of the cell.
    pub fn start_role(
        mut cfg: CellConfig,
        role: Role,
        camera: CameraArgs,
        config_path: Option<PathBuf>,
        model: PathBuf,
        log: Option<PathBuf>,
    ) -> Result<Cell> {
        if role == Role::All && cfg.scorers == 0 {
            bail!("cell {}: a whole cell needs at least one scorer (scorers = 0 is for --role head)", cfg.cell);
        }
        let cleaned = grasp_transport::clean_stale(&cfg)?;
        if cleaned > 0 {
            eprintln!("cell {}: cleaned up {cleaned} stale node(s)/file(s) of an earlier cell", cfg.cell);
        }
        let live = CellView::open(&cfg)?.live()?;
        if let Some(p) = live.iter().find(|p| p.name == topics::ORCHESTRATOR_NODE).filter(|_| role.is_head()) {
            bail!("cell {:?} is already up (swarm-orchestrator incarnation {:016x}); stop it first or pick another --cell", cfg.cell, p.incarnation);
        }
        let bin_dir = bin_dir()?;
        for b in ["camera-ingest", "preprocess", "swarm-orchestrator", "cnn-scorer"] {
            if !bin_dir.join(b).is_file() {
                bail!("{} not found next to grasp in {} (build the workspace: cargo build --release --workspace)", b, bin_dir.display());
            }
        }
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let threads = if cfg.scorer.threads > 0 { cfg.scorer.threads } else { (cores / cfg.scorers.max(1)).max(1) };
        let router = match cfg.transport {
            TransportKind::Zenoh if role.is_head() => Some(Router::start(&cfg)?),
            _ => None,
        };
        // The head watches its members through its own router, as they connect to it.
        if let Some(local) = router.as_ref().and_then(Router::local_endpoint) {
            cfg.zenoh.connect = vec![local];
        }
        let scorer_prefix = match role {
            Role::All | Role::Head => "s".to_string(),
            _ => {
                let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
                let host: String = host.trim().chars().filter(|c| c.is_ascii_alphanumeric() || *c == '-').collect();
                format!("{host}-{}-s", std::process::id())
            }
        };
        let view = CellView::open(&cfg)?;
        let mut cell = Cell {
            cfg,
            role,
            camera,
            scorer_prefix,
            config_path,
            model,
            bin_dir,
            log,
            threads,
            procs: Vec::new(),
            next_scorer: 0,
            restarts: 0,
            pending_restarts: Vec::new(),
            restart_delay: FIRST_RESTART_DELAY,
            stopped: false,
            router,
            view,
        };
        for stage in role.stages() {
            cell.spawn(stage, None)?;
        }
        if role.runs_scorers() {
            for _ in 0..cell.cfg.scorers {
                cell.spawn_scorer()?;
            }
        }
        Ok(cell)
    }

    fn spawn_scorer(&mut self) -> Result<()> {
        let id = format!("{}{}", self.scorer_prefix, self.next_scorer);
        self.next_scorer += 1;
        self.spawn("cnn-scorer", Some(id))
    }

    fn spawn(&mut self, role: &'static str, id: Option<String>) -> Result<()> {
        self.spawn_with(role, id, &[])
    }

    fn spawn_with(&mut self, role: &'static str, id: Option<String>, extra: &[&str]) -> Result<()> {
        let mut cmd = Command::new(self.bin_dir.join(role));
        cmd.args(extra);
        if let Some(c) = &self.config_path {
            cmd.arg("--config").arg(c);
        }
        cmd.arg("--cell").arg(&self.cfg.cell);
        if let Some(local) = self.router.as_ref().and_then(Router::local_endpoint) {
            cmd.arg("--connect").arg(local);
        }
        if role == "camera-ingest" {
            if let Some(id) = self.camera.id {
                cmd.arg("--camera").arg(id.to_string());
            }
            if let Some(s) = &self.camera.source {
                cmd.arg("--source").arg(s);
            }
        }
        if let Some(id) = &id {
            cmd.arg("--id").arg(id).arg("--model").arg(&self.model).arg("--threads").arg(self.threads.to_string());
            // libtorch's OpenMP pool spins; keep it to the scorer's share of the cores.
            cmd.env("OMP_NUM_THREADS", self.threads.to_string());
        }
        cmd.stdin(Stdio::null());
        // Own process group: a terminal's Ctrl-C reaches only the launcher, which then stops
        // the children in order instead of racing their exits against its restart policy.
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        // A launcher that dies (SIGKILL, OOM) takes its cell with it: each child gets SIGTERM
        // when the launcher goes, instead of living on as an orphan cell that the next
        // `grasp run` would silently join. (The signal follows the spawning thread; the
        // launcher spawns from its one supervising thread.)
        // SAFETY: prctl and getppid are async-signal-safe; nothing else runs between fork and exec.
        let launcher = std::process::id() as libc::pid_t;
        unsafe {
            std::os::unix::process::CommandExt::pre_exec(&mut cmd, move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The launcher may have died before prctl: then nobody would signal us.
                if libc::getppid() != launcher {
                    return Err(std::io::Error::other("the launcher exited while starting this process"));
                }
                Ok(())
            });
        }
        if let Some(log) = &self.log {
            let f =
                std::fs::OpenOptions::new().create(true).append(true).open(log).with_context(|| format!("cannot open cell log {}", log.display()))?;
            cmd.stdout(f.try_clone()?).stderr(f);
        }
        let child = cmd.spawn().with_context(|| format!("cannot start {role}"))?;
        self.procs.push(Proc { role, id, child });
        Ok(())
    }

    /// Pids of the running scorers, by id.
    pub fn scorer_pids(&self) -> Vec<(String, u32)> {
        self.procs.iter().filter_map(|p| p.id.clone().map(|id| (id, p.child.id()))).collect()
    }

    /// Waits until every process this launcher started has joined the cell.
    pub fn wait_ready(&mut self, timeout: Duration) -> Result<()> {
        let start = Instant::now();
        loop {
            self.supervise()?;
            if matches!(self.view, CellView::Down) {
                // A host whose head is not up yet: look again.
                self.view = CellView::open(&self.cfg)?;
            }
            let live = self.view.live()?;
            let has = |n: &str| live.iter().any(|p| p.name == n);
            let ours = format!("{}{}", topics::SCORER_NODE_PREFIX, self.scorer_prefix);
            let scorers = live.iter().filter(|p| p.name.starts_with(&ours)).count();
            let want_scorers = if self.role.runs_scorers() { self.cfg.scorers } else { 0 };
            // Every scorer this launcher started, not just one: a job sent while a scorer still
            // loads its model would start on fewer scorers than asked for.
            if self.role.stages().iter().all(|s| has(&stage_node(s, self.camera.id.unwrap_or(0)))) && scorers >= want_scorers {
                return Ok(());
            }
            if start.elapsed() > timeout {
                bail!("cell {}: processes did not come up within {:?} (see their log)", self.cfg.cell, timeout);
            }
            // Ctrl-C while the cell comes up: the caller drops the cell, which stops it in order.
            if grasp_wire::signals::interrupted() {
                bail!("interrupted while cell {} was starting; it is being stopped", self.cfg.cell);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Supervises the cell until SIGINT/SIGTERM (then stops it in order), or until a process
    /// dies that the policy does not restart (the error names it).
    pub fn supervise_until_interrupted(&mut self) -> Result<()> {
        loop {
            self.supervise()?;
            if grasp_wire::signals::interrupted() {
                self.stop();
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Reaps children that exited: a scorer is restarted when the policy allows, anything
    /// else stops the cell with an error naming the process.
    pub fn supervise(&mut self) -> Result<()> {
        let mut i = 0;
        while i < self.procs.len() {
            let status = self.procs[i].child.try_wait()?;
            let Some(status) = status else {
                i += 1;
                continue;
            };
            let p = self.procs.remove(i);
            let who = match &p.id {
                Some(id) => format!("{} {id} (pid {})", p.role, p.child.id()),
                None => format!("{} (pid {})", p.role, p.child.id()),
            };
            let bad_config = status.code() == Some(EXIT_BAD_CONFIG);
            // Scorers are interchangeable; a new orchestrator resumes the job the dead one was
            // running (`--resume-active-job`). Ingest and preprocess hold no state worth a
            // restart's risk: their death stops the cell.
            let restart = !bad_config
                && matches!(p.role, "cnn-scorer" | "swarm-orchestrator")
                && self.cfg.supervisor.restart == RestartPolicy::Scorers
                && self.restarts < self.cfg.supervisor.max_restarts;
            if restart {
                self.restarts += 1;
                let what = if p.role == "cnn-scorer" { "a new scorer" } else { "a new swarm-orchestrator, which resumes its job," };
                eprintln!(
                    "cell {}: {who} exited ({status}); starting {what} in {:?} ({} of {} restarts)",
                    self.cfg.cell, self.restart_delay, self.restarts, self.cfg.supervisor.max_restarts
                );
                self.pending_restarts.push((Instant::now() + self.restart_delay, p.role));
                self.restart_delay = (self.restart_delay * 2).min(MAX_RESTART_DELAY);
            } else {
                self.stop();
                if bad_config {
                    bail!(
                        "cell {}: {who} exited with code {EXIT_BAD_CONFIG}: a bad configuration (its log says which), so it was not restarted; the cell was stopped",
                        self.cfg.cell
                    );
                }
                bail!("cell {}: {who} exited ({status}); the cell was stopped", self.cfg.cell);
            }
        }
        let now = Instant::now();
        let due: Vec<&'static str> = self.pending_restarts.iter().filter(|(t, _)| *t <= now).map(|(_, r)| *r).collect();
        self.pending_restarts.retain(|(t, _)| *t > now);
        for role in due {
            match role {
                "cnn-scorer" => self.spawn_scorer()?,
                _ => self.spawn_with(role, None, &["--resume-active-job"])?,
            }
        }
        Ok(())
    }

    /// SIGTERM to every child, SIGKILL to those still there after the stop timeout, every
    /// child reaped, then the cell's stale resources removed.
    pub fn stop(&mut self) {
        if self.stopped {
            return;
        }
        self.stopped = true;
        for p in &self.procs {
            // SAFETY: kill(2) on our own child's pid; it has not been reaped yet, so the pid
            // cannot have been reused.
            unsafe {
                libc::kill(p.child.id() as libc::pid_t, libc::SIGTERM);
            }
        }
        let deadline = Instant::now() + Duration::from_millis(self.cfg.supervisor.stop_timeout_ms);
        for p in &mut self.procs {
            loop {
                match p.child.try_wait() {
                    Ok(Some(status)) => {
                        if let Some(what) = unclean_stop(status) {
                            eprintln!("cell {}: {} (pid {}) {what}", self.cfg.cell, p.role, p.child.id());
                        }
                        break;
                    }
                    Err(_) => break,
                    Ok(None) if Instant::now() >= deadline => {
                        eprintln!("cell {}: {} (pid {}) ignored SIGTERM; killing it", self.cfg.cell, p.role, p.child.id());
                        let _ = p.child.kill();
                        let _ = p.child.wait();
                        break;
                    }
                    Ok(None) => std::thread::sleep(Duration::from_millis(10)),
                }
            }
        }
        self.procs.clear();
        self.view = CellView::Down;
        self.router = None;
        if let Err(e) = grasp_transport::clean_stale(&self.cfg) {
            eprintln!("cell {}: cleaning up: {e}", self.cfg.cell);
        }
    }
}

/// How a child's end after our SIGTERM was not the clean exit it should be: a crash while it
/// stopped (a scorer's libtorch workers once segfaulted there) would otherwise go unseen,
/// since the cell is going down anyway.
fn unclean_stop(status: std::process::ExitStatus) -> Option<String> {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(0), _) => None,
        // Ended by the SIGTERM itself, before its handler was installed.
        (_, Some(libc::SIGTERM)) => None,
        (_, Some(sig)) => Some(format!("died of signal {sig} while stopping{}", if status.core_dumped() { " (core dumped)" } else { "" })),
        (Some(code), _) => Some(format!("exited with code {code} while stopping")),
        (None, None) => None,
    }
}

/// The member name a stage's binary joins as (camera-ingest: as this host's camera).
fn stage_node(binary: &str, camera: u32) -> String {
    match binary {
        "camera-ingest" => topics::ingest_node(camera),
        "preprocess" => topics::PREPROCESS_NODE.to_string(),
        _ => topics::ORCHESTRATOR_NODE.to_string(),
    }
}

impl Drop for Cell {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The cell config from `--config` (or the built-in defaults), with the CLI's overrides.
pub fn cell_config(path: Option<&Path>, cell: Option<&str>, scorers: Option<usize>) -> Result<CellConfig> {
    let mut cfg = match path {
        Some(p) => CellConfig::load(p).map_err(|e| anyhow::anyhow!(e))?,
        None => CellConfig::default(),
    };
    if let Some(c) = cell {
        cfg.cell = c.to_string();
    }
    if let Some(n) = scorers {
        cfg.scorers = n;
    }
    cfg.validate().map_err(|e| anyhow::anyhow!(e))?;
    Ok(cfg)
}

#[cfg(test)]
mod tests {
    use super::unclean_stop;
    use std::os::unix::process::ExitStatusExt;
    use std::process::ExitStatus;

    #[test]
    fn only_a_crash_or_a_failure_while_stopping_is_reported() {
        // Raw wait statuses: exit code in bits 8-15, a terminating signal in bits 0-6, 0x80 if
        // it dumped core.
        assert_eq!(unclean_stop(ExitStatus::from_raw(0)), None);
        assert_eq!(unclean_stop(ExitStatus::from_raw(libc::SIGTERM)), None);
        assert_eq!(unclean_stop(ExitStatus::from_raw(libc::SIGSEGV | 0x80)).as_deref(), Some("died of signal 11 while stopping (core dumped)"));
        assert_eq!(unclean_stop(ExitStatus::from_raw(libc::SIGABRT)).as_deref(), Some("died of signal 6 while stopping"));
        assert_eq!(unclean_stop(ExitStatus::from_raw(3 << 8)).as_deref(), Some("exited with code 3 while stopping"));
    }
}
