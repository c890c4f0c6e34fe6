//! The frame of every pipeline service: the flags they all take, how they find the cell
//! config, how they log, how they idle and how they fail.

pub mod allocator;
pub mod idle;

pub use idle::Idle;

use grasp_cell_config::CellConfig;
use std::path::PathBuf;

/// Flags every service takes.
#[derive(Debug, Clone, clap::Args)]
pub struct ServiceArgs {
    /// Cell config (TOML, see configs/local.toml); built-in defaults without it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Cell to join (overrides the config's `cell`).
    #[arg(long)]
    pub cell: Option<String>,
    /// zenoh router endpoint to connect to, instead of `[zenoh] connect` (the head's launcher
    /// points its own members at its router's local address).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Option<String>,
}

impl ServiceArgs {
    pub fn cell_config(&self) -> Result<CellConfig, String> {
        let mut cfg = match &self.config {
            Some(p) => CellConfig::load(p)?,
            None => CellConfig::default(),
        };
        if let Some(c) = &self.cell {
            cfg.cell = c.clone();
        }
        if let Some(c) = &self.connect {
            cfg.zenoh.connect = vec![c.clone()];
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

/// Logs to stderr as `<time> <level> <service>: message`; `RUST_LOG` filters (default info).
pub fn init_logging() {
    init_logging_at("info");
}

/// [`init_logging`] with another level for when `RUST_LOG` is unset.
pub fn init_logging_at(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_target(true).with_ansi(false).try_init();
}

/// A service binary's whole `main`: logging, flags, the body, the exit code.
pub fn main<A: clap::Parser>(service: &str, body: impl FnOnce(&A) -> Result<(), ServiceError>) -> ! {
    allocator::keep_frame_buffers();
    init_logging();
    let args = A::parse();
    exit_with(service, body(&args))
}

/// Runs a service's body: a clean stop exits 0, an error is logged and printed with the
/// service's name and exits 1 (2 for bad configuration).
pub fn exit_with(service: &str, result: Result<(), ServiceError>) -> ! {
    // The body returned, so its transport is dropped.
    grasp_transport::before_exit();
    match result {
        Ok(()) => {
            tracing::info!("{service} stopped");
            std::process::exit(0)
        }
        Err(ServiceError::Config(e)) => {
            eprintln!("{service}: bad configuration: {e}");
            std::process::exit(2)
        }
        Err(ServiceError::Failed(e)) => {
            tracing::error!("{e}");
            eprintln!("{service}: {e}");
            std::process::exit(1)
        }
    }
}

#[derive(Debug)]
pub enum ServiceError {
    Config(String),
    Failed(String),
}

impl<E: std::fmt::Display> From<E> for ServiceError
where
    E: std::error::Error,
{
    fn from(e: E) -> Self {
        ServiceError::Failed(e.to_string())
    }
}
