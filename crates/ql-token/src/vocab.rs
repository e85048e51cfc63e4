//! The vocabulary: sequence layouts, token ids and their meaning.

use std::fmt;

/// Quantisation levels per axis (the paper's 1024; `ql_mesh::LEVELS`).
pub const LEVELS: u32 = ql_mesh::LEVELS;

/// How vertices and centroids are organised in a sequence (the paper's Table 7 rows).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Layout {
    /// Vertices only, sorted by (z, y, x).
    Single,
    /// Vertices and centroids jointly sorted by (z, y, x) (a vertex before a centroid at the
    /// same cell), told apart by disjoint vocabularies. The paper's "dual".
    DualMixed,
    /// All vertices, then all centroids, each block sorted, with disjoint vocabularies.
    DualSeparate,
    /// All vertices, `<sep>`, then all centroids, each block sorted; one coordinate vocabulary
    /// for both. The paper's default.
    SingleSeparate,
}

impl Layout {
    /// Every layout, in the paper's table order.
    pub const ALL: [Layout; 4] = [Layout::Single, Layout::DualMixed, Layout::DualSeparate, Layout::SingleSeparate];

    /// The name used on the command line and in JSON: `single`, `dual`, `dual-separate`,
    /// `single-separate`.
    pub fn name(self) -> &'static str {
        match self {
            Layout::Single => "single",
            Layout::DualMixed => "dual",
            Layout::DualSeparate => "dual-separate",
            Layout::SingleSeparate => "single-separate",
        }
    }

    /// The layout with the given [`name`](Self::name) (`dual-mixed` is accepted for `dual`).
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "single" => Some(Layout::Single),
            "dual" | "dual-mixed" => Some(Layout::DualMixed),
            "dual-separate" => Some(Layout::DualSeparate),
            "single-separate" => Some(Layout::SingleSeparate),
            _ => None,
        }
    }

    fn is_dual(self) -> bool {
        matches!(self, Layout::DualMixed | Layout::DualSeparate)
    }
}

impl fmt::Display for Layout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A coordinate axis, in sequence order: each point is written z, y, x.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Axis {
    /// First token of a point.
    Z,
    /// Second token of a point.
    Y,
    /// Third token of a point.
    X,
}

impl Axis {
    /// The axes in sequence order.
    pub const ORDER: [Axis; 3] = [Axis::Z, Axis::Y, Axis::X];

    /// 0 for z, 1 for y, 2 for x: the position within a point.
    pub fn position(self) -> usize {
        self as usize
    }
}

/// Whether a point is a mesh vertex or a face centroid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum PointKind {
    /// A mesh vertex.
    Vertex,
    /// A face centroid (vertex mean).
    Centroid,
}

/// What a token id means.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TokenClass {
    /// A coordinate value. `axis` is known only with an axis-aware vocabulary, `kind` only with
    /// a dual vocabulary (elsewhere both follow from the position in the sequence).
    Coord {
        /// The quantised value in `[0, 1024)`.
        value: u16,
        /// The axis, if the vocabulary encodes it.
        axis: Option<Axis>,
        /// The point kind, if the vocabulary encodes it.
        kind: Option<PointKind>,
    },
    /// `<sep>` between the vertex and centroid blocks (`single_separate` only).
    Sep,
    /// `<bos>`, begin of sequence.
    Bos,
    /// `<eos>`, end of sequence.
    Eos,
    /// `<pad>`, padding after `<eos>`.
    Pad,
}

/// A vocabulary: a layout and whether coordinate tokens carry their axis.
///
/// The token table (see the crate docs) puts coordinates first, then `<sep>` where the layout
/// has one, then `<bos>`, `<eos>` and `<pad>`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Vocab {
    /// The sequence layout.
    pub layout: Layout,
    /// Disjoint id ranges per axis (z, then y, then x), as the paper recommends.
    pub axis_aware: bool,
}

impl Default for Vocab {
    /// The paper's default: axis-aware `single_separate`.
    fn default() -> Self {
        Self { layout: Layout::SingleSeparate, axis_aware: true }
    }
}

impl Vocab {
    /// Every vocabulary of the paper's ablation table.
    pub fn all() -> impl Iterator<Item = Vocab> {
        Layout::ALL.into_iter().flat_map(|layout| [false, true].map(|axis_aware| Vocab { layout, axis_aware }))
    }

    /// Number of coordinate ids per point kind: 1024, or 3072 when axis-aware.
    fn per_kind(self) -> u32 {
        if self.axis_aware { 3 * LEVELS } else { LEVELS }
    }

    /// Number of coordinate ids.
    pub fn n_coords(self) -> u32 {
        if self.layout.is_dual() { 2 * self.per_kind() } else { self.per_kind() }
    }

    /// Whether the layout has a `<sep>` token.
    pub fn has_sep(self) -> bool {
        self.layout == Layout::SingleSeparate
    }

    /// Coordinate and separator ids: the paper's "vocab size" column (1024, 3072, 2048, 6144,
    /// 2048, 6144, 1025, 3073).
    pub fn n_coords_and_sep(self) -> u32 {
        self.n_coords() + u32::from(self.has_sep())
    }

    /// All ids, special tokens included: what a model's embedding and output layers need.
    pub fn size(self) -> u32 {
        self.n_coords_and_sep() + 3
    }

    /// `<sep>`, if the layout has one.
    pub fn sep(self) -> Option<u32> {
        self.has_sep().then_some(self.n_coords())
    }

    /// `<bos>`.
    pub fn bos(self) -> u32 {
        self.n_coords_and_sep()
    }

    /// `<eos>`.
    pub fn eos(self) -> u32 {
        self.n_coords_and_sep() + 1
    }

    /// `<pad>`.
    pub fn pad(self) -> u32 {
        self.n_coords_and_sep() + 2
    }

    /// The id of a coordinate token. In non-dual layouts `kind` does not change the id.
    ///
    /// # Panics
    /// If `value >= 1024` (quantised values are always below, so this is a programmer error).
    pub fn coord(self, kind: PointKind, axis: Axis, value: u16) -> u32 {
        assert!(u32::from(value) < LEVELS, "coordinate value {value} out of range");
        let kind_offset = if self.layout.is_dual() && kind == PointKind::Centroid { self.per_kind() } else { 0 };
        let axis_offset = if self.axis_aware { axis.position() as u32 * LEVELS } else { 0 };
        kind_offset + axis_offset + u32::from(value)
    }

    /// What an id means; `None` for an id outside the vocabulary.
    pub fn classify(self, token: u32) -> Option<TokenClass> {
        let n_coords = self.n_coords();
        if token < n_coords {
            let per_kind = self.per_kind();
            let (kind, within) = if self.layout.is_dual() {
                let kind = if token < per_kind { PointKind::Vertex } else { PointKind::Centroid };
                (Some(kind), token % per_kind)
            } else {
                (None, token)
            };
            let axis = self.axis_aware.then(|| Axis::ORDER[(within / LEVELS) as usize]);
            return Some(TokenClass::Coord { value: (within % LEVELS) as u16, axis, kind });
        }
        match token - n_coords + u32::from(!self.has_sep()) {
            0 => Some(TokenClass::Sep),
            1 => Some(TokenClass::Bos),
            2 => Some(TokenClass::Eos),
            3 => Some(TokenClass::Pad),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_match_the_paper_table() {
        let sizes: Vec<(&str, bool, u32)> = Vocab::all().map(|v| (v.layout.name(), v.axis_aware, v.n_coords_and_sep())).collect();
        assert_eq!(
            sizes,
            [
                ("single", false, 1024),
                ("single", true, 3072),
                ("dual", false, 2048),
                ("dual", true, 6144),
                ("dual-separate", false, 2048),
                ("dual-separate", true, 6144),
                ("single-separate", false, 1025),
                ("single-separate", true, 3073),
            ]
        );
    }

    #[test]
    fn classify_inverts_coord() {
        for v in Vocab::all() {
            let kinds: &[PointKind] = if v.layout.is_dual() { &[PointKind::Vertex, PointKind::Centroid] } else { &[PointKind::Vertex] };
            for &kind in kinds {
                for axis in Axis::ORDER {
                    for value in [0u16, 1, 511, 1023] {
                        let t = v.coord(kind, axis, value);
                        let Some(TokenClass::Coord { value: got, axis: a, kind: k }) = v.classify(t) else { panic!() };
                        assert_eq!(got, value);
                        assert_eq!(a, v.axis_aware.then_some(axis));
                        assert_eq!(k, v.layout.is_dual().then_some(kind));
                    }
                }
            }
            assert_eq!(v.sep().map(|s| v.classify(s)), v.has_sep().then_some(Some(TokenClass::Sep)));
            assert_eq!(v.classify(v.bos()), Some(TokenClass::Bos));
            assert_eq!(v.classify(v.eos()), Some(TokenClass::Eos));
            assert_eq!(v.classify(v.pad()), Some(TokenClass::Pad));
            assert_eq!(v.classify(v.size()), None);
        }
    }

    #[test]
    fn axis_ranges_of_the_default() {
        let v = Vocab::default();
        assert_eq!(v.coord(PointKind::Vertex, Axis::Z, 0), 0);
        assert_eq!(v.coord(PointKind::Centroid, Axis::Y, 0), 1024);
        assert_eq!(v.coord(PointKind::Vertex, Axis::X, 1023), 3071);
        assert_eq!((v.sep(), v.bos(), v.eos(), v.pad(), v.size()), (Some(3072), 3073, 3074, 3075, 3076));
    }
}
