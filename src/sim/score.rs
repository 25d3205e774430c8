//! Return statistics and the D4RL normalised score
//! `100 · (R − R_random) / (R_expert − R_random)`, with D4RL's reference
//! returns (DESIGN.md 2.5), the numbers offline-RL papers report against.

use serde::Serialize;

/// D4RL's reference returns for one environment family.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Reference {
    /// The family the numbers belong to (`hopper`).
    pub family: &'static str,
    pub random: f64,
    pub expert: f64,
}

/// D4RL's `REF_MIN_SCORE` / `REF_MAX_SCORE` for the MuJoCo locomotion tasks.
pub const REFERENCES: [Reference; 4] = [
    Reference {
        family: "halfcheetah",
        random: -280.178953,
        expert: 12135.0,
    },
    Reference {
        family: "hopper",
        random: -20.272305,
        expert: 3234.3,
    },
    Reference {
        family: "walker2d",
        random: 1.629008,
        expert: 4592.3,
    },
    Reference {
        family: "ant",
        random: -325.6,
        expert: 3879.7,
    },
];

/// The reference returns for an environment id (`Hopper-v5` → hopper): the
/// lowercase name before the version suffix. D4RL's numbers were measured
/// on the v2 tasks; v5 has the same rewards, health checks and time limit
/// for these four, which is why offline-RL papers apply them to v5.
pub fn reference(env: &str) -> Option<Reference> {
    let family = env.split('-').next().unwrap_or(env).to_ascii_lowercase();
    REFERENCES.into_iter().find(|r| r.family == family)
}

impl Reference {
    /// The normalised score of a return.
    pub fn normalize(&self, ret: f64) -> f64 {
        100.0 * (ret - self.random) / (self.expert - self.random)
    }
}

/// Mean, standard deviation (population, ddof = 0, as `np.std` and the
/// D4RL/CORL evaluation scripts compute it), min and max of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stats {
    pub mean: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
}

impl Stats {
    /// `None` for an empty sample. Sums run in sample order, so the result
    /// is a function of the values and their order only.
    pub fn of(values: &[f64]) -> Option<Stats> {
        if values.is_empty() {
            return None;
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
        Some(Stats {
            mean,
            std: var.sqrt(),
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn references_match_design_and_d4rl() {
        let r = reference("Hopper-v5").unwrap();
        assert_eq!((r.random, r.expert), (-20.272305, 3234.3));
        assert_eq!(reference("HalfCheetah-v5").unwrap().family, "halfcheetah");
        assert_eq!(reference("Walker2d-v5").unwrap().random, 1.629008);
        assert_eq!(reference("Ant-v5").unwrap().expert, 3879.7);
        assert_eq!(reference("Pendulum-v1"), None);
        assert_eq!(r.normalize(r.random), 0.0);
        assert_eq!(r.normalize(r.expert), 100.0);
        let mid = (r.random + r.expert) / 2.0;
        assert!((r.normalize(mid) - 50.0).abs() < 1e-12);
    }

    #[test]
    fn stats_are_numpy_population_statistics() {
        let s = Stats::of(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(s.mean, 2.5);
        assert_eq!(s.std, 1.25f64.sqrt());
        assert_eq!((s.min, s.max), (1.0, 4.0));
        let one = Stats::of(&[-7.5]).unwrap();
        assert_eq!(
            (one.mean, one.std, one.min, one.max),
            (-7.5, 0.0, -7.5, -7.5)
        );
        assert_eq!(Stats::of(&[]), None);
    }
}
