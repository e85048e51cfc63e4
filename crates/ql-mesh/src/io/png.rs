//! A PNG encoder for renders: 8-bit RGB, one zlib stream of fixed-Huffman deflate with LZ77
//! matches against the previous pixel and the row above (what flat-shaded renders repeat), so
//! no compression library is needed.

use std::io::Write;

use super::zip::crc32;

/// Writes `rgb` (`width × height × 3` bytes, row-major) as a PNG.
///
/// # Errors
/// The writer's I/O errors; [`std::io::ErrorKind::InvalidInput`] if the buffer's size does not
/// match the dimensions or a dimension is zero.
pub fn write_png(out: &mut impl Write, width: usize, height: usize, rgb: &[u8]) -> std::io::Result<()> {
    if width == 0 || height == 0 || rgb.len() != width * height * 3 || width > u32::MAX as usize / 4 || height > u32::MAX as usize {
        return Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("{} bytes are not a {width}×{height} RGB image", rgb.len())));
    }
    let stride = 1 + 3 * width;
    let mut raw = Vec::with_capacity(stride * height);
    for row in rgb.chunks(3 * width) {
        raw.push(0); // filter type: none
        raw.extend_from_slice(row);
    }
    out.write_all(b"\x89PNG\r\n\x1a\n")?;
    let mut ihdr = Vec::with_capacity(13);
    ihdr.extend((width as u32).to_be_bytes());
    ihdr.extend((height as u32).to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]); // 8 bits, RGB, deflate, no filter method, no interlace
    chunk(out, b"IHDR", &ihdr)?;
    chunk(out, b"IDAT", &zlib(&raw, stride))?;
    chunk(out, b"IEND", &[])
}

fn chunk(out: &mut impl Write, kind: &[u8; 4], data: &[u8]) -> std::io::Result<()> {
    out.write_all(&(data.len() as u32).to_be_bytes())?;
    let mut body = Vec::with_capacity(4 + data.len());
    body.extend_from_slice(kind);
    body.extend_from_slice(data);
    out.write_all(&body)?;
    out.write_all(&crc32(&body).to_be_bytes())
}

/// Bits written least-significant first, as deflate packs them.
struct Bits {
    out: Vec<u8>,
    acc: u64,
    n: u32,
}

impl Bits {
    fn put(&mut self, value: u32, count: u32) {
        self.acc |= u64::from(value) << self.n;
        self.n += count;
        while self.n >= 8 {
            self.out.push(self.acc as u8);
            self.acc >>= 8;
            self.n -= 8;
        }
    }

    /// A Huffman code, which deflate stores most-significant bit first.
    fn code(&mut self, code: u32, len: u32) {
        self.put(code.reverse_bits() >> (32 - len), len);
    }

    fn finish(mut self) -> Vec<u8> {
        if self.n > 0 {
            self.out.push(self.acc as u8);
        }
        self.out
    }
}

/// The fixed literal/length code of symbol `s` (RFC 1951, 3.2.6).
fn literal(bits: &mut Bits, s: u32) {
    match s {
        0..=143 => bits.code(0x30 + s, 8),
        144..=255 => bits.code(0x190 + s - 144, 9),
        256..=279 => bits.code(s - 256, 7),
        _ => bits.code(0xC0 + s - 280, 8),
    }
}

const LENGTH_BASE: [u16; 29] = [3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31, 35, 43, 51, 59, 67, 83, 99, 115, 131, 163, 195, 227, 258];
const LENGTH_EXTRA: [u8; 29] = [0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0];
const DIST_BASE: [u16; 30] = [1, 2, 3, 4, 5, 7, 9, 13, 17, 25, 33, 49, 65, 97, 129, 193, 257, 385, 513, 769, 1025, 1537, 2049, 3073, 4097, 6145, 8193, 12289, 16385, 24577];
const DIST_EXTRA: [u8; 30] = [0, 0, 0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 8, 8, 9, 9, 10, 10, 11, 11, 12, 12, 13, 13];

fn matched(bits: &mut Bits, len: usize, dist: usize) {
    let l = LENGTH_BASE.iter().rposition(|&b| usize::from(b) <= len).expect("len ≥ 3");
    literal(bits, 257 + l as u32);
    bits.put((len - usize::from(LENGTH_BASE[l])) as u32, u32::from(LENGTH_EXTRA[l]));
    let d = DIST_BASE.iter().rposition(|&b| usize::from(b) <= dist).expect("dist ≥ 1");
    bits.code(d as u32, 5);
    bits.put((dist - usize::from(DIST_BASE[d])) as u32, u32::from(DIST_EXTRA[d]));
}

/// A zlib stream of one fixed-Huffman block; matches at distance 3 (the previous pixel) and
/// `stride` (the row above), the longer one, greedily.
fn zlib(data: &[u8], stride: usize) -> Vec<u8> {
    let mut bits = Bits { out: vec![0x78, 0x01], acc: 0, n: 0 };
    bits.put(1, 1); // final block
    bits.put(1, 2); // fixed Huffman codes
    let mut i = 0;
    while i < data.len() {
        let run = |d: usize| -> usize {
            if d > i || d > 32_768 {
                return 0;
            }
            let max = (data.len() - i).min(258);
            (0..max).take_while(|&k| data[i + k] == data[i + k - d]).count()
        };
        let (len, dist) = [3, stride].into_iter().map(|d| (run(d), d)).max_by_key(|&(l, d)| (l, std::cmp::Reverse(d))).unwrap_or((0, 0));
        if len >= 3 {
            matched(&mut bits, len, dist);
            i += len;
        } else {
            literal(&mut bits, u32::from(data[i]));
            i += 1;
        }
    }
    literal(&mut bits, 256);
    let mut out = bits.finish();
    let (mut a, mut b) = (1u32, 0u32);
    for &byte in data {
        a = (a + u32::from(byte)) % 65_521;
        b = (b + a) % 65_521;
    }
    out.extend(((b << 16) | a).to_be_bytes());
    out
}

#[cfg(test)]
mod tests {
    use miniz_oxide::inflate::TINFLStatus;
    use miniz_oxide::inflate::core::{DecompressorOxide, decompress, inflate_flags};

    use super::*;

    fn inflate_zlib(stream: &[u8], size: usize) -> Vec<u8> {
        let mut out = vec![0u8; size + 16];
        let mut state = Box::new(DecompressorOxide::new());
        let flags = inflate_flags::TINFL_FLAG_PARSE_ZLIB_HEADER | inflate_flags::TINFL_FLAG_USING_NON_WRAPPING_OUTPUT_BUF;
        let (status, _, written) = decompress(&mut state, stream, &mut out, 0, flags);
        assert_eq!(status, TINFLStatus::Done);
        out.truncate(written);
        out
    }

    #[test]
    fn the_stream_inflates_back_exactly() {
        // Runs, repeated rows, every byte value and lengths past the longest match.
        let width = 37;
        let stride = 1 + 3 * width;
        let mut data = Vec::new();
        for row in 0..40u32 {
            data.push(0);
            for x in 0..3 * width as u32 {
                data.push(match row % 4 {
                    0 => 200,
                    1 => (x * 7 + row) as u8,
                    _ => (x / 9) as u8,
                });
            }
        }
        data.extend((0..=255u8).cycle().take(1000));
        data.extend(std::iter::repeat_n(9u8, 1000));
        let z = zlib(&data, stride);
        assert_eq!(inflate_zlib(&z, data.len()), data);
        assert!(z.len() < data.len() / 2, "{} of {}", z.len(), data.len());
        assert_eq!(inflate_zlib(&zlib(&[], stride), 0), Vec::<u8>::new());
    }

    #[test]
    fn png_chunks_and_size_checks() {
        let (w, h) = (5, 3);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 13) as u8).collect();
        let mut png = Vec::new();
        write_png(&mut png, w, h, &rgb).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let mut at = 8;
        let mut kinds = Vec::new();
        while at < png.len() {
            let len = u32::from_be_bytes(png[at..at + 4].try_into().unwrap()) as usize;
            let crc = u32::from_be_bytes(png[at + 8 + len..at + 12 + len].try_into().unwrap());
            assert_eq!(crc32(&png[at + 4..at + 8 + len]), crc);
            kinds.push(png[at + 4..at + 8].to_vec());
            if &png[at + 4..at + 8] == b"IDAT" {
                let raw = inflate_zlib(&png[at + 8..at + 8 + len], h * (1 + 3 * w));
                let pixels: Vec<u8> = raw.chunks(1 + 3 * w).flat_map(|r| r[1..].to_vec()).collect();
                assert_eq!(pixels, rgb);
            }
            at += 12 + len;
        }
        assert_eq!(kinds, [b"IHDR".to_vec(), b"IDAT".to_vec(), b"IEND".to_vec()]);
        assert!(write_png(&mut Vec::new(), 4, 4, &rgb).is_err());
        assert!(write_png(&mut Vec::new(), 0, 0, &[]).is_err());
    }
}
