//! The rows of a run waiting for their part: column buffers of both tables, filled as batches
//! are scored and frames finish, and turned into one Arrow batch per part.

use crate::inputs::{CandidateBatch, RunMeta};
use crate::schema;
use arrow_array::{ArrayRef, BooleanArray, Float32Array, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array};
use grasp_core::outcome::FrameOutcome;
use std::sync::Arc;

#[derive(Default)]
pub(crate) struct CandidateRows {
    frame: Vec<u64>,
    /// Per row, an index into `images`: a batch's rows share one name instead of one String
    /// each.
    image: Vec<u32>,
    images: Vec<String>,
    camera: Vec<u32>,
    iteration: Vec<u32>,
    phase: Vec<&'static str>,
    particle: Vec<u32>,
    g: [Vec<f32>; 5],
    score: Vec<f32>,
    best: Vec<bool>,
}

#[derive(Default)]
pub(crate) struct ResultRows {
    frame: Vec<u64>,
    image: Vec<String>,
    path: Vec<String>,
    camera: Vec<u32>,
    rank: Vec<Option<u32>>,
    g: [Vec<Option<f64>>; 5],
    score: Vec<Option<f32>>,
    iterations: Vec<u32>,
    evaluations: Vec<u32>,
    converged: Vec<bool>,
    latency_ms: Vec<f64>,
    compute_ms: Vec<f64>,
    verdict: [Vec<Option<bool>>; 4],
    best_iou: Vec<Option<f64>>,
    iou: Vec<Option<f64>>,
    best_angle: Vec<Option<f64>>,
    error: Vec<Option<String>>,
}

impl CandidateRows {
    pub(crate) fn len(&self) -> usize {
        self.frame.len()
    }

    /// One row per particle of the batch.
    pub(crate) fn push(&mut self, b: &CandidateBatch<'_>) {
        if self.images.last().is_none_or(|l| l != b.image) {
            self.images.push(b.image.to_string());
        }
        let image = (self.images.len() - 1) as u32;
        for (i, (g, &s)) in b.particles.iter().zip(b.scores).enumerate() {
            self.frame.push(b.frame);
            self.image.push(image);
            self.camera.push(b.camera);
            self.iteration.push(b.iteration);
            self.phase.push(b.phase);
            self.particle.push(i as u32);
            for (col, v) in self.g.iter_mut().zip([g.x, g.y, g.theta, g.h, g.w]) {
                col.push(v as f32);
            }
            self.score.push(s);
            self.best.push(b.new_best == Some(i));
        }
    }

    pub(crate) fn frames(&self) -> &[u64] {
        &self.frame
    }

    /// Rows `at..` as rows of their own; these keep `..at`.
    pub(crate) fn split_off(&mut self, at: usize) -> CandidateRows {
        CandidateRows {
            frame: self.frame.split_off(at),
            image: self.image.split_off(at),
            // Indices into the names stay valid on both sides.
            images: self.images.clone(),
            camera: self.camera.split_off(at),
            iteration: self.iteration.split_off(at),
            phase: self.phase.split_off(at),
            particle: self.particle.split_off(at),
            g: std::array::from_fn(|k| self.g[k].split_off(at)),
            score: self.score.split_off(at),
            best: self.best.split_off(at),
        }
    }

    /// Moves `other`'s rows after these.
    pub(crate) fn append(&mut self, other: CandidateRows) {
        let base = self.images.len() as u32;
        self.frame.extend(other.frame);
        self.image.extend(other.image.into_iter().map(|i| i + base));
        self.images.extend(other.images);
        self.camera.extend(other.camera);
        self.iteration.extend(other.iteration);
        self.phase.extend(other.phase);
        self.particle.extend(other.particle);
        for (a, b) in self.g.iter_mut().zip(other.g) {
            a.extend(b);
        }
        self.score.extend(other.score);
        self.best.extend(other.best);
    }

    pub(crate) fn to_batch(&self, meta: &RunMeta) -> Result<RecordBatch, arrow_schema::ArrowError> {
        let n = self.len();
        let f32s = |v: &[f32]| Arc::new(Float32Array::from_iter_values(v.iter().copied())) as ArrayRef;
        let u32s = |v: &[u32]| Arc::new(UInt32Array::from_iter_values(v.iter().copied())) as ArrayRef;
        let cols: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from(vec![meta.run; n])),
            Arc::new(UInt64Array::from_iter_values(self.frame.iter().copied())),
            Arc::new(StringArray::from_iter_values(self.image.iter().map(|&i| self.images[i as usize].as_str()))),
            u32s(&self.camera),
            u32s(&self.iteration),
            Arc::new(StringArray::from_iter_values(self.phase.iter())),
            u32s(&self.particle),
            f32s(&self.g[0]),
            f32s(&self.g[1]),
            f32s(&self.g[2]),
            f32s(&self.g[3]),
            f32s(&self.g[4]),
            f32s(&self.score),
            Arc::new(BooleanArray::from(self.best.clone())),
        ];
        RecordBatch::try_new(schema::candidates(), cols)
    }
}

impl ResultRows {
    pub(crate) fn len(&self) -> usize {
        self.frame.len()
    }

    /// One row per grasp of the frame (best first), or one row without a grasp.
    pub(crate) fn push(&mut self, o: &FrameOutcome) {
        let rows: Vec<Option<(usize, &grasp_core::detect::Detected)>> =
            if o.grasps.is_empty() { vec![None] } else { o.grasps.iter().enumerate().map(Some).collect() };
        for row in rows {
            self.frame.push(o.seq);
            self.image.push(o.image.clone());
            self.path.push(o.path.clone());
            self.camera.push(o.camera);
            self.rank.push(row.map(|(i, _)| i as u32));
            let vals = row.map(|(_, d)| [d.x, d.y, d.theta, d.h, d.w]);
            for (k, col) in self.g.iter_mut().enumerate() {
                col.push(vals.map(|v| v[k]));
            }
            self.score.push(row.map(|(_, d)| d.score));
            self.iterations.push(o.iterations as u32);
            self.evaluations.push(o.evaluations as u32);
            self.converged.push(o.converged);
            self.latency_ms.push(o.latency_ms);
            self.compute_ms.push(o.compute_ms);
            let v = o.verdict.as_ref();
            let flags = v.map(|v| [v.top1, v.topk, v.top1_iou20, v.topk_iou20]);
            for (k, col) in self.verdict.iter_mut().enumerate() {
                col.push(flags.map(|f| f[k]));
            }
            self.best_iou.push(v.map(|v| v.best_iou));
            self.iou.push(v.zip(row).and_then(|(v, (i, _))| v.ious.get(i).copied()));
            self.best_angle.push(v.and_then(|v| v.best_angle_err_deg));
            self.error.push(o.error.clone());
        }
    }

    pub(crate) fn frames(&self) -> &[u64] {
        &self.frame
    }

    /// Rows `at..` as rows of their own; these keep `..at`.
    pub(crate) fn split_off(&mut self, at: usize) -> ResultRows {
        ResultRows {
            frame: self.frame.split_off(at),
            image: self.image.split_off(at),
            path: self.path.split_off(at),
            camera: self.camera.split_off(at),
            rank: self.rank.split_off(at),
            g: std::array::from_fn(|k| self.g[k].split_off(at)),
            score: self.score.split_off(at),
            iterations: self.iterations.split_off(at),
            evaluations: self.evaluations.split_off(at),
            converged: self.converged.split_off(at),
            latency_ms: self.latency_ms.split_off(at),
            compute_ms: self.compute_ms.split_off(at),
            verdict: std::array::from_fn(|k| self.verdict[k].split_off(at)),
            best_iou: self.best_iou.split_off(at),
            iou: self.iou.split_off(at),
            best_angle: self.best_angle.split_off(at),
            error: self.error.split_off(at),
        }
    }

    /// Moves `other`'s rows after these.
    pub(crate) fn append(&mut self, other: ResultRows) {
        self.frame.extend(other.frame);
        self.image.extend(other.image);
        self.path.extend(other.path);
        self.camera.extend(other.camera);
        self.rank.extend(other.rank);
        for (a, b) in self.g.iter_mut().zip(other.g) {
            a.extend(b);
        }
        self.score.extend(other.score);
        self.iterations.extend(other.iterations);
        self.evaluations.extend(other.evaluations);
        self.converged.extend(other.converged);
        self.latency_ms.extend(other.latency_ms);
        self.compute_ms.extend(other.compute_ms);
        for (a, b) in self.verdict.iter_mut().zip(other.verdict) {
            a.extend(b);
        }
        self.best_iou.extend(other.best_iou);
        self.iou.extend(other.iou);
        self.best_angle.extend(other.best_angle);
        self.error.extend(other.error);
    }

    pub(crate) fn to_batch(&self, meta: &RunMeta) -> Result<RecordBatch, arrow_schema::ArrowError> {
        let n = self.len();
        let f64s = |v: &[Option<f64>]| Arc::new(Float64Array::from_iter(v.iter().copied())) as ArrayRef;
        let flags = |v: &[Option<bool>]| Arc::new(BooleanArray::from_iter(v.iter().copied())) as ArrayRef;
        let u32s = |v: &[u32]| Arc::new(UInt32Array::from_iter_values(v.iter().copied())) as ArrayRef;
        let cols: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from(vec![meta.run; n])),
            Arc::new(UInt64Array::from_iter_values(self.frame.iter().copied())),
            Arc::new(StringArray::from_iter_values(self.image.iter())),
            Arc::new(StringArray::from_iter_values(self.path.iter())),
            u32s(&self.camera),
            Arc::new(UInt32Array::from_iter(self.rank.iter().copied())),
            f64s(&self.g[0]),
            f64s(&self.g[1]),
            f64s(&self.g[2]),
            f64s(&self.g[3]),
            f64s(&self.g[4]),
            Arc::new(Float32Array::from_iter(self.score.iter().copied())),
            u32s(&self.iterations),
            u32s(&self.evaluations),
            Arc::new(BooleanArray::from(self.converged.clone())),
            Arc::new(Float64Array::from_iter_values(self.latency_ms.iter().copied())),
            Arc::new(Float64Array::from_iter_values(self.compute_ms.iter().copied())),
            flags(&self.verdict[0]),
            flags(&self.verdict[1]),
            flags(&self.verdict[2]),
            flags(&self.verdict[3]),
            f64s(&self.best_iou),
            f64s(&self.iou),
            f64s(&self.best_angle),
            Arc::new(StringArray::from_iter(self.error.iter().map(|e| e.as_deref()))),
            Arc::new(Float64Array::from(vec![meta.w; n])),
            Arc::new(Float64Array::from(vec![meta.c1; n])),
            Arc::new(Float64Array::from(vec![meta.c2; n])),
            Arc::new(UInt32Array::from(vec![meta.swarm_size; n])),
        ];
        RecordBatch::try_new(schema::results(), cols)
    }
}
