//! The TOML configs a user writes: cell (configs/local.toml) and detector (configs/grasp.toml).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(c) = toml::from_str::<grasp_wire::cell::CellConfig>(&text) {
        if c.validate().is_ok() {
            let _ = c.frames_in_flight(c.scorers);
        }
    }
    if let Ok(d) = toml::from_str::<grasp_core::config::DetectorConfig>(&text) {
        let _ = d.center_source(&[]);
    }
});
