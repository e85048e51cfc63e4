//! The model that ships with the repository (`models/nano`), compiled into the binary when
//! `build.rs` found it beside the sources, so that `generate` and `demo` need no model folder
//! at run time: the binary works wherever it is copied or installed.

/// A model folder's files, compiled in.
#[derive(Debug)]
pub struct BundledModel {
    /// What messages and reports call it.
    pub label: &'static str,
    /// `decoding.json`.
    pub decoding: &'static [u8],
    /// `anchors/`: `(file name, contents)`.
    pub anchors: &'static [(&'static str, &'static [u8])],
    /// `links/`.
    pub links: &'static [(&'static str, &'static [u8])],
}

/// One file of the model folder `build.rs` found.
#[cfg(quadlink_bundled_model)]
macro_rules! model_file {
    ($stage:literal, $name:literal) => {
        ($name, include_bytes!(concat!(env!("QUADLINK_BUNDLED_MODEL"), "/", $stage, "/", $name)) as &[u8])
    };
}

/// The bundled model, if this binary was built with one.
#[cfg(quadlink_bundled_model)]
pub const MODEL: Option<BundledModel> = Some(BundledModel {
    label: "models/nano (compiled into quadlink)",
    decoding: include_bytes!(concat!(env!("QUADLINK_BUNDLED_MODEL"), "/decoding.json")),
    anchors: &[model_file!("anchors", "checkpoint.json"), model_file!("anchors", "config.json"), model_file!("anchors", "model.bpk")],
    links: &[model_file!("links", "checkpoint.json"), model_file!("links", "config.json"), model_file!("links", "model.bpk")],
});

/// The bundled model, if this binary was built with one.
#[cfg(not(quadlink_bundled_model))]
pub const MODEL: Option<BundledModel> = None;
