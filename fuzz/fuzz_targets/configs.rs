//! The TOML configs a user writes: cell (configs/local.toml), detector (configs/grasp.toml) and
//! sweep space (`grasp sweep --space FILE.toml`), and the samplers over any space that parses.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(c) = toml::from_str::<grasp_cell_config::CellConfig>(&text) {
        if c.validate().is_ok() {
            let _ = c.frames_in_flight(c.scorers);
        }
    }
    if let Ok(d) = toml::from_str::<grasp_core::config::DetectorConfig>(&text) {
        let _ = d.center_source(&[]);
    }
    if let Ok(space) = grasp_sweep::Space::from_toml(&text) {
        use grasp_sweep::{Search, Trial, propose};
        let base = grasp_core::pso::PsoConfig::default();
        let mut history = Vec::new();
        for i in 0..6 {
            if let Some(v) = propose(Search::Random, &space, 1, i, &[]) {
                let _ = space.apply(&base, &v);
                history.push(Trial { objective: Some(i as f64 / 6.0), values: v });
            }
        }
        let _ = propose(Search::Tpe, &space, 1, 6, &history);
        if let Ok(Some(n)) = Search::Grid.capacity(&space) {
            let _ = propose(Search::Grid, &space, 1, n.saturating_sub(1), &[]);
        }
    }
});
