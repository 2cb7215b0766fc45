//! Weighted k-means (Lloyd iterations, k-means++ seeding) on small feature vectors. Written here
//! because the Rust k-means crates either lack point weights or are not deterministic across
//! thread counts; both matter for reproducible cubature.

use crate::rng::SplitMix64;
use rayon::prelude::*;

/// Points per parallel work item (fixed, so sums do not depend on the thread count).
const CHUNK: usize = 2048;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KMeansOptions {
    pub count: usize,
    pub seed: u64,
    pub max_iters: usize,
}

impl Default for KMeansOptions {
    fn default() -> Self {
        KMeansOptions {
            count: 100,
            seed: 0,
            max_iters: 100,
        }
    }
}

#[inline]
fn dist2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Index drawn with probability ∝ `mass` (the last positive one if roundoff overshoots).
fn sample(mass: &[f64], rng: &mut SplitMix64) -> usize {
    let total: f64 = mass.iter().sum();
    if total.is_nan() || total <= 0.0 {
        return 0;
    }
    let target = rng.next_f64() * total;
    let mut acc = 0.0;
    let mut last = 0;
    for (i, &m) in mass.iter().enumerate() {
        if m > 0.0 {
            acc += m;
            last = i;
            if acc > target {
                return i;
            }
        }
    }
    last
}

/// Cluster label of each of the `points.len() / f` points (labels < count; some may be unused
/// when there are fewer distinct points than clusters).
pub fn kmeans(points: &[f64], f: usize, weights: &[f64], opts: &KMeansOptions) -> Vec<u32> {
    let n = weights.len();
    let k = opts.count.min(n);
    let point = |i: usize| &points[i * f..(i + 1) * f];
    let mut rng = SplitMix64(opts.seed);

    // k-means++ seeding: each new center drawn ∝ weight × squared distance to the nearest one.
    let mut centers = Vec::with_capacity(k * f);
    centers.extend_from_slice(point(sample(weights, &mut rng)));
    let mut d2: Vec<f64> = (0..n)
        .into_par_iter()
        .map(|i| dist2(point(i), &centers[..f]))
        .collect();
    let mut mass = vec![0.0; n];
    for c in 1..k {
        mass.par_iter_mut()
            .zip(&d2)
            .zip(weights)
            .for_each(|((m, d), w)| *m = d * w);
        let pick = sample(&mass, &mut rng);
        centers.extend_from_slice(point(pick));
        let new = &centers[c * f..(c + 1) * f];
        d2.par_iter_mut()
            .enumerate()
            .for_each(|(i, d)| *d = d.min(dist2(point(i), new)));
    }

    // Lloyd iterations, accelerated with Hamerly's bounds (exact: the same assignments as plain
    // Lloyd, with most distance computations skipped once the centers settle). Per point: an
    // upper bound on the distance to its center and a lower bound on the distance to any other.
    let mut labels = vec![0u32; n];
    let mut upper = vec![0.0; n];
    let mut lower = vec![0.0; n];
    let nearest_two = |p: &[f64], centers: &[f64]| {
        let (mut best, mut second) = ((f64::INFINITY, 0u32), f64::INFINITY);
        for c in 0..k {
            let d = dist2(p, &centers[c * f..(c + 1) * f]);
            if d < best.0 {
                second = best.0;
                best = (d, c as u32);
            } else if d < second {
                second = d;
            }
        }
        (best.1, best.0.sqrt(), second.sqrt())
    };
    labels
        .par_iter_mut()
        .zip(upper.par_iter_mut().zip(lower.par_iter_mut()))
        .enumerate()
        .for_each(|(i, (l, (u, lo)))| {
            let (c, d1, d2) = nearest_two(point(i), &centers);
            *l = c;
            *u = d1;
            *lo = d2;
        });
    for _ in 0..opts.max_iters.max(1) {
        // Weighted centroids, summed chunk by chunk in order.
        let partials: Vec<(Vec<f64>, Vec<f64>)> = (0..n.div_ceil(CHUNK))
            .into_par_iter()
            .map(|ch| {
                let mut sums = vec![0.0; k * f];
                let mut wsum = vec![0.0; k];
                for i in ch * CHUNK..((ch + 1) * CHUNK).min(n) {
                    let c = labels[i] as usize;
                    wsum[c] += weights[i];
                    for (s, x) in sums[c * f..(c + 1) * f].iter_mut().zip(point(i)) {
                        *s += weights[i] * x;
                    }
                }
                (sums, wsum)
            })
            .collect();
        let mut sums = vec![0.0; k * f];
        let mut wsum = vec![0.0; k];
        for (s, w) in partials {
            sums.iter_mut().zip(s).for_each(|(a, b)| *a += b);
            wsum.iter_mut().zip(w).for_each(|(a, b)| *a += b);
        }
        let mut moved = vec![0.0; k];
        for c in 0..k {
            // An emptied cluster keeps its center; it is dropped when labels are compacted.
            if wsum[c] > 0.0 {
                let new: Vec<f64> = (0..f).map(|q| sums[c * f + q] / wsum[c]).collect();
                moved[c] = dist2(&new, &centers[c * f..(c + 1) * f]).sqrt();
                centers[c * f..(c + 1) * f].copy_from_slice(&new);
            }
        }
        // Largest and second-largest center moves (a point's own center may be the largest).
        let (mut m1, mut m1c, mut m2) = (0.0, usize::MAX, 0.0);
        for (c, &d) in moved.iter().enumerate() {
            if d > m1 {
                m2 = m1;
                m1 = d;
                m1c = c;
            } else if d > m2 {
                m2 = d;
            }
        }
        // Half the distance from each center to its nearest other center.
        let half_gap: Vec<f64> = (0..k)
            .into_par_iter()
            .map(|a| {
                let ca = &centers[a * f..(a + 1) * f];
                0.5 * (0..k)
                    .filter(|&b| b != a)
                    .map(|b| dist2(ca, &centers[b * f..(b + 1) * f]))
                    .fold(f64::INFINITY, f64::min)
                    .sqrt()
            })
            .collect();
        let changed: usize = labels
            .par_iter_mut()
            .zip(upper.par_iter_mut().zip(lower.par_iter_mut()))
            .enumerate()
            .map(|(i, (l, (u, lo)))| {
                let a = *l as usize;
                *u += moved[a];
                *lo -= if a == m1c { m2 } else { m1 };
                let bound = lo.max(half_gap[a]);
                if *u <= bound {
                    return 0;
                }
                *u = dist2(point(i), &centers[a * f..(a + 1) * f]).sqrt();
                if *u <= bound {
                    return 0;
                }
                let (c, d1, d2) = nearest_two(point(i), &centers);
                *u = d1;
                *lo = d2;
                let changed = usize::from(c != *l);
                *l = c;
                changed
            })
            .sum();
        if changed == 0 {
            break;
        }
    }
    labels
}
