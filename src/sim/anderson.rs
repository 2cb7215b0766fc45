//! Anderson acceleration (type II) of a fixed-point iteration x ← G(x), as used for
//! local-global solvers by Peng et al. 2018 ("Anderson Acceleration for Geometry Optimization
//! and Physics Simulation"). The next iterate is g_k − ΔG γ with γ minimizing ‖f_k − ΔF γ‖ over
//! the last `depth` differences of residuals f = G(x) − x. Written here: it is twenty lines on
//! vectors of length k, and the crates that offer it bring their own vector types.

use faer::{Mat, Side};

pub struct Anderson {
    depth: usize,
    /// Ring buffers of ΔF and ΔG columns.
    df: Vec<Vec<f64>>,
    dg: Vec<Vec<f64>>,
    last_f: Vec<f64>,
    last_g: Vec<f64>,
    has_last: bool,
}

impl Anderson {
    pub fn new(depth: usize, k: usize) -> Self {
        Anderson {
            depth,
            df: Vec::new(),
            dg: Vec::new(),
            last_f: vec![0.0; k],
            last_g: vec![0.0; k],
            has_last: false,
        }
    }

    /// Forgets the history (after a rejected extrapolation).
    pub fn reset(&mut self) {
        self.df.clear();
        self.dg.clear();
        self.has_last = false;
    }

    /// Given g = G(x) and f = g − x, returns the next iterate (g itself while there is no
    /// history, or if the least-squares problem is degenerate).
    pub fn next(&mut self, g: &[f64], f: &[f64]) -> Vec<f64> {
        if self.depth == 0 {
            return g.to_vec();
        }
        if self.has_last {
            let df: Vec<f64> = f.iter().zip(&self.last_f).map(|(a, b)| a - b).collect();
            let dg: Vec<f64> = g.iter().zip(&self.last_g).map(|(a, b)| a - b).collect();
            if self.df.len() == self.depth {
                self.df.remove(0);
                self.dg.remove(0);
            }
            self.df.push(df);
            self.dg.push(dg);
        }
        self.last_f.copy_from_slice(f);
        self.last_g.copy_from_slice(g);
        self.has_last = true;
        let m = self.df.len();
        if m == 0 {
            return g.to_vec();
        }
        // Normal equations (ΔFᵀΔF + εI) γ = ΔFᵀ f, with a relative ε against rank loss.
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let mut gram = Mat::<f64>::from_fn(m, m, |i, j| dot(&self.df[i], &self.df[j]));
        let trace: f64 = (0..m).map(|i| gram[(i, i)]).sum();
        if !(trace.is_finite() && trace > 0.0) {
            return g.to_vec();
        }
        for i in 0..m {
            gram[(i, i)] += 1e-12 * trace;
        }
        let mut rhs = Mat::<f64>::from_fn(m, 1, |i, _| dot(&self.df[i], f));
        match gram.llt(Side::Lower) {
            Ok(llt) => {
                use faer::linalg::solvers::Solve;
                llt.solve_in_place(rhs.as_mut());
            }
            Err(_) => return g.to_vec(),
        }
        let mut out = g.to_vec();
        for (i, dg) in self.dg.iter().enumerate() {
            let gamma = rhs[(i, 0)];
            out.iter_mut().zip(dg).for_each(|(o, d)| *o -= gamma * d);
        }
        if out.iter().all(|v| v.is_finite()) {
            out
        } else {
            g.to_vec()
        }
    }
}
