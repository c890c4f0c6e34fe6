//! How trials are ranked, and which of them no other trial beats on both speed and accuracy.

/// The accuracy a sweep maximises.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Metric {
    Top1,
    Topk,
}

impl std::fmt::Display for Metric {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Metric::Top1 => "top1",
            Metric::Topk => "topk",
        })
    }
}

impl std::str::FromStr for Metric {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.replace('-', "").as_str() {
            "top1" => Ok(Metric::Top1),
            "topk" => Ok(Metric::Topk),
            _ => Err(format!("unknown objective {s:?} (expected top1 or topk)")),
        }
    }
}

/// A metric, optionally under a ms-per-image budget.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Objective {
    pub metric: Metric,
    pub budget_ms: Option<f64>,
}

impl Objective {
    /// Higher is better. A trial over the budget ranks below every trial within it (its
    /// accuracy minus one), so the search still learns from it but never prefers it.
    pub fn value(&self, top1: f64, topk: f64, ms_per_image: Option<f64>) -> f64 {
        let acc = match self.metric {
            Metric::Top1 => top1,
            Metric::Topk => topk,
        };
        match (self.budget_ms, ms_per_image) {
            (Some(b), Some(ms)) if ms > b => acc - 1.0,
            (Some(_), None) => acc - 1.0,
            _ => acc,
        }
    }
}

/// For each (ms, accuracy) point: whether no other point is at least as fast and at least as
/// accurate while strictly better in one of the two.
pub fn pareto_front(points: &[(f64, f64)]) -> Vec<bool> {
    points.iter().map(|&(ms, acc)| !points.iter().any(|&(m, a)| m <= ms && a >= acc && (m < ms || a > acc))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn budget_ranks_slow_trials_last() {
        let o = Objective { metric: Metric::Top1, budget_ms: Some(50.0) };
        assert!(o.value(0.6, 0.9, Some(40.0)) > o.value(0.9, 0.9, Some(60.0)));
        assert_eq!(Objective { metric: Metric::Topk, budget_ms: None }.value(0.6, 0.9, None), 0.9);
        assert_eq!("top-k".parse::<Metric>(), Ok(Metric::Topk));
    }

    #[test]
    fn pareto_front_keeps_the_undominated() {
        let pts = [(10.0, 0.5), (20.0, 0.7), (15.0, 0.4), (20.0, 0.6), (30.0, 0.7)];
        assert_eq!(pareto_front(&pts), vec![true, true, false, false, false]);
    }
}
