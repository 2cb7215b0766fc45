//! CMA-ES over gaits. A gait is, per actuated mode, one sinusoid: amplitude in [0, 1] (1 = the
//! mode's strain limit), period in the scene's range, phase in [0, 1) periods. CMA-ES searches
//! the unit box (each parameter normalized to [0, 1], clipped), starting from its centre with
//! σ = 0.25 (a quarter of the box, the usual choice), and maximizes [`Rollout::objective`].
//! The `cmaes` crate does the search; a fixed seed makes a run reproducible (the reference's
//! seed 0 means "from the clock"; here every seed, 0 included, is a seed).

use super::{Rollout, Walker};
use crate::actuation::{Signal, Sinusoid};
use crate::error::{Error, Result};
use cmaes::{CMAESOptions, DVector, Mode};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// The search box of a gait.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaitSpace {
    pub modes: usize,
    /// Periods searched, seconds (min ≤ max).
    pub period: [f64; 2],
}

impl GaitSpace {
    pub fn dim(&self) -> usize {
        3 * self.modes
    }

    /// The signal of a point of the unit box (clipped into it).
    pub fn signal(&self, x: &[f64]) -> Signal {
        let c = |v: f64| v.clamp(0.0, 1.0);
        let [lo, hi] = self.period;
        Signal::single(
            x.chunks(3)
                .map(|p| Sinusoid {
                    amplitude: c(p[0]),
                    period: lo + c(p[1]) * (hi - lo),
                    phase: c(p[2]),
                })
                .collect(),
        )
    }
}

#[derive(Debug, Clone)]
pub struct OptimizeOptions {
    pub generations: usize,
    pub population: usize,
    pub seed: u64,
    pub sigma: f64,
}

/// One generation's outcome.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GenerationRecord {
    pub generation: usize,
    /// The best objective of this generation and of the run so far.
    pub best: f64,
    pub best_so_far: f64,
    /// Rollouts that failed (a solver error), scored below any real one.
    pub failed: usize,
    pub seconds: f64,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct OptimizeReport {
    pub generations: Vec<GenerationRecord>,
    pub best_signal: Signal,
    pub best_objective: f64,
    pub evaluations: usize,
    pub seconds: f64,
}

/// Objective of a failed rollout: below any a real rollout can score (|travel| ≪ 1e6 m).
const FAILED: f64 = -1e6;

/// The best point CMA-ES found, and every generation's record.
pub struct Maximum {
    pub point: Vec<f64>,
    pub value: f64,
    pub generations: Vec<GenerationRecord>,
    pub evaluations: usize,
}

/// Maximizes `f` over R^dim by CMA-ES from `start` (one generation's evaluations in parallel on
/// the rayon pool, in a fixed order, so the run depends only on the seed); `f` returns None for
/// a failed evaluation. `each` sees every record and the best point so far and may stop the
/// run with an error.
pub fn maximize(
    f: impl Fn(&[f64]) -> Option<f64> + Sync,
    start: Vec<f64>,
    opts: &OptimizeOptions,
    mut each: impl FnMut(&GenerationRecord, &[f64]) -> Result<()>,
) -> Result<Maximum> {
    if opts.generations == 0 || opts.population < 2 {
        return Err(Error::param(
            "optimize",
            "needs ≥ 1 generation and a population of ≥ 2",
        ));
    }
    if !(opts.sigma.is_finite() && opts.sigma > 0.0) {
        return Err(Error::param("optimize.sigma", "must be positive"));
    }
    let failures = AtomicUsize::new(0);
    let objective = |x: &DVector<f64>| -> f64 {
        match f(x.as_slice()) {
            Some(v) if v.is_finite() => v,
            _ => {
                failures.fetch_add(1, Ordering::Relaxed);
                FAILED
            }
        }
    };
    let mut state = CMAESOptions::new(start.clone(), opts.sigma)
        .mode(Mode::Maximize)
        .population_size(opts.population)
        .max_generations(opts.generations)
        .seed(opts.seed)
        .build(&objective)
        .map_err(|e| Error::param("optimize", format!("{e:?}")))?;
    let mut generations = Vec::with_capacity(opts.generations);
    let mut best = (f64::NEG_INFINITY, start);
    for g in 0..opts.generations {
        let tg = Instant::now();
        failures.store(0, Ordering::Relaxed);
        let done = state.next_parallel();
        let current = state
            .current_best_individual()
            .map(|i| i.value)
            .unwrap_or(f64::NEG_INFINITY);
        if let Some(o) = state.overall_best_individual()
            && o.value > best.0
        {
            best = (o.value, o.point.as_slice().to_vec());
        }
        let record = GenerationRecord {
            generation: g,
            best: current,
            best_so_far: best.0,
            failed: failures.load(Ordering::Relaxed),
            seconds: tg.elapsed().as_secs_f64(),
        };
        each(&record, &best.1)?;
        generations.push(record);
        if done.is_some() {
            break;
        }
    }
    Ok(Maximum {
        point: best.1,
        value: best.0,
        generations,
        evaluations: state.function_evals(),
    })
}

/// Searches the gait that maximizes the walker's objective (see the module notes).
pub fn optimize(
    walker: &Walker,
    space: &GaitSpace,
    opts: &OptimizeOptions,
    mut each: impl FnMut(&GenerationRecord, &Signal) -> Result<()>,
) -> Result<OptimizeReport> {
    if space.modes != walker.num_modes() {
        return Err(Error::param(
            "gait",
            format!(
                "{} modes in the search, {} actuated",
                space.modes,
                walker.num_modes()
            ),
        ));
    }
    let t0 = Instant::now();
    let max = maximize(
        |x| {
            walker
                .rollout(&space.signal(x))
                .ok()
                .map(|r: Rollout| r.objective)
        },
        vec![0.5; space.dim()],
        opts,
        |rec, x| each(rec, &space.signal(x)),
    )?;
    Ok(OptimizeReport {
        evaluations: max.evaluations,
        generations: max.generations,
        best_signal: space.signal(&max.point),
        best_objective: max.value,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts(generations: usize, population: usize, sigma: f64) -> OptimizeOptions {
        OptimizeOptions {
            generations,
            population,
            seed: 3,
            sigma,
        }
    }

    #[test]
    fn cma_es_finds_a_shifted_sphere_and_rosenbrock_minimum_reproducibly() {
        let shift = [1.5, -0.5, 2.0, 0.25, -1.0];
        let sphere = |x: &[f64]| {
            Some(
                -x.iter()
                    .zip(&shift)
                    .map(|(a, b)| (a - b).powi(2))
                    .sum::<f64>(),
            )
        };
        let m = maximize(sphere, vec![0.0; 5], &opts(300, 12, 1.0), |_, _| Ok(())).unwrap();
        let err = m
            .point
            .iter()
            .zip(&shift)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-6, "sphere minimum missed by {err:e}");
        // The same seed gives the same run, on whatever threads.
        let again = maximize(sphere, vec![0.0; 5], &opts(300, 12, 1.0), |_, _| Ok(())).unwrap();
        assert_eq!(m.point, again.point);
        // Rosenbrock in 4-D: the curved valley to (1, 1, 1, 1).
        let rosen = |x: &[f64]| {
            Some(
                -x.windows(2)
                    .map(|w| 100.0 * (w[1] - w[0] * w[0]).powi(2) + (1.0 - w[0]).powi(2))
                    .sum::<f64>(),
            )
        };
        let r = maximize(rosen, vec![-1.0; 4], &opts(2000, 10, 0.5), |_, _| Ok(())).unwrap();
        let err = r.point.iter().map(|a| (a - 1.0).abs()).fold(0.0, f64::max);
        assert!(
            err < 1e-4,
            "Rosenbrock minimum missed by {err:e} at {:?}",
            r.point
        );
        // Failures score below everything and are counted.
        let half = |x: &[f64]| if x[0] > 0.0 { None } else { Some(-x[0] * x[0]) };
        let h = maximize(half, vec![0.0], &opts(5, 8, 1.0), |_, _| Ok(())).unwrap();
        assert!(h.generations.iter().map(|g| g.failed).sum::<usize>() > 0);
        assert!(h.point[0] <= 0.0);
    }
}
