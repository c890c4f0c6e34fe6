//! What a sweep is: its search, space, base detector, objective and dataset (recorded in
//! SWEEP_DIR/sweep.json, so that a repeated command can tell it continues the same search),
//! the rows of trials.parquet it starts, and its table.

use anyhow::{Context, Result, bail};
use grasp_core::config::DetectorConfig;
use grasp_store::trials::{PLAN_FILE, RUNNING, TrialRow};
use grasp_sweep::{Objective, Search, Space};
use std::path::{Path, PathBuf};

/// What a sweep searches: a repeated command must describe the same one.
pub struct SweepPlan {
    pub search: Search,
    pub space: Space,
    pub base: DetectorConfig,
    pub objective: Objective,
    pub dataset: String,
}

impl SweepPlan {
    fn to_json(&self) -> serde_json::Value {
        let space: serde_json::Map<String, serde_json::Value> =
            self.space.dims.iter().map(|(p, d)| (p.name().to_string(), serde_json::Value::String(d.describe()))).collect();
        serde_json::json!({
            "search": self.search.to_string(),
            "space": space,
            "objective": self.objective.metric.to_string(),
            "budget_ms": self.objective.budget_ms,
            "dataset": self.dataset,
            "base_detector": self.base,
        })
    }

    /// Writes sweep.json in a new sweep directory, or checks that an existing one describes
    /// this sweep (its trials would not be comparable otherwise).
    pub fn check_or_record(&self, out: &Path) -> Result<()> {
        let path = out.join(PLAN_FILE);
        let now = self.to_json();
        if path.is_file() {
            let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
            let then: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{} is not a sweep definition", path.display()))?;
            if then != now {
                let differs: Vec<&str> = ["search", "space", "objective", "budget_ms", "dataset", "base_detector"]
                    .into_iter()
                    .filter(|k| then.get(k) != now.get(k))
                    .collect();
                bail!(
                    "{} holds another sweep ({} differ{}); repeat its command with only --trials changed, or give a new --out",
                    out.display(),
                    differs.join(", "),
                    if differs.len() == 1 { "s" } else { "" }
                );
            }
            return Ok(());
        }
        grasp_store::writer::write_json(out, PLAN_FILE, &now)?;
        Ok(())
    }

    /// A row's values of the varied settings, in the space's order.
    pub fn values_of(&self, r: &TrialRow) -> Vec<f64> {
        self.space.dims.iter().map(|(p, _)| r.value(*p)).collect()
    }

    pub fn detector(&self, values: &[f64]) -> DetectorConfig {
        DetectorConfig { pso: self.space.apply(&self.base.pso, values), ..self.base.clone() }
    }

    /// The row of a trial that starts now.
    pub fn running_row(&self, trial: u32, values: &[f64], out: &Path) -> TrialRow {
        let p = self.detector(values).pso;
        TrialRow {
            trial,
            state: RUNNING.into(),
            w: p.w,
            c1: p.c1,
            c2: p.c2,
            swarm_size: p.swarm_size as u32,
            iterations: p.max_iter as u32,
            prob: f64::from(p.prob_threshold),
            init_threshold: f64::from(p.init_threshold),
            seed: self.base.seed,
            accuracy_top1: None,
            accuracy_topk: None,
            ms_per_image_mean: None,
            images_per_second: None,
            evaluations_per_image_mean: None,
            objective: None,
            duration_s: None,
            run_dir: trial_dir(out, trial).display().to_string(),
            error: None,
        }
    }
}

/// The varied settings of one trial, as `name=value` pairs.
pub fn describe(plan: &SweepPlan, values: &[f64]) -> String {
    plan.space.dims.iter().zip(values).map(|((p, _), v)| format!("{}={}", p.name(), p.format(*v))).collect::<Vec<_>>().join(" ")
}

/// The trials as a table, best objective first; columns for the varied settings only.
pub fn table(plan: &SweepPlan, rows: &[TrialRow]) -> String {
    let mut order: Vec<&TrialRow> = rows.iter().collect();
    order.sort_by(|a, b| b.objective.unwrap_or(f64::MIN).total_cmp(&a.objective.unwrap_or(f64::MIN)));
    let mut s = format!("{:>5} {:>9}", "trial", "state");
    for (p, _) in &plan.space.dims {
        s += &format!(" {:>14}", p.name());
    }
    s += &format!(" {:>7} {:>7} {:>8} {:>7}\n", "top-1", "top-k", "ms/img", "evals");
    let pct = |v: Option<f64>| v.map_or("-".into(), |x| format!("{:.1}%", 100.0 * x));
    let num = |v: Option<f64>, d: usize| v.map_or("-".into(), |x| format!("{x:.d$}"));
    for r in order {
        s += &format!("{:>5} {:>9}", r.trial, r.state);
        for (v, (p, _)) in plan.values_of(r).iter().zip(&plan.space.dims) {
            s += &format!(" {:>14}", p.format(*v));
        }
        s += &format!(
            " {:>7} {:>7} {:>8} {:>7}\n",
            pct(r.accuracy_top1),
            pct(r.accuracy_topk),
            num(r.ms_per_image_mean, 1),
            num(r.evaluations_per_image_mean, 0)
        );
    }
    s
}

/// Where trial `i` runs.
pub fn trial_dir(out: &Path, i: u32) -> PathBuf {
    out.join("trials").join(format!("trial={i:04}"))
}
