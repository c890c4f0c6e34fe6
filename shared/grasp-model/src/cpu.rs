//! What the CPU can do for inference, decided at run time: the machines this runs on change
//! between an AVX2-only AMD EPYC (bf16 emulated, ~10x slower than f32) and an Intel Xeon with
//! AMX-BF16 (bf16 2-3x faster than f32). Every figure the tools print names the CPU.

/// The CPU's model name (`/proc/cpuinfo`), or the architecture where that is unreadable.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| t.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split_once(':')).map(|(_, v)| v.trim().to_string()))
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

/// The f32 peak of `cores` cores from their vector width and clock: 2 FMA pipes x 8 lanes x 2
/// FLOP per cycle with AVX2 (x 16 lanes with AVX-512), at the clock /proc/cpuinfo reports. A
/// ceiling to measure the forward pass against, not a measurement.
pub fn peak_f32_gflops(cores: usize) -> Option<f64> {
    let info = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    let mhz: f64 = info.lines().find(|l| l.starts_with("cpu MHz"))?.split_once(':')?.1.trim().parse().ok()?;
    let lanes = if listed("avx512f") {
        16.0
    } else if listed("avx2") && listed("fma") {
        8.0
    } else {
        return None;
    };
    Some(cores as f64 * mhz * 1e-3 * 2.0 * lanes * 2.0)
}

/// The bf16 units present: `amx-bf16`, `avx512-bf16`, or none.
pub fn native_bf16() -> Option<&'static str> {
    #[cfg(target_arch = "x86_64")]
    {
        // CPUID leaf 7: sub-leaf 0 EDX bit 22 = AMX-BF16, sub-leaf 1 EAX bit 5 = AVX512-BF16.
        let max_leaf = std::arch::x86_64::__cpuid(0).eax;
        if max_leaf < 7 {
            return None;
        }
        let l7 = std::arch::x86_64::__cpuid_count(7, 0);
        let l7s1 = std::arch::x86_64::__cpuid_count(7, 1);
        // The kernel must also let processes use the units: it lists the flag only then.
        if l7.edx & (1 << 22) != 0 && listed("amx_bf16") {
            return Some("amx-bf16");
        }
        if l7s1.eax & (1 << 5) != 0 && listed("avx512_bf16") {
            return Some("avx512-bf16");
        }
        None
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        None
    }
}

/// Whether libtorch's oneDNN convolutions take bf16 tensors here: they need AVX-512 BW, VL and
/// DQ, or AVX-NE-CONVERT (libtorch's `mkldnn_bf16_device_check`), and refuse otherwise, so
/// the fused convolution (`conv_relu.rs`) falls back to eager libtorch. The AVX2-only EPYC
/// has none of them; bf16 there is emulated and never chosen by `auto`.
pub fn onednn_takes_bf16() -> bool {
    listed("avx_ne_convert") || ["avx512bw", "avx512vl", "avx512dq"].iter().all(|f| listed(f))
}

/// Whether the kernel lists `flag` for this CPU in /proc/cpuinfo (read once: the flags do not
/// change while a process runs).
fn listed(flag: &str) -> bool {
    static FLAGS: std::sync::OnceLock<std::collections::HashSet<String>> = std::sync::OnceLock::new();
    FLAGS
        .get_or_init(|| {
            let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
            info.lines().filter(|l| l.starts_with("flags")).flat_map(str::split_whitespace).map(str::to_string).collect()
        })
        .contains(flag)
}
