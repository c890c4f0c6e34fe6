//! glibc's allocator, set for a process that handles one camera frame after another.
//!
//! A frame's buffers (a decoded 640x480 PNG, its depth map, a pass's tensors) are 0.3-3 MB:
//! above glibc's default mmap threshold, and freed long before the next frame's arrive. glibc
//! hands such blocks back to the kernel, so every frame paid for fresh pages: page faults,
//! the kernel zeroing them, and the unmapping. In camera-ingest that was a third of its CPU
//! (`scripts/cell_profile.sh`). Keeping large blocks in the heap and the heap untrimmed lets
//! the next frame reuse the same pages. The price is that a process keeps its peak heap, a
//! few frames' worth.

/// Blocks up to this size come from the heap (glibc's ceiling for the threshold on 64-bit).
const MMAP_THRESHOLD: i32 = 32 << 20;
/// Free memory at the top of the heap is returned to the kernel only above this.
const TRIM_THRESHOLD: i32 = 512 << 20;

/// Applies the settings above to this process; a no-op where the C library is not glibc.
/// Call it first in `main`, before threads start. `MALLOC_MMAP_THRESHOLD_` and
/// `MALLOC_TRIM_THRESHOLD_` in the environment still win, for experiments.
pub fn keep_frame_buffers() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let set = |env: &str, param, value| {
            if std::env::var_os(env).is_none() {
                // SAFETY: mallopt only changes the allocator's parameters; it is called before
                // this process starts other threads.
                unsafe { libc::mallopt(param, value) };
            }
        };
        set("MALLOC_MMAP_THRESHOLD_", libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
        set("MALLOC_TRIM_THRESHOLD_", libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD);
    }
}

#[cfg(all(test, target_os = "linux", target_env = "gnu"))]
mod tests {
    /// Bytes this process holds in blocks glibc mapped on their own (`hblkhd`).
    fn mapped_block_bytes() -> usize {
        // SAFETY: mallinfo2 only reads the allocator's counters.
        unsafe { libc::mallinfo2() }.hblkhd
    }

    #[test]
    fn a_frame_sized_block_comes_from_the_heap_not_from_a_fresh_mapping() {
        super::keep_frame_buffers();
        let before = mapped_block_bytes();
        // A 640x480 float depth map, the largest buffer a frame brings.
        let depth = vec![1u8; 640 * 480 * 4];
        let during = mapped_block_bytes();
        drop(std::hint::black_box(depth));
        assert_eq!(during, before, "a 1.2 MB block was mapped on its own: every frame would fault in fresh pages");
    }
}
