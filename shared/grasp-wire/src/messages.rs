//! The `#[repr(C)]` headers of every message. Payload sections are listed beside each header.
//! A header's type name carries a version, and every message carries its tag: a receiver drops
//! (and counts) messages of another layout instead of misreading them. Layouts have no implicit
//! padding (explicit `reserved` fields, zero on send) and their sizes are asserted at compile
//! time, so a header means the same bytes to every build and over any transport.

/// `grasp run` -> camera-ingest, preprocess, swarm-orchestrator. Payload: the [`crate::job::JobSpec`]
/// as JSON (control plane: once per run).
#[derive(Debug, Clone, Copy, Default)]
#[repr(C)]
pub struct JobHeader {
    pub run: u64,
}

/// What a frame or prepared frame carries.
pub mod frame_status {
    /// A decoded image.
    pub const OK: u32 = 0;
    /// The source could not be read or decoded; the ERROR section says why.
    pub const UNREADABLE: u32 = 1;
    /// No more frames in this run; `seq` is the number of frames sent.
    pub const END: u32 = 2;
}

/// camera-ingest -> preprocess. Sections: [`FrameHeader::IMAGE`] (RGB8 rows), `BACKGROUND` (RGB8, same
/// size; empty when the frame has none or preprocess already has it, see `background_key`), `LABELS` (positive rectangles, 8 f64 each), `SOURCE_ID`, `SOURCE_PATH`,
/// `ERROR` (UTF-8), `DEPTH` (f32 LE metres, same size; empty unless the job's model reads depth).
#[derive(Debug, Clone, Copy, Default)]
#[repr(C)]
pub struct FrameHeader {
    pub run: u64,
    /// 0-based position of the frame in its run.
    pub seq: u64,
    /// Time the frame has spent in the cell so far, ns: the sum of what each stage that held
    /// it measured on its own monotonic clock. No wall clocks are compared across hosts (time on
    /// the wire between hosts is not in it).
    pub age_ns: u64,
    pub camera: u32,
    pub status: u32,
    pub width: u32,
    pub height: u32,
    pub sections: [u32; 7],
    /// END only: frames this camera dropped in live mode (a newer frame replaced them).
    pub dropped: u32,
    /// The frame's background, by a key unique within its (run, camera); 0: none. A Cornell
    /// folder has a few backgrounds for many images, so its bytes (0.9 MB of a 3 MB frame) travel
    /// only with the first frame of the run that uses it, and preprocess keeps them until the
    /// camera's END.
    pub background_key: u64,
}

impl FrameHeader {
    pub const IMAGE: usize = 0;
    pub const BACKGROUND: usize = 1;
    pub const LABELS: usize = 2;
    pub const SOURCE_ID: usize = 3;
    pub const SOURCE_PATH: usize = 4;
    pub const ERROR: usize = 5;
    pub const DEPTH: usize = 6;
}

/// preprocess -> swarm-orchestrator. Sections: `IMAGE` (the prepared 224x224 RGB8 frame),
/// `LABELS` (original pixels, 8 f64 each), `SOURCE_ID`, `SOURCE_PATH`, `ERROR`.
#[derive(Debug, Clone, Copy, Default)]
#[repr(C)]
pub struct PreparedHeader {
    pub run: u64,
    pub seq: u64,
    /// As [`FrameHeader::age_ns`], up to the moment preprocess sent it.
    pub age_ns: u64,
    pub camera: u32,
    pub status: u32,
    pub width: u32,
    pub height: u32,
    /// Crop transform: original = origin + frame / scale.
    pub origin: [f64; 2],
    pub scale: f64,
    /// Swarm prior: centre x, y, radius, size, frame width, frame height.
    pub prior: [f64; 6],
    /// Preprocessing time, ns.
    pub prep_ns: u64,
    pub sections: [u32; 5],
    /// END only: the camera's dropped frames, passed on.
    pub dropped: u32,
}

impl PreparedHeader {
    pub const IMAGE: usize = 0;
    pub const LABELS: usize = 1;
    pub const SOURCE_ID: usize = 2;
    pub const SOURCE_PATH: usize = 3;
    pub const ERROR: usize = 4;
}

/// What a work message asks of a scorer.
pub mod work_kind {
    /// Cache this prepared frame (payload: RGB8 `width` x `height`) under `frame`.
    pub const FRAME: u32 = 0;
    /// Score `n` particles (payload: 5 f64 each, x y theta h w) of the cached `frame`.
    pub const BATCH: u32 = 1;
    /// Drop the cached `frame`: its swarm is done.
    pub const FORGET: u32 = 2;
}

/// swarm-orchestrator -> one cnn-scorer (each scorer has its own work topic).
#[derive(Debug, Clone, Copy, Default)]
#[repr(C)]
pub struct WorkHeader {
    pub kind: u32,
    pub n: u32,
    pub run: u64,
    /// Frame key within the run (the frame's `seq`).
    pub frame: u64,
    /// Unique per dispatch within the orchestrator; the reply carries it back.
    pub batch: u64,
    pub width: u32,
    pub height: u32,
}

pub mod score_status {
    pub const OK: u32 = 0;
    /// The scorer has no cached frame for this batch (it joined late or restarted).
    pub const UNKNOWN_FRAME: u32 = 1;
    /// The batch was malformed; never retried.
    pub const REJECTED: u32 = 2;
}

/// one cnn-scorer -> swarm-orchestrator. Payload: `n` f32 scores (graspable probability).
#[derive(Debug, Clone, Copy, Default)]
#[repr(C)]
pub struct ScoresHeader {
    pub status: u32,
    pub n: u32,
    pub run: u64,
    pub frame: u64,
    pub batch: u64,
    /// Fingerprint of the checkpoint that scored the batch.
    pub model: u64,
    /// Patch cutting + forward pass for this batch (its share of a merged pass), ns.
    pub busy_ns: u64,
}

pub mod result_kind {
    /// One frame's outcome; payload: [`grasp_core::outcome::FrameOutcome`] as JSON.
    pub const FRAME: u32 = 0;
    /// The run is finished; payload: [`grasp_core::outcome::RunSummary`] as JSON.
    pub const DONE: u32 = 1;
}

/// swarm-orchestrator -> whoever follows the run (`grasp run`).
#[derive(Debug, Clone, Copy, Default)]
#[repr(C)]
pub struct ResultHeader {
    pub kind: u32,
    /// The frame's camera (FRAME results).
    pub camera: u32,
    pub run: u64,
    pub seq: u64,
}

/// swarm-orchestrator -> `grasp status`, once a second. Payload: [`crate::status::CellStatus`]
/// as JSON.
#[derive(Debug, Clone, Copy, Default)]
#[repr(C)]
pub struct StatusHeader {
    /// Counts up from 1 per orchestrator start.
    pub seq: u64,
}

// Sizes with no implicit padding: the sum of the fields, a multiple of their alignment.
const _: () = assert!(size_of::<JobHeader>() == 8);
const _: () = assert!(size_of::<FrameHeader>() == 3 * 8 + 4 * 4 + 7 * 4 + 4 + 8);
const _: () = assert!(size_of::<PreparedHeader>() == 3 * 8 + 4 * 4 + 2 * 8 + 8 + 6 * 8 + 8 + 5 * 4 + 4);
const _: () = assert!(size_of::<WorkHeader>() == 4 + 4 + 3 * 8 + 4 + 4);
const _: () = assert!(size_of::<ScoresHeader>() == 4 + 4 + 5 * 8);
const _: () = assert!(size_of::<ResultHeader>() == 4 + 4 + 2 * 8);
const _: () = assert!(size_of::<StatusHeader>() == 8);

crate::wire_header!(JobHeader, "grasp.JobHeader.v1");
crate::wire_header!(FrameHeader, "grasp.FrameHeader.v4");
crate::wire_header!(PreparedHeader, "grasp.PreparedHeader.v3");
crate::wire_header!(WorkHeader, "grasp.WorkHeader.v1");
crate::wire_header!(ScoresHeader, "grasp.ScoresHeader.v1");
crate::wire_header!(ResultHeader, "grasp.ResultHeader.v3");
crate::wire_header!(StatusHeader, "grasp.StatusHeader.v1");
