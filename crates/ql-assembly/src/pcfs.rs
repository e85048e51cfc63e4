//! Progressive Candidate Face Selection (appendix B.4): the order in which candidate vertex
//! sets of one centroid are tested.
//!
//! The retrieved vertices `r_0, r_1, …` are sorted by distance to the centroid. For arity `k`
//! the pools are `P_m = {r_0 … r_{m−1}}` for `m = k, k + 1, …, m_max`. Within a pool, the
//! candidate `k`-sets are ranked by the mean retrieval distance of their vertices (ties by the
//! sets' sorted positions, lexicographically). A set tested in a smaller pool is not tested
//! again: the new sets of `P_m` are exactly those that contain `r_{m−1}`, so they are generated
//! directly (no cache lookups), which is what [`Pcfs`] does. [`pcfs_naive`] enumerates every
//! set of every pool and skips those in a cache of tested sets — the paper's description, and
//! the reference the tests compare [`Pcfs`] with.

use std::collections::HashSet;

/// The largest arity the enumerator supports.
pub const MAX_ARITY: usize = 8;

/// A candidate: positions into the retrieved list, ascending, and their mean distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// Positions into the retrieved list (only the first `len` are used).
    pub positions: [u8; MAX_ARITY],
    /// Number of positions: the arity.
    pub len: usize,
    /// Mean retrieval distance of the set's vertices.
    pub score: f64,
}

impl Candidate {
    /// The used positions.
    pub fn positions(&self) -> &[u8] {
        &self.positions[..self.len]
    }
}

/// Where an enumeration stands: arity slot, pool size and rank within the pool. Small and
/// `Copy`, so a centroid's enumeration can be resumed later (the consistency pass does).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Cursor {
    /// Index into the arity list.
    pub arity_slot: usize,
    /// Current pool size `m` (0 before the first pool of the arity).
    pub pool: usize,
    /// Rank of the next candidate within the pool.
    pub rank: usize,
}

/// The resumable enumerator of one centroid's candidates.
#[derive(Debug)]
pub struct Pcfs<'a> {
    distances: &'a [f64],
    arities: &'a [usize],
    pool_max: usize,
    cursor: Cursor,
    /// The ranked new sets of the current pool.
    ranked: Vec<Candidate>,
}

/// All ascending `r`-subsets of `0..n`, each passed to `f`.
fn for_each_subset(n: usize, r: usize, f: &mut impl FnMut(&[u8])) {
    let mut idx: Vec<u8> = (0..r as u8).collect();
    if r > n {
        return;
    }
    loop {
        f(&idx);
        // Advance to the next combination in lexicographic order.
        let mut i = r;
        while i > 0 && usize::from(idx[i - 1]) == n - r + i - 1 {
            i -= 1;
        }
        if i == 0 {
            return;
        }
        idx[i - 1] += 1;
        for j in i..r {
            idx[j] = idx[j - 1] + 1;
        }
    }
}

fn rank(list: &mut [Candidate]) {
    list.sort_by(|a, b| a.score.total_cmp(&b.score).then_with(|| a.positions().cmp(b.positions())));
}

impl<'a> Pcfs<'a> {
    /// An enumerator over `distances` (the retrieved vertices' distances, ascending), trying
    /// the arities in order, with pools up to `pool_max`, starting at `cursor`.
    pub fn new(distances: &'a [f64], arities: &'a [usize], pool_max: usize, cursor: Cursor) -> Self {
        let mut p = Self { distances, arities, pool_max: pool_max.min(distances.len()), cursor, ranked: Vec::new() };
        if p.cursor.pool > 0 {
            p.fill();
        }
        p
    }

    /// Where the enumeration stands (the next candidate to be returned).
    pub fn cursor(&self) -> Cursor {
        self.cursor
    }

    /// The arity of the candidates currently enumerated.
    pub fn arity(&self) -> Option<usize> {
        self.arities.get(self.cursor.arity_slot).copied()
    }

    /// Ranks the new sets of the current pool.
    fn fill(&mut self) {
        self.ranked.clear();
        let (k, m) = (self.arities[self.cursor.arity_slot], self.cursor.pool);
        let newest = (m - 1) as u8;
        let d = self.distances;
        let ranked = &mut self.ranked;
        for_each_subset(m - 1, k - 1, &mut |rest| {
            let mut positions = [0u8; MAX_ARITY];
            positions[..k - 1].copy_from_slice(rest);
            positions[k - 1] = newest;
            let score = positions[..k].iter().map(|&p| d[usize::from(p)]).sum::<f64>() / k as f64;
            ranked.push(Candidate { positions, len: k, score });
        });
        rank(ranked);
    }
}

impl Iterator for Pcfs<'_> {
    type Item = Candidate;

    fn next(&mut self) -> Option<Candidate> {
        loop {
            let &k = self.arities.get(self.cursor.arity_slot)?;
            if self.cursor.pool == 0 {
                if k > self.pool_max {
                    // Not enough retrieved vertices for this arity: next arity.
                    self.cursor = Cursor { arity_slot: self.cursor.arity_slot + 1, pool: 0, rank: 0 };
                    continue;
                }
                self.cursor.pool = k;
                self.cursor.rank = 0;
                self.fill();
            }
            if let Some(&c) = self.ranked.get(self.cursor.rank) {
                self.cursor.rank += 1;
                return Some(c);
            }
            if self.cursor.pool < self.pool_max {
                self.cursor.pool += 1;
                self.cursor.rank = 0;
                self.fill();
            } else {
                self.cursor = Cursor { arity_slot: self.cursor.arity_slot + 1, pool: 0, rank: 0 };
            }
        }
    }
}

/// The reference enumeration: for each arity and each pool, every `k`-set of the pool ranked
/// by mean distance, skipping sets already tested (a cache).
pub fn pcfs_naive(distances: &[f64], arities: &[usize], pool_max: usize) -> Vec<Candidate> {
    let pool_max = pool_max.min(distances.len());
    let mut out = Vec::new();
    for &k in arities {
        let mut tested: HashSet<Vec<u8>> = HashSet::new();
        for m in k..=pool_max {
            let mut pool = Vec::new();
            for_each_subset(m, k, &mut |set| {
                if !tested.contains(set) {
                    let mut positions = [0u8; MAX_ARITY];
                    positions[..k].copy_from_slice(set);
                    let score = set.iter().map(|&p| distances[usize::from(p)]).sum::<f64>() / k as f64;
                    pool.push(Candidate { positions, len: k, score });
                }
            });
            rank(&mut pool);
            for c in pool {
                tested.insert(c.positions().to_vec());
                out.push(c);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn binomial(n: usize, k: usize) -> usize {
        (0..k).fold(1, |acc, i| acc * (n - i) / (i + 1))
    }

    #[test]
    fn progressive_matches_the_cached_reference() {
        let distances: Vec<f64> = (0..20).map(|i| 0.1 + 0.01 * f64::from(i) + 0.003 * f64::from(i % 3)).collect();
        for arities in [vec![4, 3], vec![6, 5], vec![3]] {
            let fast: Vec<Candidate> = Pcfs::new(&distances, &arities, 12, Cursor::default()).collect();
            let naive = pcfs_naive(&distances, &arities, 12);
            assert_eq!(fast, naive);
            // Every k-set of the largest pool is tested exactly once.
            let expected: usize = arities.iter().map(|&k| binomial(12, k)).sum();
            assert_eq!(fast.len(), expected);
        }
    }

    #[test]
    fn resumes_from_a_cursor() {
        let distances: Vec<f64> = (0..10).map(|i| f64::from(i) * 0.5).collect();
        let arities = [4, 3];
        let all: Vec<Candidate> = Pcfs::new(&distances, &arities, 10, Cursor::default()).collect();
        let mut p = Pcfs::new(&distances, &arities, 10, Cursor::default());
        for _ in 0..57 {
            p.next();
        }
        let rest: Vec<Candidate> = Pcfs::new(&distances, &arities, 10, p.cursor()).collect();
        assert_eq!(rest, all[57..]);
        // Fewer retrieved vertices than the arity: that arity is skipped.
        let short = [0.1, 0.2, 0.3];
        let got: Vec<Candidate> = Pcfs::new(&short, &arities, 20, Cursor::default()).collect();
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].len, 3);
    }
}
