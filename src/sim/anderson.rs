//! Anderson acceleration (type II) of a fixed-point iteration x ← G(x), as used for
//! local-global solvers by Peng et al. 2018 ("Anderson Acceleration for Geometry Optimization
//! and Physics Simulation"). The next iterate is g_k − ΔG γ with γ minimizing ‖f_k − ΔF γ‖ over
//! the last `depth` differences of residuals f = G(x) − x. Written here: it is a few dozen lines
//! on vectors of length k, and the crates that offer it bring their own vector types. The
//! history lives in preallocated ring buffers and the Gram matrix ΔFᵀΔF is updated by one new
//! row per iteration, so a call costs O(depth·k) and allocates only its result.

pub struct Anderson {
    depth: usize,
    /// Ring buffers of ΔF and ΔG columns: `len` valid slots, the oldest at `head`.
    df: Vec<Vec<f64>>,
    dg: Vec<Vec<f64>>,
    /// ΔF_a · ΔF_b by slot (depth × depth, row-major).
    gram: Vec<f64>,
    len: usize,
    head: usize,
    last_f: Vec<f64>,
    last_g: Vec<f64>,
    has_last: bool,
}

impl Anderson {
    pub fn new(depth: usize, k: usize) -> Self {
        Anderson {
            depth,
            df: vec![vec![0.0; k]; depth],
            dg: vec![vec![0.0; k]; depth],
            gram: vec![0.0; depth * depth],
            len: 0,
            head: 0,
            last_f: vec![0.0; k],
            last_g: vec![0.0; k],
            has_last: false,
        }
    }

    /// Forgets the history (after a rejected extrapolation).
    pub fn reset(&mut self) {
        self.len = 0;
        self.head = 0;
        self.has_last = false;
    }

    /// Given g = G(x) and f = g − x, returns the next iterate (g itself while there is no
    /// history, or if the least-squares problem is degenerate).
    pub fn next(&mut self, g: &[f64], f: &[f64]) -> Vec<f64> {
        if self.depth == 0 {
            return g.to_vec();
        }
        if self.has_last {
            let slot = if self.len < self.depth {
                self.len += 1;
                (self.head + self.len - 1) % self.depth
            } else {
                let s = self.head;
                self.head = (self.head + 1) % self.depth;
                s
            };
            for (d, (a, b)) in self.df[slot].iter_mut().zip(f.iter().zip(&self.last_f)) {
                *d = a - b;
            }
            for (d, (a, b)) in self.dg[slot].iter_mut().zip(g.iter().zip(&self.last_g)) {
                *d = a - b;
            }
            for q in 0..self.len {
                let other = (self.head + q) % self.depth;
                let v = dot(&self.df[slot], &self.df[other]);
                self.gram[slot * self.depth + other] = v;
                self.gram[other * self.depth + slot] = v;
            }
        }
        self.last_f.copy_from_slice(f);
        self.last_g.copy_from_slice(g);
        self.has_last = true;
        let m = self.len;
        if m == 0 {
            return g.to_vec();
        }
        // Normal equations (ΔFᵀΔF + εI) γ = ΔFᵀ f (columns oldest first), with a relative ε
        // against rank loss.
        let slots: Vec<usize> = (0..m).map(|q| (self.head + q) % self.depth).collect();
        let mut normal: Vec<f64> = (0..m * m)
            .map(|ij| self.gram[slots[ij / m] * self.depth + slots[ij % m]])
            .collect();
        let trace: f64 = (0..m).map(|i| normal[i * m + i]).sum();
        if !(trace.is_finite() && trace > 0.0) {
            return g.to_vec();
        }
        for i in 0..m {
            normal[i * m + i] += 1e-12 * trace;
        }
        let mut gamma: Vec<f64> = slots.iter().map(|&s| dot(&self.df[s], f)).collect();
        if !cholesky_solve(&mut normal, &mut gamma, m) {
            return g.to_vec();
        }
        let mut out = g.to_vec();
        for (&s, gamma) in slots.iter().zip(&gamma) {
            out.iter_mut()
                .zip(&self.dg[s])
                .for_each(|(o, d)| *o -= gamma * d);
        }
        if out.iter().all(|v| v.is_finite()) {
            out
        } else {
            g.to_vec()
        }
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solves A x = b in place for a small symmetric positive definite A (m × m, row-major, its
/// lower triangle overwritten by the Cholesky factor); false if A is not positive definite.
/// By hand: m is at most the Anderson depth, far below where a library call pays for itself.
fn cholesky_solve(a: &mut [f64], b: &mut [f64], m: usize) -> bool {
    for j in 0..m {
        let mut d = a[j * m + j];
        for p in 0..j {
            d -= a[j * m + p] * a[j * m + p];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        a[j * m + j] = d;
        for i in j + 1..m {
            let mut v = a[i * m + j];
            for p in 0..j {
                v -= a[i * m + p] * a[j * m + p];
            }
            a[i * m + j] = v / d;
        }
    }
    for i in 0..m {
        let mut v = b[i];
        for p in 0..i {
            v -= a[i * m + p] * b[p];
        }
        b[i] = v / a[i * m + i];
    }
    for i in (0..m).rev() {
        let mut v = b[i];
        for p in i + 1..m {
            v -= a[p * m + i] * b[p];
        }
        b[i] = v / a[i * m + i];
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solve_matches_a_dense_solve() {
        let m = 4;
        let b0 = [1.0, -2.0, 0.5, 3.0];
        // A = LLᵀ + I for a fixed L.
        let l = [
            [2.0, 0.0, 0.0, 0.0],
            [0.3, 1.5, 0.0, 0.0],
            [-0.7, 0.2, 1.1, 0.0],
            [0.4, -0.9, 0.6, 0.8],
        ];
        let a: Vec<f64> = (0..m * m)
            .map(|ij| {
                let (i, j) = (ij / m, ij % m);
                (0..m).map(|p| l[i][p] * l[j][p]).sum::<f64>() + f64::from(u8::from(i == j))
            })
            .collect();
        let mut f = a.clone();
        let mut x = b0.to_vec();
        assert!(cholesky_solve(&mut f, &mut x, m));
        for i in 0..m {
            let ax: f64 = (0..m).map(|j| a[i * m + j] * x[j]).sum();
            assert!((ax - b0[i]).abs() < 1e-13, "row {i}: {ax} vs {}", b0[i]);
        }
        let mut indefinite = vec![1.0, 2.0, 2.0, 1.0];
        assert!(!cholesky_solve(&mut indefinite, &mut [1.0, 1.0], 2));
    }

    #[test]
    fn extrapolation_solves_a_linear_fixed_point_in_k_steps() {
        // G(x) = Cx + d with a contraction C: Anderson with depth ≥ k reaches the fixed point
        // (up to roundoff) within k + 1 steps, whatever the plain iteration's rate.
        let c = [[0.9, 0.05, 0.0], [0.0, 0.8, 0.1], [0.02, 0.0, 0.95]];
        let d = [1.0, -1.0, 0.5];
        let apply = |x: &[f64]| -> Vec<f64> {
            (0..3)
                .map(|i| (0..3).map(|j| c[i][j] * x[j]).sum::<f64>() + d[i])
                .collect()
        };
        let mut aa = Anderson::new(5, 3);
        let mut x = vec![0.0; 3];
        let mut res = f64::INFINITY;
        for _ in 0..6 {
            let g = apply(&x);
            let f: Vec<f64> = g.iter().zip(&x).map(|(a, b)| a - b).collect();
            res = dot(&f, &f).sqrt();
            x = aa.next(&g, &f);
        }
        assert!(res < 1e-9, "residual {res:e} after 6 accelerated steps");
        // A reset forgets the history: the next call returns g itself.
        aa.reset();
        let g = apply(&x);
        let f: Vec<f64> = g.iter().zip(&x).map(|(a, b)| a - b).collect();
        assert_eq!(aa.next(&g, &f), g);
    }
}
