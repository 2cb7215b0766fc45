//! Control signals: a_i(t) = Σ_j A_ij sin(2π(t/T_ij + θ_ij)), one signal per actuated mode. (The
//! 2D reference sums every mode's sinusoids into one signal shared by all modes; here each mode
//! has its own, so a gait can phase-shift its muscles.)

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// One sinusoid: amplitude (1 = the mode at its strain limit), period in seconds, phase in
/// periods.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sinusoid {
    pub amplitude: f64,
    pub period: f64,
    #[serde(default)]
    pub phase: f64,
}

/// Per actuated mode, the sinusoids its activation sums.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Signal {
    pub modes: Vec<Vec<Sinusoid>>,
}

impl Signal {
    /// One sinusoid per mode.
    pub fn single(sinusoids: Vec<Sinusoid>) -> Self {
        Signal {
            modes: sinusoids.into_iter().map(|s| vec![s]).collect(),
        }
    }

    /// Zero activation for `modes` modes.
    pub fn zero(modes: usize) -> Self {
        Signal {
            modes: vec![Vec::new(); modes],
        }
    }

    pub fn num_modes(&self) -> usize {
        self.modes.len()
    }

    /// Finite amplitudes and phases, positive finite periods; `ctx` names the source (a scene
    /// key or a file).
    pub fn validate(&self, ctx: &str) -> Result<()> {
        for (i, mode) in self.modes.iter().enumerate() {
            for (j, s) in mode.iter().enumerate() {
                let at = format!("{ctx}: mode {i}, sinusoid {j}");
                if !s.amplitude.is_finite() {
                    return Err(Error::param(
                        at,
                        format!("amplitude must be finite, got {}", s.amplitude),
                    ));
                }
                if !(s.period.is_finite() && s.period > 0.0) {
                    return Err(Error::param(
                        at,
                        format!("period must be positive seconds, got {}", s.period),
                    ));
                }
                if !s.phase.is_finite() {
                    return Err(Error::param(
                        at,
                        format!("phase must be finite, got {}", s.phase),
                    ));
                }
            }
        }
        Ok(())
    }

    /// [`Signal::validate`], and one signal for each of `modes` actuated modes (the check every
    /// consumer of a signal makes).
    pub fn check_for(&self, modes: usize) -> Result<()> {
        if self.num_modes() != modes {
            return Err(Error::param(
                "actuation.signal",
                format!("{} signals for {modes} actuated modes", self.num_modes()),
            ));
        }
        self.validate("actuation.signal")
    }

    /// a(t) into `out` (one number per mode).
    pub fn eval_into(&self, t: f64, out: &mut [f64]) {
        for (o, mode) in out.iter_mut().zip(&self.modes) {
            *o = mode
                .iter()
                .map(|s| s.amplitude * (std::f64::consts::TAU * (t / s.period + s.phase)).sin())
                .sum();
        }
    }

    /// Reads a JSON signal file (the format `romflex optimize` writes).
    pub fn read_json(path: &std::path::Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| Error::param(path.display().to_string(), e.to_string()))?;
        let s: Signal = serde_json::from_str(&text).map_err(|e| {
            Error::param(
                path.display().to_string(),
                format!("line {}, column {}: {e}", e.line(), e.column()),
            )
        })?;
        s.validate(&path.display().to_string())?;
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_mode_sums_its_own_sinusoids() {
        let s = Signal {
            modes: vec![
                vec![
                    Sinusoid {
                        amplitude: 2.0,
                        period: 0.5,
                        phase: 0.25,
                    },
                    Sinusoid {
                        amplitude: 1.0,
                        period: 1.0,
                        phase: 0.0,
                    },
                ],
                vec![],
            ],
        };
        let mut a = [0.0; 2];
        s.eval_into(0.125, &mut a);
        let expect =
            2.0 * (std::f64::consts::TAU * 0.5).sin() + (std::f64::consts::TAU * 0.125).sin();
        assert!((a[0] - expect).abs() < 1e-15);
        assert_eq!(a[1], 0.0);
    }

    #[test]
    fn bad_periods_are_named() {
        let s = Signal::single(vec![Sinusoid {
            amplitude: 1.0,
            period: -1.0,
            phase: 0.0,
        }]);
        let e = s.validate("actuation.signal").unwrap_err().to_string();
        assert!(e.contains("mode 0") && e.contains("period"), "{e}");
    }
}
