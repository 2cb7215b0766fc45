//! Fill-reducing orderings for the sparse Cholesky. faer's approximate minimum degree (AMD) is
//! quick and good on small problems, but on large 3D meshes nested dissection gives factors with
//! far fewer entries: a 3D mesh has 2D separators, and ordering them last confines the fill to
//! them (cube of 413k tets, scalar operator: 269 MB instead of 493 MB, numeric factorization and
//! solves about twice as fast). METIS is the standard implementation; its Rust wrapper (`metis`)
//! exposes partitioning but not `METIS_NodeND`, so this module wraps that one call of
//! `metis-sys` (vendored METIS, built with cc).

use crate::error::{Error, Result};
use faer::perm::PermRef;
use faer::sparse::SymbolicSparseColMatRef;

/// Problems with at least this many unknowns are ordered by nested dissection, smaller ones
/// by AMD (which computes faster and is as good there).
pub const NESTED_DISSECTION_MIN: usize = 20_000;

/// Whether a problem with `unknowns` unknowns is ordered by nested dissection: from
/// [`NESTED_DISSECTION_MIN`] on, unless the environment sets `ROMFLEX_ORDERING=amd` (AMD
/// everywhere: the baseline of the eigenmode benchmark, and an escape hatch).
pub fn use_nested_dissection(unknowns: usize) -> bool {
    unknowns >= NESTED_DISSECTION_MIN
        && !std::env::var("ROMFLEX_ORDERING").is_ok_and(|v| v.eq_ignore_ascii_case("amd"))
}

/// A fill-reducing permutation: position i of the elimination order holds original unknown
/// `fwd[i]`, and `inv[fwd[i]] = i`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FillOrdering {
    fwd: Vec<usize>,
    inv: Vec<usize>,
}

impl FillOrdering {
    pub fn len(&self) -> usize {
        self.fwd.len()
    }

    pub fn is_empty(&self) -> bool {
        self.fwd.is_empty()
    }

    pub fn perm(&self) -> PermRef<'_, usize> {
        PermRef::new_checked(&self.fwd, &self.inv, self.fwd.len())
    }

    /// The ordering of `k` unknowns per vertex (unknown k·v + d) from an ordering of the
    /// vertices: each vertex's unknowns stay together, so they share supernodes.
    pub fn expand(&self, k: usize) -> FillOrdering {
        let fwd: Vec<usize> = self
            .fwd
            .iter()
            .flat_map(|&v| (0..k).map(move |d| k * v + d))
            .collect();
        let mut inv = vec![0; fwd.len()];
        for (i, &f) in fwd.iter().enumerate() {
            inv[f] = i;
        }
        FillOrdering { fwd, inv }
    }
}

/// The ordering [`SparseCholesky`](super::SparseCholesky) uses for a matrix pattern: nested
/// dissection of its graph from [`NESTED_DISSECTION_MIN`] unknowns on, else `None` (AMD).
/// Either or both triangles may be stored; the diagonal is ignored.
pub fn for_matrix(a: SymbolicSparseColMatRef<'_, usize>) -> Result<Option<FillOrdering>> {
    let n = a.nrows();
    if !use_nested_dissection(n) {
        return Ok(None);
    }
    let (cp, ri) = (a.col_ptr(), a.row_idx());
    // Symmetric adjacency without self loops: count, fill, then sort and deduplicate.
    let mut start = vec![0usize; n + 1];
    for c in 0..n {
        for &r in &ri[cp[c]..cp[c + 1]] {
            if r != c {
                start[r + 1] += 1;
                start[c + 1] += 1;
            }
        }
    }
    for v in 0..n {
        start[v + 1] += start[v];
    }
    let mut fill = start[..n].to_vec();
    let mut adj = vec![0usize; start[n]];
    for c in 0..n {
        for &r in &ri[cp[c]..cp[c + 1]] {
            if r != c {
                adj[fill[r]] = c;
                fill[r] += 1;
                adj[fill[c]] = r;
                fill[c] += 1;
            }
        }
    }
    let lists: Vec<Vec<usize>> = (0..n)
        .map(|v| {
            let mut l = adj[start[v]..start[v + 1]].to_vec();
            l.sort_unstable();
            l.dedup();
            l
        })
        .collect();
    nested_dissection(n, |v| lists[v].iter().copied()).map(Some)
}

/// Nested dissection (METIS_NodeND) of the undirected graph on `n` vertices whose neighbours
/// of v are `neighbours(v)` (symmetric, without duplicates; self loops are skipped).
pub fn nested_dissection<I: Iterator<Item = usize>>(
    n: usize,
    neighbours: impl Fn(usize) -> I,
) -> Result<FillOrdering> {
    let mut xadj: Vec<Idx> = Vec::with_capacity(n + 1);
    let mut adjncy: Vec<Idx> = Vec::new();
    xadj.push(0);
    for v in 0..n {
        for u in neighbours(v).filter(|&u| u != v) {
            if u >= n {
                return Err(Error::Solver(format!(
                    "graph edge {v}–{u} leaves the {n} vertices"
                )));
            }
            adjncy.push(to_idx(u)?);
        }
        xadj.push(to_idx(adjncy.len())?);
    }
    let mut perm: Vec<Idx> = vec![0; n];
    let mut iperm: Vec<Idx> = vec![0; n];
    if n > 0 {
        let mut nvtxs = to_idx(n)?;
        let mut options = metis_options();
        // METIS keeps its random generator in C globals (GKlib's `mt`/`mti`): concurrent calls
        // would race on them (nondeterministic orderings at best), so calls are serialized.
        let _serial = METIS_LOCK
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        // SAFETY: xadj/adjncy form a valid CSR graph of nvtxs vertices (indices checked < n,
        // xadj nondecreasing, last entry = adjncy.len()); perm and iperm have n entries; a null
        // vwgt asks for unit weights; no other METIS call runs meanwhile. METIS writes only
        // perm and iperm.
        let status = unsafe {
            metis_sys::METIS_NodeND(
                &mut nvtxs,
                xadj.as_mut_ptr(),
                adjncy.as_mut_ptr(),
                std::ptr::null_mut(),
                options.as_mut_ptr(),
                perm.as_mut_ptr(),
                iperm.as_mut_ptr(),
            )
        };
        if status != metis_sys::rstatus_et_METIS_OK {
            return Err(Error::Solver(format!(
                "METIS nested dissection failed (status {status})"
            )));
        }
    }
    // METIS: row i of the permuted matrix is row perm[i] of the original.
    let fwd: Vec<usize> = perm.iter().map(|&p| p as usize).collect();
    let mut inv = vec![usize::MAX; n];
    for (i, &f) in fwd.iter().enumerate() {
        if f >= n || inv[f] != usize::MAX {
            return Err(Error::Solver(
                "METIS returned an invalid permutation".into(),
            ));
        }
        inv[f] = i;
    }
    Ok(FillOrdering { fwd, inv })
}

static METIS_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

type Idx = metis_sys::idx_t;

fn to_idx(x: usize) -> Result<Idx> {
    Idx::try_from(x)
        .map_err(|_| Error::Solver(format!("graph of {x} entries is too large for METIS")))
}

/// METIS's defaults with one refinement iteration per level (on meshes as good as the default
/// ten, and a third faster).
fn metis_options() -> [Idx; metis_sys::METIS_NOPTIONS as usize] {
    let mut options = [0; metis_sys::METIS_NOPTIONS as usize];
    // SAFETY: `options` has METIS_NOPTIONS entries, as METIS_SetDefaultOptions requires.
    unsafe { metis_sys::METIS_SetDefaultOptions(options.as_mut_ptr()) };
    options[metis_sys::moptions_et_METIS_OPTION_NITER as usize] = 1;
    options
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A path graph 0–1–…–(n−1) ordered by nested dissection is a valid permutation, and its
    /// expansion keeps each vertex's unknowns adjacent and in order.
    #[test]
    fn orderings_are_permutations_and_expand_by_vertex() {
        let n = 50;
        let o = nested_dissection(n, |v| {
            [v.wrapping_sub(1), v + 1]
                .into_iter()
                .filter(move |&u| u < n)
        })
        .unwrap();
        let mut seen = o.fwd.clone();
        seen.sort_unstable();
        assert_eq!(seen, (0..n).collect::<Vec<_>>());
        let e = o.expand(3);
        assert_eq!(e.len(), 3 * n);
        for i in 0..n {
            for d in 0..3 {
                assert_eq!(e.fwd[3 * i + d], 3 * o.fwd[i] + d);
                assert_eq!(e.inv[e.fwd[3 * i + d]], 3 * i + d);
            }
        }
        // A separator vertex of the path comes last: nested dissection, not the identity.
        let last = o.fwd[n - 1];
        assert!(
            last > 0 && last < n - 1,
            "last vertex {last} is an end of the path"
        );
    }

    /// METIS keeps global random state: orderings computed on several threads at once must
    /// equal the one computed alone (they would differ, or worse, if the calls raced).
    #[test]
    fn concurrent_orderings_are_identical() {
        let side = 16;
        let grid = move |v: usize| {
            let (x, y, z) = (v % side, (v / side) % side, v / (side * side));
            let mut nb = Vec::new();
            for (d, c) in [(1, x), (side, y), (side * side, z)] {
                if c > 0 {
                    nb.push(v - d);
                }
                if c + 1 < side {
                    nb.push(v + d);
                }
            }
            nb.sort_unstable();
            nb.into_iter()
        };
        let n = side * side * side;
        let alone = nested_dissection(n, grid).unwrap();
        let together: Vec<FillOrdering> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..4)
                .map(|_| s.spawn(move || nested_dissection(n, grid).unwrap()))
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert!(together.iter().all(|o| *o == alone));
    }

    #[test]
    fn edges_outside_the_graph_are_errors() {
        let err = nested_dissection(3, |v| std::iter::once(v + 5)).unwrap_err();
        assert!(err.to_string().contains("leaves the 3 vertices"), "{err}");
    }
}
