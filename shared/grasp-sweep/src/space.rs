//! What a sweep may vary: seven PSO settings, each a continuous range (`0.4:0.9`) or a list of
//! choices (`1.0,1.5,2.0`), from flags or from a space file (`--space FILE.toml`).

use grasp_core::pso::PsoConfig;
use std::collections::BTreeMap;

/// A detector setting a sweep can vary. The order is the column order of trials.parquet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Param {
    W,
    C1,
    C2,
    SwarmSize,
    Iterations,
    Prob,
    InitThreshold,
}

impl Param {
    /// A value of this setting as tables show it: whole numbers for integer settings, else up
    /// to 4 decimals without trailing zeros.
    pub fn format(self, v: f64) -> String {
        if self.integer() { format!("{v:.0}") } else { format!("{v:.4}").trim_end_matches('0').trim_end_matches('.').to_string() }
    }

    pub const ALL: [Param; 7] = [Param::W, Param::C1, Param::C2, Param::SwarmSize, Param::Iterations, Param::Prob, Param::InitThreshold];

    /// The name in flags (with `-` for `_`), space files and trials.parquet columns.
    pub fn name(self) -> &'static str {
        match self {
            Param::W => "w",
            Param::C1 => "c1",
            Param::C2 => "c2",
            Param::SwarmSize => "swarm_size",
            Param::Iterations => "iterations",
            Param::Prob => "prob",
            Param::InitThreshold => "init_threshold",
        }
    }

    pub fn from_name(s: &str) -> Option<Param> {
        let s = s.replace('-', "_");
        Param::ALL.into_iter().find(|p| p.name() == s).or(match s.as_str() {
            "max_iter" => Some(Param::Iterations),
            "prob_threshold" => Some(Param::Prob),
            _ => None,
        })
    }

    /// Whole numbers only (sampled values are rounded).
    pub fn integer(self) -> bool {
        matches!(self, Param::SwarmSize | Param::Iterations)
    }

    /// The smallest and largest value the detector accepts.
    fn bounds(self) -> (f64, f64) {
        match self {
            Param::W => (-2.0, 2.0),
            Param::C1 | Param::C2 => (0.0, 10.0),
            Param::SwarmSize => (1.0, 4096.0),
            Param::Iterations => (0.0, 1000.0),
            Param::Prob => (0.0, 2.0),
            Param::InitThreshold => (0.0, 1.0),
        }
    }

    pub fn get(self, p: &PsoConfig) -> f64 {
        match self {
            Param::W => p.w,
            Param::C1 => p.c1,
            Param::C2 => p.c2,
            Param::SwarmSize => p.swarm_size as f64,
            Param::Iterations => p.max_iter as f64,
            Param::Prob => f64::from(p.prob_threshold),
            Param::InitThreshold => f64::from(p.init_threshold),
        }
    }

    pub fn set(self, p: &mut PsoConfig, v: f64) {
        match self {
            Param::W => p.w = v,
            Param::C1 => p.c1 = v,
            Param::C2 => p.c2 = v,
            Param::SwarmSize => p.swarm_size = v.round() as usize,
            Param::Iterations => p.max_iter = v.round() as usize,
            Param::Prob => p.prob_threshold = v as f32,
            Param::InitThreshold => p.init_threshold = v as f32,
        }
    }
}

/// The values one setting may take.
#[derive(Debug, Clone, PartialEq)]
pub enum Domain {
    /// Any value in `[lo, hi]` (whole numbers for integer settings).
    Range { lo: f64, hi: f64 },
    /// One of these values.
    Choices(Vec<f64>),
}

impl Domain {
    /// `lo:hi`, `a,b,c` or a single value.
    pub fn parse(param: Param, text: &str) -> Result<Domain, String> {
        let num = |s: &str| s.trim().parse::<f64>().map_err(|_| format!("{}: {s:?} is not a number", param.name()));
        let d = match text.split_once(':') {
            Some((lo, hi)) => Domain::Range { lo: num(lo)?, hi: num(hi)? },
            None => Domain::Choices(text.split(',').map(num).collect::<Result<_, _>>()?),
        };
        d.check(param)?;
        Ok(d)
    }

    fn check(&self, param: Param) -> Result<(), String> {
        let (min, max) = param.bounds();
        let name = param.name();
        let fits = |v: f64| v.is_finite() && (min..=max).contains(&v) && (!param.integer() || v.fract() == 0.0);
        let what = if param.integer() { "whole numbers" } else { "numbers" };
        match self {
            Domain::Range { lo, hi } if !(fits(*lo) && fits(*hi)) => Err(format!("{name}: range {lo}:{hi} must be {what} within {min}..{max}")),
            Domain::Range { lo, hi } if lo > hi => Err(format!("{name}: range {lo}:{hi} is empty (low end above high end)")),
            Domain::Choices(v) if v.is_empty() => Err(format!("{name}: no values")),
            Domain::Choices(v) => match v.iter().find(|&&x| !fits(x)) {
                Some(x) => Err(format!("{name}: {x} is outside {min}..{max} or not one of the {what} it takes")),
                None => Ok(()),
            },
            Domain::Range { .. } => Ok(()),
        }
    }

    /// Text as the flags take it.
    pub fn describe(&self) -> String {
        match self {
            Domain::Range { lo, hi } => format!("{lo}:{hi}"),
            Domain::Choices(v) => v.iter().map(f64::to_string).collect::<Vec<_>>().join(","),
        }
    }
}

/// The settings a sweep varies, in [`Param`] order; the others keep the base config's values.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Space {
    pub dims: Vec<(Param, Domain)>,
}

impl Space {
    /// Sets (or replaces) one setting's domain.
    pub fn set(&mut self, p: Param, d: Domain) {
        self.dims.retain(|(q, _)| *q != p);
        self.dims.push((p, d));
        self.dims.sort_by_key(|(q, _)| *q);
    }

    pub fn domain(&self, p: Param) -> Option<&Domain> {
        self.dims.iter().find(|(q, _)| *q == p).map(|(_, d)| d)
    }

    /// A space file: one key per setting, each a range string (`"0.4:0.9"`), a list of values or
    /// one value. Errors name the line.
    pub fn from_toml(text: &str) -> Result<Space, String> {
        let table: BTreeMap<String, toml::Spanned<toml::Value>> = toml::from_str(text).map_err(|e| e.to_string())?;
        let mut space = Space::default();
        for (key, v) in table {
            let line = text[..v.span().start.min(text.len())].matches('\n').count() + 1;
            let at = |e: String| format!("line {line}: {e}");
            let p =
                Param::from_name(&key).ok_or_else(|| at(format!("unknown setting {key:?} (known: {})", Param::ALL.map(Param::name).join(", "))))?;
            let d = match v.get_ref() {
                toml::Value::String(s) => Domain::parse(p, s).map_err(at)?,
                toml::Value::Array(a) => {
                    let vals =
                        a.iter().map(|x| toml_num(x).ok_or_else(|| at(format!("{key}: every value must be a number")))).collect::<Result<_, _>>()?;
                    let d = Domain::Choices(vals);
                    d.check(p).map_err(at)?;
                    d
                }
                x => {
                    let d = Domain::Choices(vec![toml_num(x).ok_or_else(|| at(format!("{key}: expected \"lo:hi\", a list or a number")))?]);
                    d.check(p).map_err(at)?;
                    d
                }
            };
            space.set(p, d);
        }
        Ok(space)
    }

    /// The base detector with one trial's values put in (`values` in `dims` order).
    pub fn apply(&self, base: &PsoConfig, values: &[f64]) -> PsoConfig {
        let mut p = base.clone();
        for ((param, _), &v) in self.dims.iter().zip(values) {
            param.set(&mut p, v);
        }
        p
    }
}

fn toml_num(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(f) => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_choices_and_single_values_parse() {
        assert_eq!(Domain::parse(Param::W, "0.4:0.9"), Ok(Domain::Range { lo: 0.4, hi: 0.9 }));
        assert_eq!(Domain::parse(Param::C2, "1.0,1.5,2"), Ok(Domain::Choices(vec![1.0, 1.5, 2.0])));
        assert_eq!(Domain::parse(Param::SwarmSize, "32"), Ok(Domain::Choices(vec![32.0])));
        assert!(Domain::parse(Param::SwarmSize, "12.5").unwrap_err().contains("whole numbers"));
        assert!(Domain::parse(Param::W, "0.9:0.4").unwrap_err().contains("empty"));
        assert!(Domain::parse(Param::C1, "a:2").unwrap_err().contains("\"a\" is not a number"));
        assert!(Domain::parse(Param::InitThreshold, "1.5").is_err());
    }

    #[test]
    fn space_files_name_the_line_of_a_bad_key() {
        let s = Space::from_toml("w = \"0.4:0.9\"\nc2 = [1.0, 1.5]\nswarm_size = 32\n").unwrap();
        assert_eq!(s.dims.len(), 3);
        assert_eq!(s.domain(Param::C2), Some(&Domain::Choices(vec![1.0, 1.5])));
        let e = Space::from_toml("w = \"0.4:0.9\"\n\nc3 = 1.0\n").unwrap_err();
        assert!(e.contains("line 3") && e.contains("c3"), "{e}");
        let e = Space::from_toml("iterations = \"5:2\"\n").unwrap_err();
        assert!(e.contains("line 1") && e.contains("empty"), "{e}");
    }

    #[test]
    fn apply_sets_only_the_varied_settings() {
        let mut s = Space::default();
        s.set(Param::SwarmSize, Domain::Choices(vec![24.0]));
        s.set(Param::W, Domain::Range { lo: 0.4, hi: 0.9 });
        let base = PsoConfig::default();
        let p = s.apply(&base, &[0.5, 24.0]);
        assert_eq!((p.w, p.swarm_size, p.c1), (0.5, 24, base.c1));
    }
}
