//! The part of the zip format that catalogs use: the central directory, stored (method 0) and
//! deflated (method 8) entries, CRC-32 checked. No ZIP64, encryption or multi-disk archives
//! (each is an error that says so). Inflate is `miniz_oxide`'s.

use std::path::Path;

use miniz_oxide::inflate::TINFLStatus;
use miniz_oxide::inflate::core::{DecompressorOxide, decompress, inflate_flags};

use crate::{Location, MeshError};

/// One file of an archive, from its central-directory record.
#[derive(Clone, Debug)]
struct Entry {
    name: String,
    method: u16,
    flags: u16,
    crc: u32,
    compressed: usize,
    size: usize,
    local_offset: usize,
}

/// An archive held in memory with its directory.
#[derive(Clone, Debug)]
pub(crate) struct Zip {
    bytes: Vec<u8>,
    entries: Vec<Entry>,
}

/// Entries larger than this are refused (a furniture model is a few MB; this bounds memory on
/// a corrupt size field).
const MAX_ENTRY: usize = 1 << 30;

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(at..at + 2)?.try_into().ok()?))
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

impl Zip {
    /// Reads the directory of `bytes`; `path` names the archive in errors.
    pub(crate) fn parse(bytes: Vec<u8>, path: &Path) -> Result<Self, MeshError> {
        let err = |at: usize, m: String| MeshError::parse(path, Location::Byte(at as u64), m);
        // The end-of-central-directory record: 22 bytes plus a comment of up to 65,535.
        let lowest = bytes.len().saturating_sub(22 + 65_535);
        let eocd = (lowest..=bytes.len().saturating_sub(22))
            .rev()
            .find(|&i| u32_at(&bytes, i) == Some(0x0605_4b50))
            .ok_or_else(|| MeshError::parse(path, Location::File, "not a zip archive: no end-of-central-directory record"))?;
        let field = |off: usize| u16_at(&bytes, eocd + off).ok_or_else(|| err(eocd, "truncated end record".into()));
        let (disk, n_entries) = (field(4)?, field(10)?);
        let dir_size = u32_at(&bytes, eocd + 12).ok_or_else(|| err(eocd, "truncated end record".into()))? as usize;
        let dir_offset = u32_at(&bytes, eocd + 16).ok_or_else(|| err(eocd, "truncated end record".into()))? as usize;
        if disk != 0 {
            return Err(err(eocd, "multi-disk archives are not supported".into()));
        }
        if n_entries == 0xFFFF || dir_offset == 0xFFFF_FFFF {
            return Err(err(eocd, "ZIP64 archives are not supported".into()));
        }
        if dir_offset.checked_add(dir_size).is_none_or(|end| end > eocd) {
            return Err(err(eocd, format!("the central directory ({dir_size} bytes at {dir_offset}) lies outside the file")));
        }
        let mut entries = Vec::with_capacity(usize::from(n_entries));
        let mut at = dir_offset;
        for k in 0..n_entries {
            if u32_at(&bytes, at) != Some(0x0201_4b50) {
                return Err(err(at, format!("central-directory record {k} has a bad signature")));
            }
            let r = |off: usize| u16_at(&bytes, at + off).ok_or_else(|| err(at, format!("central-directory record {k} is truncated")));
            let r32 = |off: usize| u32_at(&bytes, at + off).ok_or_else(|| err(at, format!("central-directory record {k} is truncated")));
            let (flags, method) = (r(8)?, r(10)?);
            let (crc, compressed, size) = (r32(16)?, r32(20)? as usize, r32(24)? as usize);
            let (name_len, extra_len, comment_len) = (usize::from(r(28)?), usize::from(r(30)?), usize::from(r(32)?));
            let local_offset = r32(42)? as usize;
            let name = bytes.get(at + 46..at + 46 + name_len).ok_or_else(|| err(at, format!("central-directory record {k}: its name is truncated")))?;
            entries.push(Entry { name: String::from_utf8_lossy(name).into_owned(), method, flags, crc, compressed, size, local_offset });
            at += 46 + name_len + extra_len + comment_len;
        }
        Ok(Self { bytes, entries })
    }

    /// The names of every entry, in directory order.
    #[cfg(test)]
    pub(crate) fn names(&self) -> impl Iterator<Item = &str> {
        self.entries.iter().map(|e| e.name.as_str())
    }

    /// The contents of entry `name`; `at` names it in errors.
    pub(crate) fn read(&self, name: &str, at: &Path) -> Result<Vec<u8>, MeshError> {
        let err = |m: String| MeshError::parse(at, Location::File, m);
        let e = self.entries.iter().find(|e| e.name == name).ok_or_else(|| err("not in the archive".into()))?;
        if e.flags & 1 != 0 {
            return Err(err("encrypted entries are not supported".into()));
        }
        if e.size > MAX_ENTRY {
            return Err(err(format!("{} bytes uncompressed, more than the {MAX_ENTRY} allowed", e.size)));
        }
        let h = e.local_offset;
        if u32_at(&self.bytes, h) != Some(0x0403_4b50) {
            return Err(err(format!("bad local header at byte {h}")));
        }
        let name_len = usize::from(u16_at(&self.bytes, h + 26).unwrap_or(0));
        let extra_len = usize::from(u16_at(&self.bytes, h + 28).unwrap_or(0));
        let start = h + 30 + name_len + extra_len;
        let data = self.bytes.get(start..start + e.compressed).ok_or_else(|| err(format!("its {} compressed bytes run past the end of the archive", e.compressed)))?;
        let out = match e.method {
            0 => data.to_vec(),
            8 => inflate(data, e.size).map_err(err)?,
            m => return Err(err(format!("compression method {m} is not supported (only stored and deflate)"))),
        };
        if out.len() != e.size {
            return Err(err(format!("{} bytes, but the directory says {}", out.len(), e.size)));
        }
        let crc = crc32(&out);
        if crc != e.crc {
            return Err(err(format!("CRC-32 {crc:08x}, but the directory says {:08x}: the archive is damaged", e.crc)));
        }
        Ok(out)
    }
}

/// Raw DEFLATE into a buffer of the size the directory gives.
fn inflate(data: &[u8], size: usize) -> Result<Vec<u8>, String> {
    let mut out = vec![0u8; size];
    let mut state = Box::new(DecompressorOxide::new());
    let (status, _, written) = decompress(&mut state, data, &mut out, 0, inflate_flags::TINFL_FLAG_USING_NON_WRAPPING_OUTPUT_BUF);
    match status {
        TINFLStatus::Done => {
            out.truncate(written);
            Ok(out)
        }
        TINFLStatus::HasMoreOutput => Err(format!("inflates to more than the {size} bytes the directory says")),
        other => Err(format!("cannot inflate it: {other:?}")),
    }
}

/// CRC-32 (IEEE, reflected), as zip stores it.
pub(crate) fn crc32(bytes: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    !bytes.iter().fold(!0u32, |c, &b| TABLE[((c ^ u32::from(b)) & 0xFF) as usize] ^ (c >> 8))
}

/// A stored (uncompressed) archive of `files`: what the tests build catalogs with.
#[cfg(test)]
pub(crate) fn stored_archive(files: &[(&str, &[u8])]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut dir = Vec::new();
    for (name, data) in files {
        let offset = out.len() as u32;
        let (crc, len, name_len) = (crc32(data), data.len() as u32, name.len() as u16);
        out.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        out.extend_from_slice(&[20, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
        for v in [crc, len, len] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&name_len.to_le_bytes());
        out.extend_from_slice(&0u16.to_le_bytes());
        out.extend_from_slice(name.as_bytes());
        out.extend_from_slice(data);
        dir.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
        dir.extend_from_slice(&[20, 0, 20, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
        for v in [crc, len, len] {
            dir.extend_from_slice(&v.to_le_bytes());
        }
        dir.extend_from_slice(&name_len.to_le_bytes());
        dir.extend_from_slice(&[0; 12]);
        dir.extend_from_slice(&offset.to_le_bytes());
        dir.extend_from_slice(name.as_bytes());
    }
    let (dir_offset, dir_size, n) = (out.len() as u32, dir.len() as u32, files.len() as u16);
    out.extend_from_slice(&dir);
    out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
    out.extend_from_slice(&[0, 0, 0, 0]);
    out.extend_from_slice(&n.to_le_bytes());
    out.extend_from_slice(&n.to_le_bytes());
    out.extend_from_slice(&dir_size.to_le_bytes());
    out.extend_from_slice(&dir_offset.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_matches_the_standard_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn stored_entries_round_trip_and_damage_is_caught() {
        let bytes = stored_archive(&[("a.txt", b"hello"), ("dir/b.obj", b"v 0 0 0\n")]);
        let z = Zip::parse(bytes.clone(), Path::new("t.zip")).expect("valid");
        assert_eq!(z.names().collect::<Vec<_>>(), ["a.txt", "dir/b.obj"]);
        assert_eq!(z.read("dir/b.obj", Path::new("t.zip!dir/b.obj")).unwrap(), b"v 0 0 0\n");
        assert!(z.read("missing", Path::new("t.zip!missing")).unwrap_err().to_string().contains("not in the archive"));
        let mut damaged = bytes;
        let at = damaged.windows(5).position(|w| w == b"hello").unwrap();
        damaged[at] = b'j';
        let z = Zip::parse(damaged, Path::new("t.zip")).expect("the directory is intact");
        assert!(z.read("a.txt", Path::new("t.zip!a.txt")).unwrap_err().to_string().contains("CRC-32"));
        assert!(Zip::parse(b"PK no".to_vec(), Path::new("t.zip")).is_err());
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut rng = crate::Rng::seed_from_u64(3);
        let good = stored_archive(&[("a", b"abc")]);
        for _ in 0..2000 {
            let mut b = good.clone();
            for _ in 0..1 + rng.below(4) {
                let i = rng.below(b.len() as u64) as usize;
                b[i] = rng.below(256) as u8;
            }
            b.truncate(rng.below(b.len() as u64 + 1) as usize);
            if let Ok(z) = Zip::parse(b, Path::new("r.zip")) {
                let _ = z.read("a", Path::new("r.zip!a"));
            }
        }
    }
}
