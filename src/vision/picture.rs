//! The size guard on pictures a user hands pickcell: width and height read
//! from the file's header (PNG, JPEG, BMP, TIFF, PNM), and a picture above
//! [`MAX_PICTURE_PIXELS`] or [`MAX_PICTURE_SIDE`] refused before anything
//! decodes it. A 10000x10000 PNG otherwise takes about a minute and over
//! 20 GB of memory to locate objects in.
//!
//! Every loader of a user's picture goes through [`check_picture`]:
//! [`super::source::read_bgr`] (locate, calibrate, sift-model, image-file
//! camera sources, table-surface pictures, U-Net frames and snapshots) and
//! [`super::source::read_rgb`] (dataset images, labelme imports).

use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;

use super::VisionError;

/// The most pixels a picture may have: 40 megapixels (a 7300x5470 photo).
pub const MAX_PICTURE_PIXELS: u64 = 40_000_000;
/// The longest side a picture may have (px).
pub const MAX_PICTURE_SIDE: u32 = 16_384;

/// A picture's format and size, from its header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PictureSize {
    pub format: &'static str,
    pub width: u32,
    pub height: u32,
}

impl PictureSize {
    pub fn pixels(&self) -> u64 {
        u64::from(self.width) * u64::from(self.height)
    }
}

/// Why a header could not be read.
enum HeaderError {
    Io(std::io::Error),
    /// not one of the formats read here
    Unknown,
    /// the format is known but its header is damaged or cut short
    Bad(String),
}

impl From<std::io::Error> for HeaderError {
    fn from(e: std::io::Error) -> Self {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            HeaderError::Bad("its header is cut short".into())
        } else {
            HeaderError::Io(e)
        }
    }
}

fn bad(s: &str) -> HeaderError {
    HeaderError::Bad(s.into())
}

fn be16(b: &[u8]) -> u32 {
    u32::from(u16::from_be_bytes([b[0], b[1]]))
}

/// Read a picture's size from its header, without decoding it.
pub fn picture_size(path: &Path) -> Result<PictureSize, VisionError> {
    let err = |reason: String| VisionError::Image {
        path: path.to_path_buf(),
        reason,
    };
    if !path.is_file() {
        return Err(err("no such file".into()));
    }
    let file = File::open(path).map_err(|e| err(format!("cannot open: {e}")))?;
    let mut r = BufReader::new(file);
    header(&mut r).map_err(|e| match e {
        HeaderError::Io(e) => err(format!("cannot read: {e}")),
        HeaderError::Unknown => err(
            "not a picture pickcell reads (PNG, JPEG, BMP, TIFF or PPM/PGM, by its first bytes)"
                .into(),
        ),
        HeaderError::Bad(why) => err(format!("not a readable picture: {why}")),
    })
}

/// Refuse a picture above [`MAX_PICTURE_PIXELS`] or [`MAX_PICTURE_SIDE`],
/// or one whose header says it has no pixels, from its header alone.
pub fn check_picture(path: &Path) -> Result<PictureSize, VisionError> {
    let s = picture_size(path)?;
    let err = |reason: String| VisionError::Image {
        path: path.to_path_buf(),
        reason,
    };
    if s.width == 0 || s.height == 0 {
        return Err(err(format!(
            "its {} header says {}x{} px: no pixels",
            s.format, s.width, s.height
        )));
    }
    if s.pixels() > MAX_PICTURE_PIXELS || s.width.max(s.height) > MAX_PICTURE_SIDE {
        return Err(err(format!(
            "{}x{} px ({:.1} megapixels) is too large: pickcell reads pictures of at most {} megapixels and {} px a side; scale it down first",
            s.width,
            s.height,
            s.pixels() as f64 / 1e6,
            MAX_PICTURE_PIXELS / 1_000_000,
            MAX_PICTURE_SIDE
        )));
    }
    Ok(s)
}

fn header<R: Read + Seek>(r: &mut R) -> Result<PictureSize, HeaderError> {
    let mut magic = [0u8; 4];
    let n = read_some(r, &mut magic)?;
    let magic = &magic[..n];
    r.seek(SeekFrom::Start(0))?;
    let size = |format, width, height| PictureSize {
        format,
        width,
        height,
    };
    if magic.starts_with(b"\x89PNG") {
        let mut b = [0u8; 24];
        r.read_exact(&mut b)?;
        if &b[..8] != b"\x89PNG\r\n\x1a\n" || &b[12..16] != b"IHDR" {
            return Err(bad("a PNG without its IHDR chunk first"));
        }
        let w = u32::from_be_bytes([b[16], b[17], b[18], b[19]]);
        let h = u32::from_be_bytes([b[20], b[21], b[22], b[23]]);
        Ok(size("PNG", w, h))
    } else if magic.starts_with(&[0xFF, 0xD8]) {
        let (w, h) = jpeg(r)?;
        Ok(size("JPEG", w, h))
    } else if magic.starts_with(b"BM") {
        let mut b = [0u8; 26];
        r.read_exact(&mut b)?;
        let dib = u32::from_le_bytes([b[14], b[15], b[16], b[17]]);
        let (w, h) = if dib == 12 {
            (
                u32::from(u16::from_le_bytes([b[18], b[19]])),
                u32::from(u16::from_le_bytes([b[20], b[21]])),
            )
        } else {
            (
                i32::from_le_bytes([b[18], b[19], b[20], b[21]]).unsigned_abs(),
                i32::from_le_bytes([b[22], b[23], b[24], b[25]]).unsigned_abs(),
            )
        };
        Ok(size("BMP", w, h))
    } else if magic.starts_with(b"II*\0") || magic.starts_with(b"MM\0*") {
        let (w, h) = tiff(r, magic[0] == b'I')?;
        Ok(size("TIFF", w, h))
    } else if magic.len() >= 2 && magic[0] == b'P' && (b'1'..=b'6').contains(&magic[1]) {
        let (w, h) = pnm(r)?;
        Ok(size("PNM", w, h))
    } else {
        Err(HeaderError::Unknown)
    }
}

/// Fill as much of `buf` as the file has.
fn read_some<R: Read>(r: &mut R, buf: &mut [u8]) -> Result<usize, HeaderError> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(HeaderError::Io(e)),
        }
    }
    Ok(n)
}

/// Walk the JPEG markers to the first start-of-frame.
fn jpeg<R: Read + Seek>(r: &mut R) -> Result<(u32, u32), HeaderError> {
    r.seek(SeekFrom::Start(2))?;
    for _ in 0..10_000 {
        let mut b = [0u8; 1];
        r.read_exact(&mut b)?;
        if b[0] != 0xFF {
            return Err(bad("a JPEG marker is missing"));
        }
        let mut m = 0xFF;
        while m == 0xFF {
            r.read_exact(&mut b)?;
            m = b[0];
        }
        match m {
            // markers without a length
            0x01 | 0xD0..=0xD7 => continue,
            0xD9 | 0xDA => return Err(bad("a JPEG without a frame header")),
            _ => {}
        }
        let mut len = [0u8; 2];
        r.read_exact(&mut len)?;
        let len = be16(&len);
        if len < 2 {
            return Err(bad("a JPEG segment of negative length"));
        }
        let is_sof = matches!(m, 0xC0..=0xCF) && !matches!(m, 0xC4 | 0xC8 | 0xCC);
        if is_sof {
            let mut f = [0u8; 5];
            r.read_exact(&mut f)?;
            return Ok((be16(&f[3..5]), be16(&f[1..3])));
        }
        r.seek(SeekFrom::Current(i64::from(len) - 2))?;
    }
    Err(bad("a JPEG with too many segments before its frame header"))
}

/// The first image file directory's width and length tags.
fn tiff<R: Read + Seek>(r: &mut R, little: bool) -> Result<(u32, u32), HeaderError> {
    let u16_ = |b: &[u8]| {
        u32::from(if little {
            u16::from_le_bytes([b[0], b[1]])
        } else {
            u16::from_be_bytes([b[0], b[1]])
        })
    };
    let u32_ = |b: &[u8]| {
        if little {
            u32::from_le_bytes([b[0], b[1], b[2], b[3]])
        } else {
            u32::from_be_bytes([b[0], b[1], b[2], b[3]])
        }
    };
    let mut h = [0u8; 8];
    r.read_exact(&mut h)?;
    r.seek(SeekFrom::Start(u64::from(u32_(&h[4..8]))))?;
    let mut c = [0u8; 2];
    r.read_exact(&mut c)?;
    let (mut w, mut ht) = (None, None);
    for _ in 0..u16_(&c) {
        let mut e = [0u8; 12];
        r.read_exact(&mut e)?;
        let value = match u16_(&e[2..4]) {
            3 => u16_(&e[8..10]),
            4 => u32_(&e[8..12]),
            _ => continue,
        };
        match u16_(&e[0..2]) {
            256 => w = Some(value),
            257 => ht = Some(value),
            _ => {}
        }
    }
    match (w, ht) {
        (Some(w), Some(h)) => Ok((w, h)),
        _ => Err(bad("a TIFF without its width and length")),
    }
}

/// `P1`..`P6`, then width and height as text (with `#` comments).
fn pnm<R: Read>(r: &mut R) -> Result<(u32, u32), HeaderError> {
    let mut buf = vec![0u8; 4096];
    let n = read_some(r, &mut buf)?;
    let text = String::from_utf8_lossy(&buf[2..n]);
    let mut numbers = text
        .lines()
        .map(|l| l.split('#').next().unwrap_or(""))
        .flat_map(str::split_whitespace);
    let mut next = || -> Result<u32, HeaderError> {
        numbers
            .next()
            .and_then(|t| t.parse().ok())
            .ok_or_else(|| bad("a PNM header without its width and height"))
    };
    let w = next()?;
    let h = next()?;
    Ok((w, h))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn size_of(bytes: &[u8]) -> Result<PictureSize, String> {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("pic");
        std::fs::write(&p, bytes).expect("write");
        check_picture(&p).map_err(|e| e.to_string())
    }

    fn png_header(w: u32, h: u32) -> Vec<u8> {
        let mut v = b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR".to_vec();
        v.extend(w.to_be_bytes());
        v.extend(h.to_be_bytes());
        v.extend([8, 2, 0, 0, 0]);
        v
    }

    #[test]
    fn real_png_and_jpeg_headers_give_their_size() {
        let dir = tempfile::tempdir().expect("tempdir");
        let img = image::RgbImage::new(37, 21);
        for ext in ["png", "jpg", "bmp", "tif", "ppm"] {
            let p = dir.path().join(format!("a.{ext}"));
            let m = opencv::core::Mat::new_rows_cols_with_default(
                21,
                37,
                opencv::core::CV_8UC3,
                opencv::core::Scalar::all(90.0),
            )
            .expect("mat");
            crate::vision::source::write_image(&p, &m).expect("write");
            let s = check_picture(&p).expect(ext);
            assert_eq!((s.width, s.height), (37, 21), "{ext}: {s:?}");
        }
        let p = dir.path().join("b.jpeg");
        img.save(&p).expect("save");
        assert_eq!(picture_size(&p).expect("jpeg").width, 37);
    }

    #[test]
    fn large_pictures_are_refused_from_the_header() {
        let e = size_of(&png_header(10_000, 10_000)).expect_err("too large");
        assert!(e.contains("10000x10000") && e.contains("too large"), "{e}");
        let e = size_of(&png_header(20_000, 10)).expect_err("too long");
        assert!(e.contains("16384 px a side"), "{e}");
        assert!(size_of(&png_header(6000, 4000)).is_ok());
        let e = size_of(&png_header(0, 10)).expect_err("empty");
        assert!(e.contains("no pixels"), "{e}");
        // a JPEG whose start-of-frame says 20000 x 20000, after an APP0 segment
        let mut j = vec![0xFF, 0xD8, 0xFF, 0xE0, 0, 4, 1, 2, 0xFF, 0xC0, 0, 11, 8];
        j.extend(20_000u16.to_be_bytes());
        j.extend(20_000u16.to_be_bytes());
        j.extend([3, 1, 0x22, 0]);
        let e = size_of(&j).expect_err("too large");
        assert!(e.contains("20000x20000"), "{e}");
        let e = size_of(b"P6\n# a comment\n9000 9000\n255\n").expect_err("pnm");
        assert!(e.contains("9000x9000"), "{e}");
    }

    #[test]
    fn other_files_are_named_errors() {
        let e = size_of(b"hello, not a picture").expect_err("text");
        assert!(e.contains("not a picture pickcell reads"), "{e}");
        let e = size_of(&png_header(10, 10)[..14]).expect_err("cut");
        assert!(e.contains("cut short"), "{e}");
        let e = size_of(&[0xFF, 0xD8, 0xFF, 0xD9]).expect_err("no frame");
        assert!(e.contains("without a frame header"), "{e}");
    }
}
