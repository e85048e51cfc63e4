//! The crate's one error type.

use crate::{Axis, PointKind};

/// Everything that can go wrong in `ql-token`. Decoding and grammar errors name the index of
/// the offending token.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum TokenError {
    /// A vertex lies outside the `[-1, 1]^3` box that quantisation covers.
    #[error("vertex {vertex}: coordinate {axis} is {value}, outside [-1, 1]; normalise the mesh first (ql_mesh::normalize)")]
    OutOfBox {
        /// The vertex.
        vertex: usize,
        /// 0 for x, 1 for y, 2 for z.
        axis: usize,
        /// The value, as text (it may be any finite number).
        value: String,
    },
    /// An id outside the vocabulary.
    #[error("token {index}: id {token} is not in the vocabulary ({vocab_size} ids)")]
    UnknownToken {
        /// Position in the sequence.
        index: usize,
        /// The id.
        token: u32,
        /// The vocabulary size.
        vocab_size: u32,
    },
    /// An axis-aware coordinate token for the wrong axis.
    #[error("token {index}: expected a {expected:?} coordinate, got a {got:?} coordinate")]
    WrongAxis {
        /// Position in the sequence.
        index: usize,
        /// The axis this position needs.
        expected: Axis,
        /// The axis of the token.
        got: Axis,
    },
    /// A dual-vocabulary point whose coordinates mix vertex and centroid tokens.
    #[error("token {index}: a {got:?} coordinate inside a {expected:?} point")]
    MixedKinds {
        /// Position in the sequence.
        index: usize,
        /// The kind the point started with.
        expected: PointKind,
        /// The kind of this token.
        got: PointKind,
    },
    /// A vertex after the centroid block began (`dual_separate`).
    #[error("token {index}: a vertex after the centroid block began")]
    VertexAfterCentroids {
        /// Position in the sequence.
        index: usize,
    },
    /// `<sep>` inside a point, twice, or in a layout without it.
    #[error("token {index}: a separator is not allowed here ({reason})")]
    MisplacedSeparator {
        /// Position in the sequence.
        index: usize,
        /// Why.
        reason: &'static str,
    },
    /// `single_separate` without its `<sep>`.
    #[error("token {index}: the sequence ended without its separator")]
    MissingSeparator {
        /// Where the sequence ended.
        index: usize,
    },
    /// A special token where it may not stand (`<bos>` after the start, `<pad>` before
    /// `<eos>`, anything but `<pad>` after `<eos>`, `<eos>` inside a point).
    #[error("token {index}: {what} is not allowed here")]
    MisplacedSpecial {
        /// Position in the sequence.
        index: usize,
        /// Which token.
        what: &'static str,
    },
    /// The sequence ends inside a point.
    #[error("token {index}: the sequence ends inside the point that starts here")]
    TrailingPartialPoint {
        /// Position of the unfinished point's first token.
        index: usize,
    },
    /// A point that is not strictly after the previous one in (z, y, x) order (grammar only).
    #[error("token {index}: breaks the (z, y, x) order of its block")]
    OutOfOrder {
        /// Position in the sequence.
        index: usize,
    },
    /// More points than the grammar allows.
    #[error("token {index}: more than the maximum of {max_points} points")]
    TooManyPoints {
        /// Position in the sequence.
        index: usize,
        /// The limit.
        max_points: usize,
    },
    /// A token after the sequence was finished (grammar only).
    #[error("token {index}: the sequence already ended")]
    AfterEnd {
        /// Position in the sequence.
        index: usize,
    },
}
