//! Sweet Home 3D furniture catalogs (`.sh3f`): zip archives of OBJ models with a
//! `PluginFurnitureCatalog.properties` index.
//!
//! [`Sh3fCatalog::open`] reads the index: the catalog's `license`, and per piece (`…#n` keys)
//! its `name`, `model` (the OBJ's path inside the archive), `creator` and, where given, its own
//! `license`. [`Sh3fCatalog::read_model`] parses one model with the OBJ reader; its errors name
//! the piece as `catalog.sh3f!path/inside.obj` and the line, the same form
//! `reserved-eval.tsv` uses. Materials and textures are not read.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::obj::{ObjMesh, read_obj};
use super::zip::Zip;
use crate::{Location, MeshError};

/// The index file every catalog holds (its localised variants are ignored).
const INDEX: &str = "PluginFurnitureCatalog.properties";

/// One piece of furniture of a catalog.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Sh3fPiece {
    /// Its number in the index (`model#n`).
    pub number: u32,
    /// Display name.
    pub name: String,
    /// The OBJ's path inside the archive, without the leading `/`.
    pub model: String,
    /// Author, if the index names one.
    pub creator: Option<String>,
    /// The piece's own license, else the catalog's.
    pub license: Option<String>,
}

/// An opened catalog: its index, and the archive to read models from.
#[derive(Clone, Debug)]
pub struct Sh3fCatalog {
    path: PathBuf,
    archive: Zip,
    /// The catalog's `license` entry.
    pub license: Option<String>,
    /// Every piece with a `model`, by number.
    pub pieces: Vec<Sh3fPiece>,
}

impl Sh3fCatalog {
    /// Opens `path` and reads its index.
    ///
    /// # Errors
    /// [`MeshError::Io`] if the file cannot be opened; [`MeshError::Parse`] if it is not a zip
    /// archive, has no index, or the index has a malformed line or a piece without a name.
    pub fn open(path: &Path) -> Result<Self, MeshError> {
        let bytes = std::fs::read(path).map_err(|e| MeshError::io(path, e))?;
        Self::from_bytes(bytes, path)
    }

    /// [`Sh3fCatalog::open`] on an archive already in memory; `path` names it.
    ///
    /// # Errors
    /// As [`Sh3fCatalog::open`].
    pub fn from_bytes(bytes: Vec<u8>, path: &Path) -> Result<Self, MeshError> {
        let archive = Zip::parse(bytes, path)?;
        let index_path = inner_path(path, INDEX);
        let bytes = archive.read(INDEX, &index_path)?;
        let props = parse_properties(&bytes, &index_path)?;
        let license = props.get("license").cloned();
        let mut pieces = Vec::new();
        for (key, model) in &props {
            let Some(n) = key.strip_prefix("model#") else { continue };
            let number: u32 = n.parse().map_err(|_| MeshError::parse(&index_path, Location::File, format!("`{key}`: not a piece number")))?;
            let name = props
                .get(&format!("name#{n}"))
                .cloned()
                .ok_or_else(|| MeshError::parse(&index_path, Location::File, format!("piece {number} has a model but no `name#{n}`")))?;
            pieces.push(Sh3fPiece {
                number,
                name,
                model: model.trim_start_matches('/').to_owned(),
                creator: props.get(&format!("creator#{n}")).cloned(),
                license: props.get(&format!("license#{n}")).cloned().or_else(|| license.clone()),
            });
        }
        pieces.sort_by_key(|p| p.number);
        Ok(Self { path: path.to_path_buf(), archive, license, pieces })
    }

    /// The path that names `piece` in errors and manifests: `catalog.sh3f!model/path.obj`.
    pub fn piece_path(&self, piece: &Sh3fPiece) -> PathBuf {
        inner_path(&self.path, &piece.model)
    }

    /// Reads one piece's OBJ model.
    ///
    /// # Errors
    /// [`MeshError::Parse`] naming [`Sh3fCatalog::piece_path`]: the model is missing from the
    /// archive, cannot be decompressed, or is not a valid OBJ (with its line).
    pub fn read_model(&self, piece: &Sh3fPiece) -> Result<ObjMesh, MeshError> {
        self.read_obj_at(&piece.model)
    }

    /// Reads the OBJ at `inner` (a path inside the archive, as in `catalog.sh3f!inner`).
    ///
    /// # Errors
    /// As [`Sh3fCatalog::read_model`].
    pub fn read_obj_at(&self, inner: &str) -> Result<ObjMesh, MeshError> {
        self.read_obj_at_with(inner, false)
    }

    /// [`Sh3fCatalog::read_obj_at`], with [`read_obj_lenient`](super::read_obj_lenient)'s
    /// rules when `lenient`.
    pub(crate) fn read_obj_at_with(&self, inner: &str, lenient: bool) -> Result<ObjMesh, MeshError> {
        let at = inner_path(&self.path, inner);
        let bytes = self.archive.read(inner, &at)?;
        if lenient { super::obj::read_obj_lenient(&bytes, &at) } else { read_obj(&bytes, &at) }
    }
}

/// Splits `catalog.sh3f!inner/path.obj` into the archive and the inner path.
pub(crate) fn split_piece_path(path: &Path) -> Option<(PathBuf, String)> {
    let s = path.to_str()?;
    let k = s.find(".sh3f!")?;
    Some((PathBuf::from(&s[..k + ".sh3f".len()]), s[k + ".sh3f!".len()..].to_owned()))
}

fn inner_path(archive: &Path, inner: &str) -> PathBuf {
    PathBuf::from(format!("{}!{inner}", archive.display()))
}

/// A Java `.properties` file (ISO-8859-1): `key=value` or `key: value` lines, `#`/`!` comments,
/// `\` line continuations and `\uXXXX`, `\t`, `\n`, `\\` escapes. Later keys win, as in Java.
fn parse_properties(bytes: &[u8], path: &Path) -> Result<BTreeMap<String, String>, MeshError> {
    let text: String = bytes.iter().map(|&b| char::from(b)).collect();
    let mut out = BTreeMap::new();
    let mut lines = text.lines().enumerate().peekable();
    while let Some((i, raw)) = lines.next() {
        let first = i + 1;
        let mut logical = raw.trim_start().to_owned();
        if logical.is_empty() || logical.starts_with('#') || logical.starts_with('!') {
            continue;
        }
        // An odd number of trailing backslashes continues the line.
        while logical.chars().rev().take_while(|&c| c == '\\').count() % 2 == 1 {
            logical.pop();
            match lines.next() {
                Some((_, next)) => logical.push_str(next.trim_start()),
                None => break,
            }
        }
        let split = logical.char_indices().find(|&(k, c)| (c == '=' || c == ':') && !escaped(&logical, k)).map(|(k, _)| k);
        let (key, value) = match split {
            Some(k) => (&logical[..k], &logical[k + 1..]),
            None => (logical.as_str(), ""),
        };
        let key = unescape(key.trim_end()).map_err(|m| MeshError::parse(path, Location::Line(first), m))?;
        let value = unescape(value.trim_start()).map_err(|m| MeshError::parse(path, Location::Line(first), m))?;
        out.insert(key, value);
    }
    Ok(out)
}

/// Whether the character at byte `k` follows an odd run of backslashes.
fn escaped(s: &str, k: usize) -> bool {
    s[..k].chars().rev().take_while(|&c| c == '\\').count() % 2 == 1
}

fn unescape(s: &str) -> Result<String, String> {
    let mut out = String::with_capacity(s.len());
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        if c != '\\' {
            out.push(c);
            continue;
        }
        match chars.next() {
            Some('t') => out.push('\t'),
            Some('n') => out.push('\n'),
            Some('r') => out.push('\r'),
            Some('f') => out.push('\u{c}'),
            Some('u') => {
                let hex: String = chars.by_ref().take(4).collect();
                let code = u32::from_str_radix(&hex, 16).ok().filter(|_| hex.len() == 4).ok_or_else(|| format!("bad escape `\\u{hex}`"))?;
                out.push(char::from_u32(code).unwrap_or(char::REPLACEMENT_CHARACTER));
            }
            Some(other) => out.push(other),
            None => {}
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn catalog(dir: &Path, index: &str, files: &[(&str, &str)]) -> PathBuf {
        let path = dir.join("test.sh3f");
        let mut all: Vec<(&str, &[u8])> = vec![(INDEX, index.as_bytes())];
        all.extend(files.iter().map(|(n, b)| (*n, b.as_bytes())));
        std::fs::write(&path, super::super::zip::stored_archive(&all)).unwrap();
        path
    }

    const INDEX_TEXT: &str = "# comment\nlicense=Public domain\nid#1=x#cube\nname#1=Cube \\u00e9\\\n  t\\u00e9\nmodel#1=/cube/cube.obj\ncreator#1=Someone\nname#2=Broken\nmodel#2=/broken/broken.obj\nlicense#2=CC-BY\n";

    #[test]
    fn reads_the_index_and_the_models() {
        let dir = tempfile::tempdir().unwrap();
        let cube = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n";
        let path = catalog(dir.path(), INDEX_TEXT, &[("cube/cube.obj", cube), ("broken/broken.obj", "v 0 0 0\nf 1 2 3\n")]);
        let c = Sh3fCatalog::open(&path).expect("a valid catalog");
        assert_eq!(c.license.as_deref(), Some("Public domain"));
        assert_eq!(c.pieces.len(), 2);
        let p = c.pieces[0].clone();
        assert_eq!((p.number, p.name.as_str(), p.model.as_str()), (1, "Cube été", "cube/cube.obj"));
        assert_eq!(p.creator.as_deref(), Some("Someone"));
        assert_eq!(c.pieces[1].license.as_deref(), Some("CC-BY"));
        let m = c.read_model(&p).expect("the cube parses");
        assert_eq!(m.mesh.n_faces(), 1);
        let broken = c.pieces[1].clone();
        let e = c.read_model(&broken).expect_err("index 3 of 1 vertex").to_string();
        assert!(e.contains("test.sh3f!broken/broken.obj") && e.contains("line 2"), "{e}");
    }

    #[test]
    fn bad_archives_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let not_zip = dir.path().join("plain.sh3f");
        std::fs::write(&not_zip, b"not a zip").unwrap();
        assert!(Sh3fCatalog::open(&not_zip).unwrap_err().to_string().contains("not a zip archive"));
        assert!(matches!(Sh3fCatalog::open(&dir.path().join("absent.sh3f")), Err(MeshError::Io { .. })));
        let no_name = catalog(dir.path(), "model#3=/a.obj\n", &[]);
        assert!(Sh3fCatalog::open(&no_name).unwrap_err().to_string().contains("piece 3"));
        assert_eq!(split_piece_path(Path::new("/d/x.sh3f!a/b.obj")), Some((PathBuf::from("/d/x.sh3f"), "a/b.obj".to_owned())));
        assert_eq!(split_piece_path(Path::new("/d/x.obj")), None);
        let missing = catalog(dir.path(), "name#1=A\nmodel#1=/a.obj\n", &[]);
        let c = Sh3fCatalog::open(&missing).expect("the index is fine");
        let piece = c.pieces[0].clone();
        assert!(c.read_model(&piece).unwrap_err().to_string().contains("test.sh3f!a.obj"));
    }
}
