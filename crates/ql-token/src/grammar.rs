//! [`Grammar`]: the token-by-token state machine that constrains sampling.

use std::ops::Range;

use crate::{Axis, LEVELS, Layout, PointKind, TokenError, Vocab};

/// A grammar over one vocabulary: fed tokens one by one (after `<bos>`), it gives the set of
/// allowed next tokens.
///
/// Rules: coordinates cycle z → y → x; axis-aware ids must match their axis; a dual point keeps
/// one kind; in `dual_separate` no vertex follows a centroid; within each block, points are in
/// strictly increasing (z, y, x) order (so z never decreases, and no point repeats; in `dual`
/// mixed order a vertex precedes a centroid in the same cell); `<sep>` (once) and `<eos>` only
/// between points, and `<eos>` in `single_separate` only after `<sep>`; at most `max_points`
/// points; `<bos>` and `<pad>` never. A coordinate is allowed only if its point can still be
/// completed, so the mask is never empty before `<eos>`: a sampler that applies it always
/// produces a sequence that [`decode`](crate::decode) accepts.
///
/// ```
/// use ql_token::{Grammar, Vocab, Axis, PointKind};
///
/// let v = Vocab::default();
/// let mut g = Grammar::new(v, 100);
/// g.push(v.coord(PointKind::Vertex, Axis::Z, 5))?;
/// // The next token must be a y coordinate.
/// assert!(!g.is_allowed(v.coord(PointKind::Vertex, Axis::X, 0)));
/// assert!(g.is_allowed(v.coord(PointKind::Vertex, Axis::Y, 0)));
/// let mut mask = vec![false; v.size() as usize];
/// g.mask(&mut mask);
/// assert_eq!(mask.iter().filter(|&&m| m).count(), 1024);
/// # Ok::<(), ql_token::TokenError>(())
/// ```
#[derive(Clone, Debug)]
pub struct Grammar {
    vocab: Vocab,
    max_points: usize,
    n_tokens: usize,
    n_points: usize,
    /// Position in the current point: 0 (z), 1 (y) or 2 (x).
    pos: usize,
    cur: [u16; 3],
    cur_kind: PointKind,
    /// The previous point of the current block, with its kind.
    prev: Option<([u16; 3], PointKind)>,
    seen_sep: bool,
    centroid_block: bool,
    finished: bool,
}

impl Grammar {
    /// A grammar at the start of a sequence (just after `<bos>`).
    pub fn new(vocab: Vocab, max_points: usize) -> Self {
        Self {
            vocab,
            max_points,
            n_tokens: 0,
            n_points: 0,
            pos: 0,
            cur: [0; 3],
            cur_kind: PointKind::Vertex,
            prev: None,
            seen_sep: false,
            centroid_block: false,
            finished: false,
        }
    }

    /// The vocabulary.
    pub fn vocab(&self) -> Vocab {
        self.vocab
    }

    /// Whether `<eos>` has been accepted.
    pub fn is_finished(&self) -> bool {
        self.finished
    }

    /// Tokens accepted so far.
    pub fn n_tokens(&self) -> usize {
        self.n_tokens
    }

    /// The coordinates of the point being written, in sequence order (z, y, x): empty between
    /// points, then one value per accepted coordinate.
    pub fn partial_point(&self) -> &[u16] {
        &self.cur[..self.pos]
    }

    /// Whether the next coordinate token may belong to a vertex: at the start of a point, when
    /// a vertex may start now; inside a point, when that point is a vertex.
    pub fn next_may_be_vertex(&self) -> bool {
        if self.finished {
            false
        } else if self.pos == 0 {
            self.n_points < self.max_points && self.start_kinds().contains(&PointKind::Vertex)
        } else {
            self.cur_kind == PointKind::Vertex
        }
    }

    /// The kinds a point starting now may have.
    fn start_kinds(&self) -> &'static [PointKind] {
        match self.vocab.layout {
            Layout::Single => &[PointKind::Vertex],
            Layout::SingleSeparate if self.seen_sep => &[PointKind::Centroid],
            Layout::SingleSeparate => &[PointKind::Vertex],
            Layout::DualSeparate if self.centroid_block => &[PointKind::Centroid],
            Layout::DualSeparate | Layout::DualMixed => &[PointKind::Vertex, PointKind::Centroid],
        }
    }

    /// The previous point that orders a point of `kind` starting now.
    fn prev_for(&self, kind: PointKind) -> Option<([u16; 3], PointKind)> {
        // A centroid that opens the dual_separate centroid block starts a fresh order.
        if self.vocab.layout == Layout::DualSeparate && kind == PointKind::Centroid && !self.centroid_block {
            None
        } else {
            self.prev
        }
    }

    /// The smallest value allowed at the current position for a point of `kind`, if any.
    fn lowest_value(&self, kind: PointKind) -> Option<u16> {
        let prev = if self.pos == 0 { self.prev_for(kind) } else { self.prev };
        let Some((p, p_kind)) = prev else { return Some(0) };
        // Below the previous point's prefix so far, any value is free.
        if self.cur[..self.pos] != p[..self.pos] {
            return Some(0);
        }
        let i = self.pos;
        // Equality is allowed if the rest can still exceed the previous point: a later
        // coordinate below 1023, or (dual mixed, equal coordinates) a later kind.
        let rest_can_grow = p[i + 1..].iter().any(|&c| u32::from(c) < LEVELS - 1)
            || (self.vocab.layout == Layout::DualMixed && kind > p_kind);
        let lo = u32::from(p[i]) + u32::from(!rest_can_grow);
        (lo < LEVELS).then_some(lo as u16)
    }

    /// The allowed id ranges (at most two coordinate ranges, `<sep>` and `<eos>`): the fast path
    /// behind [`allowed_ranges`](Self::allowed_ranges), [`mask`](Self::mask) and
    /// [`is_allowed`](Self::is_allowed), without allocating.
    fn ranges(&self) -> ([Range<u32>; 4], usize) {
        let mut out: [Range<u32>; 4] = [0..0, 0..0, 0..0, 0..0];
        let mut len = 0;
        if self.finished {
            return (out, 0);
        }
        let axis = Axis::ORDER[self.pos];
        let kinds: &[PointKind] = if self.pos == 0 {
            if self.n_points >= self.max_points { &[] } else { self.start_kinds() }
        } else {
            std::slice::from_ref(&self.cur_kind)
        };
        for &kind in kinds {
            if let Some(lo) = self.lowest_value(kind) {
                let first = self.vocab.coord(kind, axis, lo);
                out[len] = first..first + (LEVELS - u32::from(lo));
                len += 1;
            }
        }
        if self.pos == 0 {
            if let Some(sep) = self.vocab.sep().filter(|_| !self.seen_sep) {
                out[len] = sep..sep + 1;
                len += 1;
            }
            if !self.vocab.has_sep() || self.seen_sep {
                out[len] = self.vocab.eos()..self.vocab.eos() + 1;
                len += 1;
            }
        }
        (out, len)
    }

    /// Appends the allowed id ranges to `out` (cleared first).
    pub fn allowed_ranges(&self, out: &mut Vec<Range<u32>>) {
        out.clear();
        let (ranges, len) = self.ranges();
        out.extend_from_slice(&ranges[..len]);
    }

    /// Whether `token` may come next.
    pub fn is_allowed(&self, token: u32) -> bool {
        let (ranges, len) = self.ranges();
        ranges[..len].iter().any(|r| r.contains(&token))
    }

    /// Writes the allowed-next-token mask: `out[t]` is whether token `t` may come next.
    ///
    /// # Panics
    /// If `out` is shorter than the vocabulary ([`Vocab::size`]).
    pub fn mask(&self, out: &mut [bool]) {
        assert!(out.len() >= self.vocab.size() as usize, "mask shorter than the vocabulary");
        out.fill(false);
        let (ranges, len) = self.ranges();
        for r in &ranges[..len] {
            out[r.start as usize..r.end as usize].fill(true);
        }
    }

    /// Accepts `token` or says why it is not allowed (the state is unchanged on error).
    ///
    /// # Errors
    /// A [`TokenError`] naming the token's index and the broken rule.
    pub fn push(&mut self, token: u32) -> Result<(), TokenError> {
        let index = self.n_tokens;
        if !self.is_allowed(token) {
            return Err(self.explain(token));
        }
        self.n_tokens += 1;
        if token == self.vocab.eos() {
            self.finished = true;
            return Ok(());
        }
        if Some(token) == self.vocab.sep() {
            self.seen_sep = true;
            self.prev = None;
            return Ok(());
        }
        let Some(crate::TokenClass::Coord { value, kind, .. }) = self.vocab.classify(token) else {
            unreachable!("token {index}: only coordinates remain after the checks above");
        };
        if self.pos == 0 {
            self.cur_kind = kind.unwrap_or(if self.seen_sep { PointKind::Centroid } else { PointKind::Vertex });
            if self.vocab.layout == Layout::DualSeparate && self.cur_kind == PointKind::Centroid && !self.centroid_block {
                self.centroid_block = true;
                self.prev = None;
            }
        }
        self.cur[self.pos] = value;
        self.pos += 1;
        if self.pos == 3 {
            self.prev = Some((self.cur, self.cur_kind));
            self.n_points += 1;
            self.pos = 0;
        }
        Ok(())
    }

    /// The error for a token [`is_allowed`](Self::is_allowed) rejected.
    fn explain(&self, token: u32) -> TokenError {
        use crate::TokenClass as C;
        let index = self.n_tokens;
        if self.finished {
            return TokenError::AfterEnd { index };
        }
        match self.vocab.classify(token) {
            None => TokenError::UnknownToken { index, token, vocab_size: self.vocab.size() },
            Some(C::Bos) => TokenError::MisplacedSpecial { index, what: "<bos> after the start" },
            Some(C::Pad) => TokenError::MisplacedSpecial { index, what: "<pad> before <eos>" },
            Some(C::Eos) if self.pos != 0 => TokenError::MisplacedSpecial { index, what: "<eos> inside a point" },
            Some(C::Eos) => TokenError::MissingSeparator { index },
            Some(C::Sep) if self.pos != 0 => TokenError::MisplacedSeparator { index, reason: "inside a point" },
            Some(C::Sep) => TokenError::MisplacedSeparator { index, reason: "a second separator" },
            Some(C::Coord { axis, kind, .. }) => {
                let expected = Axis::ORDER[self.pos];
                if let Some(got) = axis.filter(|&a| a != expected) {
                    TokenError::WrongAxis { index, expected, got }
                } else if self.pos == 0 && self.n_points >= self.max_points {
                    TokenError::TooManyPoints { index, max_points: self.max_points }
                } else if self.pos > 0 && kind.is_some_and(|k| k != self.cur_kind) {
                    TokenError::MixedKinds { index, expected: self.cur_kind, got: kind.unwrap_or(self.cur_kind) }
                } else if self.pos == 0 && kind == Some(PointKind::Vertex) && self.centroid_block {
                    TokenError::VertexAfterCentroids { index }
                } else {
                    TokenError::OutOfOrder { index }
                }
            }
        }
    }
}
