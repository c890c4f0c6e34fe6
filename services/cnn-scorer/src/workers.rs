//! Forward passes on worker threads, for a scorer that has more than one core to itself (one
//! scorer on a 2-core host): each worker owns a copy of the network and one torch thread, and
//! takes the next merged pass while the others compute theirs. One pass spread over two torch
//! threads used the cores worse: a lone scorer ran as fast with one thread as with two
//! (DESIGN.md, "The wire"). The main thread keeps the transport and the frame cache.

use grasp_core::{Grasp, RgbImage};
use grasp_model::{Cutting, GraspNet, ScoreBuffers};
use grasp_wire::messages::WorkHeader;
use std::sync::mpsc::{self, RecvTimeoutError, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// One batch of a pass, with the frame it is cut from (shared with the cache, which may drop
/// the frame meanwhile).
pub struct Batch {
    pub header: WorkHeader,
    pub grasps: Vec<Grasp>,
    pub frame: Arc<RgbImage>,
}

/// A finished pass: its batches in order and their scores end to end.
pub struct Done {
    pub batches: Vec<Batch>,
    pub scores: Vec<f32>,
    pub busy_ns: u64,
}

pub struct Workers {
    /// None once dropping: a closed channel tells each worker to end.
    jobs: Option<mpsc::Sender<Vec<Batch>>>,
    done: mpsc::Receiver<Done>,
    /// One per worker; drained only when dropping.
    threads: Vec<std::thread::JoinHandle<()>>,
    busy: usize,
}

impl Workers {
    /// `count` workers, each with its own copy of `net`.
    pub fn start(net: &GraspNet, count: usize) -> Result<Workers, String> {
        let (jobs, job_rx) = mpsc::channel::<Vec<Batch>>();
        let job_rx = Arc::new(Mutex::new(job_rx));
        let (done_tx, done) = mpsc::channel();
        let mut threads = Vec::with_capacity(count);
        for i in 0..count {
            let net = net.try_clone().map_err(|e| format!("cannot copy the network for a worker: {e}"))?;
            let (job_rx, done_tx) = (Arc::clone(&job_rx), done_tx.clone());
            let thread = std::thread::Builder::new()
                .name(format!("score-{i}"))
                .spawn(move || work(net, &job_rx, &done_tx))
                .map_err(|e| format!("cannot start a scorer worker: {e}"))?;
            threads.push(thread);
        }
        Ok(Workers { jobs: Some(jobs), done, threads, busy: 0 })
    }

    /// Whether a worker waits for a pass.
    pub fn has_idle(&self) -> bool {
        self.busy < self.threads.len()
    }

    /// Workers computing a pass now.
    pub fn busy(&self) -> usize {
        self.busy
    }

    pub fn submit(&mut self, batches: Vec<Batch>) {
        self.busy += 1;
        let jobs = self.jobs.as_ref().expect("the job channel closes only when the workers are dropped");
        jobs.send(batches).expect("workers live as long as the scorer (a panic aborts it)");
    }

    /// A finished pass, waiting at most `timeout` for one (none when no worker is busy).
    pub fn next_done(&mut self, timeout: Duration) -> Option<Done> {
        if self.busy == 0 {
            return None;
        }
        let d = match timeout.is_zero() {
            true => self.done.try_recv().map_err(|e| matches!(e, TryRecvError::Disconnected)),
            false => self.done.recv_timeout(timeout).map_err(|e| matches!(e, RecvTimeoutError::Disconnected)),
        };
        match d {
            Ok(d) => {
                self.busy -= 1;
                Some(d)
            }
            Err(disconnected) => {
                assert!(!disconnected, "every scorer worker is gone");
                None
            }
        }
    }
}

/// Waits for the passes in flight before the scorer exits: a worker still inside libtorch
/// while `exit` ran libtorch's global destructors crashed the scorer (SIGSEGV in
/// `dnnl_primitive_execute`, seen in core dumps of `tests/sweep.rs`'s killed sweep).
impl Drop for Workers {
    fn drop(&mut self) {
        drop(self.jobs.take());
        for thread in self.threads.drain(..) {
            // A worker that panicked has already aborted the process (see `work`).
            let _ = thread.join();
        }
    }
}

/// One merged forward pass over `batches`.
pub fn pass(net: &GraspNet, batches: Vec<Batch>, cutting: Cutting, buffers: &mut ScoreBuffers) -> Done {
    let t0 = Instant::now();
    let frames: Vec<(&RgbImage, &[Grasp])> = batches.iter().map(|b| (&*b.frame, &b.grasps[..])).collect();
    let scores = net.score_frames(&frames, cutting, buffers);
    drop(frames);
    Done { batches, scores, busy_ns: t0.elapsed().as_nanos() as u64 }
}

fn work(net: GraspNet, jobs: &Mutex<mpsc::Receiver<Vec<Batch>>>, done: &mpsc::Sender<Done>) {
    // Per thread: this worker's passes use one core.
    tch::set_num_threads(1);
    let mut buffers = ScoreBuffers::default();
    loop {
        let Ok(batches) = jobs.lock().unwrap_or_else(|e| e.into_inner()).recv() else { return };
        let Ok(d) = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| pass(&net, batches, Cutting::Serial, &mut buffers))) else {
            // As a panic on the main thread would: the scorer ends and its supervisor restarts
            // it; the orchestrator sends the unanswered batches elsewhere.
            tracing::error!("a forward pass panicked; the scorer stops");
            std::process::abort();
        };
        if done.send(d).is_err() {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use grasp_model::ModelSpec;

    #[test]
    fn passes_on_workers_score_as_a_pass_on_this_thread() {
        let net = GraspNet::new(ModelSpec { width: 0.25, hidden: 16, ..ModelSpec::default() }, tch::Device::Cpu);
        let mut rng = grasp_core::rng::Rng::new(4);
        let mut img = RgbImage::new(224, 224);
        for v in img.data.iter_mut() {
            *v = rng.below(256) as u8;
        }
        let frame = Arc::new(img);
        let grasps: Vec<Grasp> = (0..64)
            .map(|_| Grasp::new(rng.range(40.0, 180.0), rng.range(40.0, 180.0), rng.range(-1.5, 1.5), rng.range(8.0, 30.0), rng.range(20.0, 70.0)))
            .collect();
        let mut workers = Workers::start(&net, 2).unwrap();
        // Four passes of two batches each, more than there are workers: they queue.
        for pass in 0..4u64 {
            let batch = |k: u64| Batch {
                header: WorkHeader { batch: k, ..WorkHeader::default() },
                grasps: grasps[k as usize * 8..(k as usize + 1) * 8].to_vec(),
                frame: Arc::clone(&frame),
            };
            workers.submit(vec![batch(2 * pass), batch(2 * pass + 1)]);
        }
        let mut buffers = ScoreBuffers::default();
        for _ in 0..4 {
            let d = workers.next_done(Duration::from_secs(120)).expect("every pass finishes");
            let first = d.batches[0].header.batch as usize;
            let here = net.score_frames(&[(&frame, &grasps[first * 8..(first + 2) * 8])], Cutting::Serial, &mut buffers);
            assert_eq!(d.scores, here, "pass starting at batch {first}");
            assert_eq!(d.batches.len(), 2);
        }
        assert_eq!(workers.busy, 0);
        assert!(workers.next_done(Duration::ZERO).is_none(), "no pass is left");
    }

    #[test]
    fn dropping_the_workers_waits_for_their_passes() {
        let net = GraspNet::new(ModelSpec { width: 0.25, hidden: 16, ..ModelSpec::default() }, tch::Device::Cpu);
        let frame = Arc::new(RgbImage::new(224, 224));
        let grasps = vec![Grasp::new(112.0, 112.0, 0.0, 20.0, 40.0); 32];
        let mut workers = Workers::start(&net, 2).unwrap();
        for k in 0..6 {
            workers.submit(vec![Batch {
                header: WorkHeader { batch: k, ..WorkHeader::default() },
                grasps: grasps.clone(),
                frame: Arc::clone(&frame),
            }]);
        }
        // A worker holds its pass's frame until the pass is done (and the queue holds the
        // frames of passes not yet taken): once the workers are dropped, only this one is left.
        drop(workers);
        assert_eq!(Arc::strong_count(&frame), 1, "a pass still runs after the workers were dropped");
    }
}
