//! `grasp status`: prints a running cell's members and work (grasp_cell::status), as a table
//! or as JSON; with `--expect` it is the containers' health check.

use anyhow::{Result, bail};
use grasp_cell::status::{self, CellReport};
use grasp_service::ServiceArgs;
use std::time::Duration;

#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    /// `--config`, `--cell` and `--connect`, as every service takes them (a head's health
    /// check reaches its own router on loopback with `--connect`).
    #[command(flatten)]
    pub cell: ServiceArgs,
    /// Print JSON (members, and the orchestrator's view of the work) instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Health check: exit 1 unless a member of each ROLE is up (camera-ingest, preprocess,
    /// swarm-orchestrator, cnn-scorer). Reads only the member list, which is cheap.
    #[arg(long, value_name = "ROLE")]
    pub expect: Vec<String>,
    /// With --expect: only members on this host count (a container checks itself).
    #[arg(long, requires = "expect")]
    pub here: bool,
    /// How long to wait for the orchestrator's status (it publishes one a second).
    #[arg(long, value_name = "MS", default_value_t = 3000)]
    pub wait_ms: u64,
}

pub fn status(args: StatusArgs) -> Result<()> {
    let cfg = args.cell.cell_config().map_err(anyhow::Error::msg)?;
    let report = status::read(&cfg, args.expect.is_empty(), Duration::from_millis(args.wait_ms))?;
    if !args.expect.is_empty() {
        let missing = report.missing(&args.expect, args.here);
        let place = if args.here { " on this host" } else { "" };
        if !missing.is_empty() {
            bail!("cell {:?}: no {} up{place}", report.cell, missing.join(", no "));
        }
        println!("cell {:?}: {} up{place}", report.cell, args.expect.join(", "));
        return Ok(());
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", table(&report));
    }
    Ok(())
}

/// The report as an operator reads it.
fn table(r: &CellReport) -> String {
    let mut out = format!("cell {} ({}): {} members\n", r.cell, r.transport, r.members.len());
    out += &format!("  {:<20} {:<22} {:<16} {:>8}  {:<16} {:>9}\n", "ROLE", "ID", "HOST", "PID", "INCARNATION", "UP");
    for m in &r.members {
        out += &format!("  {:<20} {:<22} {:<16} {:>8}  {:<16} {:>9}\n", m.role, m.id, m.host, m.pid, m.incarnation, duration(m.up_s));
    }
    let Some(w) = &r.work else {
        let why = if r.members.iter().any(|m| m.role == "swarm-orchestrator") { "sent no status in time" } else { "is not up" };
        return out + &format!("the orchestrator {why}: no view of the work\n");
    };
    match &w.job {
        Some(j) => {
            let total = j.frames_total.map_or("?".to_string(), |t| t.to_string());
            out += &format!(
                "job {} ({}): {} run(s), {} of {total} frames done, {} in flight, {} queued job(s)\n",
                j.job, j.name, j.runs, j.frames_done, w.frames_in_flight, w.jobs_queued
            );
        }
        None => out += &format!("no job running, {} queued\n", w.jobs_queued),
    }
    out += &format!("batches: {} sent, {} resent, {} out now\n", w.batches, w.batches_resent, w.batches_out);
    for s in &w.scorers {
        let gone = if s.present { "" } else { " (left)" };
        out += &format!("  scorer {}{gone}: {:.0}% of batches ({}), {:.2} cores busy\n", s.id, 100.0 * s.share, s.batches, s.busy_cores);
    }
    for c in &w.cameras {
        out += &format!(
            "  camera {}: {:.1} frames/s, {} in, {} done, {} failed, {} dropped\n",
            c.camera, c.rate_hz, c.frames_in, c.frames_done, c.frames_failed, c.frames_dropped
        );
    }
    let m = &w.membership;
    out += &format!("since the orchestrator started: {} joined, {} left, {} restarted\n", m.joined, m.left, m.restarts);
    out
}

fn duration(s: f64) -> String {
    let s = s as u64;
    match s {
        0..60 => format!("{s}s"),
        60..3600 => format!("{}m{:02}s", s / 60, s % 60),
        _ => format!("{}h{:02}m", s / 3600, s % 3600 / 60),
    }
}
