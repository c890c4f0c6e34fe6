//! `grasp bench transport` and `grasp bench pipeline`: what the processes cost beyond the CNN.

use anyhow::{Context, Result, bail};
use grasp_cell_config::{CellConfig, TransportKind};
use grasp_core::Grasp;
use grasp_service::Idle;
use grasp_wire::codec::{GRASP_BYTES, get_grasps, put_f32s, put_grasps};
use grasp_wire::messages::{ScoresHeader, WorkHeader, work_kind};
use grasp_wire::{Receiver, Sender, Transport, topics};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const ECHO_ID: &str = "bench-echo";

/// The scorer's side of the round trip without the forward pass: decode the particles, answer
/// one score each, on the scorer's topics with the scorer's idle strategy. Runs until stopped.
pub fn echo(cell: &str, config: Option<&Path>) -> Result<()> {
    let t = grasp_transport::join(&bench_cell(cell, config)?, &format!("{}{ECHO_ID}", topics::SCORER_NODE_PREFIX))?;
    let mut work = t.receiver::<WorkHeader>(&topics::work(ECHO_ID), topics::WORK_QOS)?;
    let mut scores = t.sender::<ScoresHeader>(&topics::scores(ECHO_ID), topics::SCORES_QOS)?;
    let mut idle = Idle::new(Duration::from_micros(100), Duration::from_micros(100), Duration::from_micros(2000));
    let mut grasps: Vec<Grasp> = Vec::new();
    let mut out: Vec<f32> = Vec::new();
    loop {
        let got = work.recv(|h, p| {
            get_grasps(p, &mut grasps);
            *h
        })?;
        let Some(h) = got else {
            if idle.pause(&t).is_err() {
                return Ok(());
            }
            continue;
        };
        idle.worked();
        out.clear();
        out.extend(grasps.iter().map(|g| (g.w / 100.0) as f32));
        let reply = ScoresHeader { status: 0, n: out.len() as u32, run: h.run, frame: h.frame, batch: h.batch, model: 0, busy_ns: 0 };
        scores.send(&reply, out.len() * 4, |b| put_f32s(b, &out))?;
    }
}

/// The transport bench for each config (or the built-in iceoryx2 cell).
pub fn transports(iterations: usize, configs: &[PathBuf], echo_netns: Option<&str>) -> Result<()> {
    if configs.is_empty() {
        return transport(iterations, None, echo_netns);
    }
    configs.iter().try_for_each(|c| transport(iterations, Some(c), echo_netns))
}

/// Round trips of one 64-particle batch, orchestrator -> scorer -> orchestrator, between two
/// processes, with encoding and decoding but no forward pass.
pub fn transport(iterations: usize, config: Option<&Path>, echo_netns: Option<&str>) -> Result<()> {
    let cell = "bench-rtt".to_string();
    let cfg = bench_cell(&cell, config)?;
    grasp_transport::clean_stale(&cfg)?;
    let _router = match cfg.transport {
        TransportKind::Zenoh => Some(grasp_transport::Router::start(&cfg)?),
        TransportKind::Iceoryx2 => None,
    };
    let t = grasp_transport::join(&cfg, "bench-orchestrator")?;
    let exe = std::env::current_exe()?;
    let mut echo = match echo_netns {
        Some(ns) => {
            let mut c = Command::new("ip");
            c.args(["netns", "exec", ns]).arg(&exe);
            c
        }
        None => Command::new(&exe),
    };
    echo.args(["bench-echo", "--cell", &cell]);
    if let Some(c) = config {
        echo.arg("--config").arg(c);
    }
    let mut peer = echo.spawn().context("cannot start the echo peer")?;
    let result = (|| -> Result<Vec<f64>> {
        let mut work = t.sender::<WorkHeader>(&topics::work(ECHO_ID), topics::WORK_QOS)?;
        let mut scores = t.receiver::<ScoresHeader>(&topics::scores(ECHO_ID), topics::SCORES_QOS)?;
        let start = Instant::now();
        while work.receivers() == 0 {
            if start.elapsed() > Duration::from_secs(30) {
                bail!("the echo peer did not connect");
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let particles: Vec<Grasp> = (0..64).map(|i| Grasp::new(100.0 + i as f64, 90.0, 0.1, 12.0, 40.0)).collect();
        let mut got: Vec<f32> = Vec::new();
        let mut rtts = Vec::with_capacity(iterations);
        for i in 0..iterations + 200 {
            let h = WorkHeader { kind: work_kind::BATCH, n: 64, run: 1, frame: 1, batch: i as u64, width: 0, height: 0 };
            let t0 = Instant::now();
            work.send(&h, 64 * GRASP_BYTES, |b| put_grasps(b, &particles))?;
            loop {
                let r = scores.recv(|h, p| {
                    grasp_wire::codec::get_f32s(p, &mut got);
                    h.batch
                })?;
                match r {
                    Some(b) if b == i as u64 => break,
                    Some(_) => {}
                    None => std::hint::spin_loop(),
                }
                if t0.elapsed() > Duration::from_secs(5) {
                    bail!("no reply to batch {i}");
                }
            }
            if i >= 200 {
                rtts.push(t0.elapsed().as_secs_f64() * 1e6);
            }
            assert_eq!(got.len(), 64);
        }
        Ok(rtts)
    })();
    // SAFETY: kill(2) on our own child.
    unsafe {
        libc::kill(peer.id() as libc::pid_t, libc::SIGTERM);
    }
    let _ = peer.wait();
    let _ = grasp_transport::clean_stale(&cfg);
    let mut rtts = result?;
    rtts.sort_by(f64::total_cmp);
    let q = |f: f64| rtts[((rtts.len() as f64 * f) as usize).min(rtts.len() - 1)];
    let mean = rtts.iter().sum::<f64>() / rtts.len() as f64;
    let backend = match cfg.transport {
        TransportKind::Iceoryx2 => "iceoryx2".to_string(),
        TransportKind::Zenoh => format!("zenoh via the router at {}", cfg.zenoh.connect.join(",")),
    };
    let backend = match echo_netns {
        Some(ns) => format!("{backend}, echo peer in network namespace {ns}"),
        None => backend,
    };
    println!("transport round trip ({backend}, 64 particles out, 64 scores back, 2 processes, no forward pass), {} trips:", rtts.len());
    println!("  mean {mean:.1} us, p50 {:.1} us, p99 {:.1} us, max {:.1} us", q(0.5), q(0.99), rtts[rtts.len() - 1]);
    Ok(())
}

/// The bench's cell: `config`'s transport and endpoints under the bench's own cell name.
fn bench_cell(cell: &str, config: Option<&Path>) -> Result<CellConfig> {
    let mut cfg = match config {
        Some(p) => CellConfig::load(p).map_err(|e| anyhow::anyhow!(e))?,
        None => CellConfig::default(),
    };
    cfg.cell = cell.to_string();
    Ok(cfg)
}

struct Measured {
    label: String,
    images_per_s: f64,
    ms_mean: f64,
    top1: f64,
    extra: String,
}

fn measured(label: &str, doc: &serde_json::Value, extra: String) -> Measured {
    Measured {
        label: label.to_string(),
        images_per_s: doc["images_per_second"].as_f64().unwrap_or(f64::NAN),
        ms_mean: doc["ms_per_image_mean"].as_f64().unwrap_or(f64::NAN),
        top1: doc["accuracy_top1"].as_f64().unwrap_or(f64::NAN),
        extra,
    }
}

fn grasp_json(args: &[&str], json: &Path) -> Result<serde_json::Value> {
    let out = Command::new(std::env::current_exe()?).args(args).args(["--json", json.to_str().context("utf-8 path")?, "--quiet"]).output()?;
    if !out.status.success() {
        bail!("grasp {} failed:\n{}", args.join(" "), String::from_utf8_lossy(&out.stderr));
    }
    let bytes = std::fs::read(json).with_context(|| format!("cannot read {}", json.display()))?;
    serde_json::from_slice(&bytes).with_context(|| format!("{} is not a JSON report", json.display()))
}

/// In-process `grasp eval` and `grasp run` with each scorer count, side by side on the same
/// images: `rounds` rounds of eval, then every run, with a last eval after them. Each run is
/// set against the mean of the evals either side of its round, so a machine that drifts
/// (shared, throttled) shifts both figures of a ratio alike; the medians over the rounds end it.
pub fn pipeline(data: PathBuf, scorer_counts: &[usize], configs: &[PathBuf], rounds: usize) -> Result<()> {
    let data = data.to_str().context("utf-8 dataset path")?.to_string();
    let tmp = std::env::temp_dir().join(format!("grasp-bench-pipeline-{}", std::process::id()));
    std::fs::create_dir_all(&tmp)?;
    let eval = |n: usize| -> Result<Measured> {
        Ok(measured(
            &format!("eval (in-process) #{n}"),
            &grasp_json(&["eval", "--dataset", &data], &tmp.join(format!("eval{n}.json")))?,
            String::new(),
        ))
    };
    let configs: Vec<Option<&PathBuf>> = if configs.is_empty() { vec![None] } else { configs.iter().map(Some).collect() };
    let mut labels = Vec::new();
    for config in &configs {
        // The label names the config file too: two zenoh configs can differ (shared memory).
        let transport = match config {
            Some(p) => {
                let kind = match CellConfig::load(p).map_err(|e| anyhow::anyhow!(e))?.transport {
                    TransportKind::Iceoryx2 => "iceoryx2",
                    TransportKind::Zenoh => "zenoh",
                };
                format!("{kind} ({})", p.file_stem().map_or(String::new(), |s| s.to_string_lossy().to_string()))
            }
            None => "iceoryx2".to_string(),
        };
        labels.extend(scorer_counts.iter().map(|n| format!("run {transport}, {n} scorer(s)")));
    }
    let rounds = rounds.max(1);
    let mut evals = vec![eval(1)?];
    // runs[round][i]: the i-th (config, scorer count) of that round.
    let mut runs: Vec<Vec<Measured>> = Vec::new();
    for round in 0..rounds {
        let mut row = Vec::new();
        for (c, config) in configs.iter().enumerate() {
            for &n in scorer_counts {
                let run_dir = tmp.join(format!("run{round}-{c}-{n}"));
                let n_text = n.to_string();
                let mut args =
                    vec!["run", "--dataset", &data, "--cell", "bench-pipeline", "--scorers", &n_text, "--out", run_dir.to_str().context("utf-8")?];
                if let Some(p) = config {
                    args.extend(["--config", p.to_str().context("utf-8 config path")?]);
                }
                let doc = grasp_json(&args, &tmp.join(format!("run{round}-{c}-{n}.json")))?;
                let s = {
                    let p = run_dir.join(grasp_store::SUMMARY_FILE);
                    let bytes = std::fs::read(&p).with_context(|| format!("cannot read {}", p.display()))?;
                    serde_json::from_slice::<serde_json::Value>(&bytes).with_context(|| format!("{} is not a run summary", p.display()))?
                };
                let extra =
                    format!("{:.1} Parquet bytes/candidate ({} rows)", s["bytes_per_candidate"].as_f64().unwrap_or(f64::NAN), s["candidate_rows"]);
                row.push(measured(&labels[row.len()], &doc, extra));
                let _ = std::fs::remove_dir_all(&run_dir);
            }
        }
        runs.push(row);
        evals.push(eval(round + 2)?);
    }
    println!("pipeline vs in-process on {data} (same detector, model, seed), {rounds} round(s):");
    println!("  {:<44} {:>9} {:>12} {:>9} {:>10}", "", "images/s", "ms/image", "top-1", "vs eval");
    let print = |r: &Measured, base: f64| {
        println!(
            "  {:<44} {:>9.2} {:>12.1} {:>8.1}% {:>9.1}%  {}",
            r.label,
            r.images_per_s,
            r.ms_mean,
            100.0 * r.top1,
            100.0 * r.images_per_s / base,
            r.extra
        );
    };
    let eval_mean = evals.iter().map(|e| e.images_per_s).sum::<f64>() / evals.len() as f64;
    let mut shares: Vec<Vec<f64>> = vec![Vec::new(); labels.len()];
    for (round, row) in runs.iter().enumerate() {
        print(&evals[round], eval_mean);
        let base = (evals[round].images_per_s + evals[round + 1].images_per_s) / 2.0;
        for (i, r) in row.iter().enumerate() {
            print(r, base);
            shares[i].push(r.images_per_s / base);
        }
    }
    print(&evals[rounds], eval_mean);
    println!("  (eval ms/image is one image's compute; run ms/image is ingest-to-result latency with frames queued;");
    println!("   an eval's share is of the mean eval, a run's of the two evals around its round)");
    println!("median share of eval over the rounds:");
    for (label, s) in labels.iter().zip(&mut shares) {
        let m = crate::median(s);
        println!("  {:<44} {:>6.3}  (range {:.3}-{:.3})", label, m, s[0], s[s.len() - 1]);
    }
    let _ = std::fs::remove_dir_all(&tmp);
    Ok(())
}
