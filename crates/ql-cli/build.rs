//! Finds the model that ships with the repository (`models/nano`) so that `quadlink` can
//! compile it in (`src/bundled.rs`): a binary that has it needs no model folder at run time,
//! wherever it is copied or installed.
//!
//! The model is looked for in this crate's own folder first (`models/nano`: in the repository
//! `models` is a link to the workspace's `models/`, which `cargo package` follows, so the crate
//! package carries the files) and then at the top of the workspace (a checkout where links are
//! plain files). Where neither holds every file, the binary is built without it and `generate`
//! asks for `--model`.

use std::path::PathBuf;

/// The files of the model folder that loading reads, relative to it.
const FILES: [&str; 7] = [
    "decoding.json",
    "anchors/checkpoint.json",
    "anchors/config.json",
    "anchors/model.bpk",
    "links/checkpoint.json",
    "links/config.json",
    "links/model.bpk",
];

fn main() {
    println!("cargo::rustc-check-cfg=cfg(quadlink_bundled_model)");
    let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let places = [manifest.join("models/nano"), manifest.join("../../models/nano")];
    // Each place is watched, or its parent where it is missing (so a model put there later is
    // found); a missing path is never watched, since cargo would rerun the script every build.
    println!("cargo::rerun-if-changed=build.rs");
    for place in &places {
        if let Some(watched) = [Some(place.as_path()), place.parent()].into_iter().flatten().find(|p| p.is_dir()) {
            println!("cargo::rerun-if-changed={}", watched.display());
        }
    }
    let Some(found) = places.iter().find(|dir| FILES.iter().all(|f| dir.join(f).is_file())) else {
        println!("cargo::warning=no models/nano beside the sources: quadlink is built without a bundled model");
        return;
    };
    let found = found.canonicalize().expect("an existing folder canonicalises");
    let found = found.to_str().expect("the model folder's path is UTF-8 (include_bytes! needs a string)");
    println!("cargo::rustc-cfg=quadlink_bundled_model");
    println!("cargo::rustc-env=QUADLINK_BUNDLED_MODEL={found}");
}
