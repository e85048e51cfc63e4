//! The anchor token codec of QuadLink (Stage I's token representation): a mesh's vertices and
//! face centroids, quantised to 1024 levels per axis on `[-1, 1]^3`, written as a token
//! sequence in one of the paper's four layouts, and a grammar that constrains sampling so every
//! generated sequence decodes.
//!
//! # Overview
//!
//! - [`Vocab`] = a [`Layout`] plus whether coordinate ids are axis-aware; it maps between ids
//!   and their meaning ([`Vocab::coord`], [`Vocab::classify`]).
//! - [`encode`] / [`decode`] turn a normalised mesh into [`Tokens`] and ids back into
//!   [`Anchors`]; errors name the token index.
//! - [`Grammar`] gives the allowed next tokens as a mask, token by token; [`SurfaceGuide`]
//!   narrows it further, so that sampled vertices stay near an input point cloud.
//!
//! ```
//! use ql_mesh::{normalize, generators::{torus, TorusParams}};
//! use ql_token::{decode, encode, Grammar, Vocab};
//!
//! let (mesh, _) = normalize(&torus(&TorusParams { major_radius: 1.0, minor_radius: 0.4, major_segments: 8, minor_segments: 4 })?)?;
//! let vocab = Vocab::default(); // axis-aware single_separate, 3073 coordinate and <sep> ids
//! let tokens = encode(&mesh, vocab)?;
//! let mut grammar = Grammar::new(vocab, 10_000);
//! for &t in &tokens.ids {
//!     grammar.push(t)?; // every encoded sequence is grammatical
//! }
//! grammar.push(vocab.eos())?;
//! assert_eq!(decode(&tokens.ids, vocab)?.centroids.len(), tokens.n_centroids);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # The token table
//!
//! Every point is three tokens in the order z, y, x (each set sorted lexicographically by
//! (z, y, x)). With an axis-aware vocabulary, z ids come first, then y, then x: the paper's
//! tokenisation table (Table 7) puts z in `[0, 1024)`, y in `[1024, 2048)`, x in `[2048, 3072)`.
//! (The main text of Sec. 3.1 lists the ranges the other way round, x first; we follow the table,
//! where ranges ascend with the position in the point.) With a shared vocabulary every axis uses
//! `[0, 1024)` and the axis follows from the position. In dual layouts the centroid ids follow
//! the vertex ids. Special tokens come last.
//!
//! | layout | axis-aware | vertex ids | centroid ids | `<sep>` | `<bos>`, `<eos>`, `<pad>` | coords + sep |
//! |---|---|---|---|---|---|---|
//! | `single` | no | 0–1023 | – | – | 1024, 1025, 1026 | 1024 |
//! | `single` | yes | z 0–1023, y 1024–2047, x 2048–3071 | – | – | 3072, 3073, 3074 | 3072 |
//! | `dual` (mixed) | no | 0–1023 | 1024–2047 | – | 2048, 2049, 2050 | 2048 |
//! | `dual` (mixed) | yes | z 0–1023, y 1024–2047, x 2048–3071 | z 3072–4095, y 4096–5119, x 5120–6143 | – | 6144, 6145, 6146 | 6144 |
//! | `dual-separate` | no | 0–1023 | 1024–2047 | – | 2048, 2049, 2050 | 2048 |
//! | `dual-separate` | yes | as `dual` | as `dual` | – | 6144, 6145, 6146 | 6144 |
//! | `single-separate` | no | 0–1023 | 0–1023 (after `<sep>`) | 1024 | 1025, 1026, 1027 | 1025 |
//! | `single-separate` | yes | z 0–1023, y 1024–2047, x 2048–3071 | the same ids, after `<sep>` | 3072 | 3073, 3074, 3075 | 3073 |
//!
//! Layouts: `single` writes vertices only; `dual` mixes vertices and centroids in one sorted
//! list (a vertex first where both fall in one cell); `dual-separate` writes all vertices, then
//! all centroids; `single-separate` (the paper's default) writes vertices, `<sep>`, centroids.
//! [`encode`] emits coordinate and `<sep>` ids only; a model wraps them in `<bos>` … `<eos>`.
//!
//! The topology-conditioning scalar of the Goldberg experiment is a model input, not a token:
//! it is not part of this codec.
//!
//! # What this crate is not for
//!
//! It does not normalise meshes (call `ql_mesh::normalize` first; [`encode`] refuses points
//! outside the box rather than clamping them), it does not serialise faces or connectivity
//! (QuadLink recovers faces in Stage III from anchors and embeddings), and it holds no model
//! or sampler: a sampler applies [`Grammar::mask`] to its logits.

#![deny(missing_docs)]

mod anchors;
mod codec;
mod error;
mod grammar;
mod guide;
mod vocab;

pub use anchors::{Anchors, Collapsed, QPoint, anchors_of};
pub use codec::{Tokens, decode, encode, encode_anchors};
pub use error::TokenError;
pub use grammar::Grammar;
pub use guide::{Guided, SurfaceGuide};
pub use vocab::{Axis, LEVELS, Layout, PointKind, TokenClass, Vocab};
