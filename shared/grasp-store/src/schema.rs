//! The Arrow schemas of the two tables.

use arrow_schema::{DataType, Field, Schema};
use std::sync::Arc;

/// One row per scored particle. Geometry is in pixels of the prepared 224 x 224 frame, where
/// the swarm searches.
pub fn candidates() -> Arc<Schema> {
    Arc::new(Schema::new(vec![
        Field::new("run_id", DataType::UInt64, false),
        Field::new("frame", DataType::UInt64, false),
        Field::new("image", DataType::Utf8, false),
        Field::new("camera", DataType::UInt32, false),
        Field::new("iteration", DataType::UInt32, false),
        Field::new("phase", DataType::Utf8, false),
        Field::new("particle", DataType::UInt32, false),
        Field::new("x", DataType::Float32, false),
        Field::new("y", DataType::Float32, false),
        Field::new("theta", DataType::Float32, false),
        Field::new("h", DataType::Float32, false),
        Field::new("w", DataType::Float32, false),
        Field::new("score", DataType::Float32, false),
        Field::new("best_so_far", DataType::Boolean, false),
    ]))
}

/// One row per returned grasp (rank 0 = the swarm's best); a frame that failed has one row
/// with null geometry and its error. Geometry in original image pixels.
pub fn results() -> Arc<Schema> {
    Arc::new(Schema::new(vec![
        Field::new("run_id", DataType::UInt64, false),
        Field::new("frame", DataType::UInt64, false),
        Field::new("image", DataType::Utf8, false),
        Field::new("path", DataType::Utf8, false),
        Field::new("camera", DataType::UInt32, false),
        Field::new("rank", DataType::UInt32, true),
        Field::new("x", DataType::Float64, true),
        Field::new("y", DataType::Float64, true),
        Field::new("theta", DataType::Float64, true),
        Field::new("h", DataType::Float64, true),
        Field::new("w", DataType::Float64, true),
        Field::new("score", DataType::Float32, true),
        Field::new("iterations", DataType::UInt32, false),
        Field::new("evaluations", DataType::UInt32, false),
        Field::new("converged", DataType::Boolean, false),
        Field::new("latency_ms", DataType::Float64, false),
        Field::new("compute_ms", DataType::Float64, false),
        Field::new("top1", DataType::Boolean, true),
        Field::new("topk", DataType::Boolean, true),
        Field::new("top1_iou20", DataType::Boolean, true),
        Field::new("topk_iou20", DataType::Boolean, true),
        Field::new("best_iou", DataType::Float64, true),
        // This grasp's IoU with the labels (the verdict's per-rank value) and the frame's best
        // angle error: with them a frame's verdict reads back whole (a resumed run's report).
        Field::new("iou", DataType::Float64, true),
        Field::new("best_angle_err_deg", DataType::Float64, true),
        Field::new("error", DataType::Utf8, true),
        Field::new("pso_w", DataType::Float64, false),
        Field::new("pso_c1", DataType::Float64, false),
        Field::new("pso_c2", DataType::Float64, false),
        Field::new("swarm_size", DataType::UInt32, false),
    ]))
}
