//! Decoding of colour and depth payloads into the images frame stages work on.
//!
//! Colour becomes packed RGB8; depth becomes metres as `f32` with `0.0` meaning invalid (the
//! Kinect convention: 16UC1 zero, and 32FC1 NaN or non-positive, both map to 0). Decoding is only
//! done for frame stages; the frames table is built from message metadata alone.

use thiserror::Error;

/// A colour image, packed RGB8, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height * 3` bytes.
    pub data: Vec<u8>,
}

/// A depth image in metres, `0.0` = invalid, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` values in metres.
    pub m: Vec<f32>,
}

/// Why a payload could not be decoded.
#[derive(Debug, Error, PartialEq)]
pub enum ImageError {
    /// The encoding string is not one reachflow reads.
    #[error("unsupported {role} encoding `{encoding}`; supported: {supported}")]
    Unsupported {
        /// `colour` or `depth`.
        role: &'static str,
        /// The encoding found.
        encoding: String,
        /// What would have worked.
        supported: &'static str,
    },
    /// The bytes do not match the declared encoding or size.
    #[error("bad {role} image: {what}")]
    Corrupt {
        /// `colour` or `depth`.
        role: &'static str,
        /// What is wrong.
        what: String,
    },
}

/// Largest image reachflow decodes, in pixels (a 1080p frame is 2.1 Mpx). A corrupt header
/// asking for more is an error, not an allocation.
pub const MAX_PIXELS: u64 = 64 * 1024 * 1024;

const RGB_SUPPORTED: &str = "CompressedImage jpeg/png, Image bgr8/rgb8";
const DEPTH_SUPPORTED: &str =
    "Image 16UC1 (mm) or 32FC1 (m), CompressedImage `16UC1; png compressed`";

fn corrupt(role: &'static str, what: impl Into<String>) -> ImageError {
    ImageError::Corrupt {
        role,
        what: what.into(),
    }
}

/// The compressed format of a CompressedImage `format` string, from its payload's magic bytes
/// first (writers disagree on the string) and the string second.
pub fn compressed_kind(format: &str, data: &[u8]) -> Option<&'static str> {
    if data.starts_with(&[0xFF, 0xD8]) {
        Some("jpeg")
    } else if data.starts_with(b"\x89PNG") {
        Some("png")
    } else if format.contains("jpeg") || format.contains("jpg") {
        Some("jpeg")
    } else if format.contains("png") {
        Some("png")
    } else {
        None
    }
}

/// Width and height from a JPEG or PNG header without decoding the pixels.
pub fn compressed_size(data: &[u8]) -> Option<(u32, u32)> {
    if data.starts_with(b"\x89PNG\r\n\x1a\n") {
        let w = u32::from_be_bytes(data.get(16..20)?.try_into().ok()?);
        let h = u32::from_be_bytes(data.get(20..24)?.try_into().ok()?);
        return Some((w, h));
    }
    if !data.starts_with(&[0xFF, 0xD8]) {
        return None;
    }
    let i = jpeg_segment(data, |m| {
        matches!(m, 0xC0..=0xCF) && !matches!(m, 0xC4 | 0xC8 | 0xCC)
    })?;
    let s = data.get(i + 5..i + 9)?;
    let h = u16::from_be_bytes([s[0], s[1]]) as u32;
    let w = u16::from_be_bytes([s[2], s[3]]) as u32;
    Some((w, h))
}

/// The offset of the first JPEG marker after SOI for which `want` holds, walking the segments
/// by their lengths; `None` when the walk leaves the markers or the data ends first.
fn jpeg_segment(data: &[u8], want: impl Fn(u8) -> bool) -> Option<usize> {
    let mut i = 2usize;
    while i + 4 <= data.len() {
        if data[i] != 0xFF {
            return None;
        }
        let marker = data[i + 1];
        if marker == 0xFF {
            i += 1;
            continue;
        }
        if want(marker) {
            return Some(i);
        }
        if (0xD0..=0xD9).contains(&marker) || marker == 0x01 {
            i += 2;
            continue;
        }
        i += 2 + u16::from_be_bytes([data[i + 2], data[i + 3]]) as usize;
    }
    None
}

/// Whether the JPEG `data` has an end-of-image marker (FF D9) after the start of its first scan.
/// Inside a scan a 0xFF byte is always followed by 0x00 or a restart marker, so an FF D9 there is
/// the end of the image; one before the scan (an embedded thumbnail's) does not count.
fn ends_its_scan(data: &[u8]) -> bool {
    jpeg_segment(data, |m| m == 0xDA)
        .is_some_and(|scan| data[scan..].windows(2).rev().any(|w| w == [0xFF, 0xD9]))
}

/// Decode a CompressedImage colour payload (JPEG or PNG) to RGB8.
pub fn decode_rgb_compressed(format: &str, data: &[u8]) -> Result<RgbImage, ImageError> {
    decode_rgb_compressed_into(format, data, Vec::new())
}

/// [`decode_rgb_compressed`], decoding a JPEG into `spare` (the pixels of an image no longer
/// needed). A 1080p frame is 6 MB: a fresh buffer for every frame costs, once the allocator has
/// given the memory back, the kernel's page faults and its clearing of the pages (about 5 % of
/// a frame pass before). `spare` may have any size; it is resized and every byte overwritten,
/// so nothing of the earlier image can show.
pub fn decode_rgb_compressed_into(
    format: &str,
    data: &[u8],
    spare: Vec<u8>,
) -> Result<RgbImage, ImageError> {
    match compressed_kind(format, data) {
        Some("jpeg") => decode_jpeg(data, spare),
        Some("png") => {
            let img = decode_png(data, "colour")?;
            png_to_rgb(img)
        }
        _ => Err(ImageError::Unsupported {
            role: "colour",
            encoding: format.to_string(),
            supported: RGB_SUPPORTED,
        }),
    }
}

fn decode_jpeg(data: &[u8], mut pixels: Vec<u8>) -> Result<RgbImage, ImageError> {
    use zune_jpeg::zune_core::bytestream::ZCursor;
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    let opts = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::RGB)
        .set_max_width(16_384)
        .set_max_height(16_384);
    if let Some((w, h)) = compressed_size(data) {
        check_pixels("colour", w, h)?;
    }
    let jpeg = |e| corrupt("colour", format!("JPEG: {e:?}"));
    // The decoder fills a scan that stops short with grey and reports nothing, so a message cut
    // short would pass as a frame whose lower part is empty (no apples found there).
    if !ends_its_scan(data) {
        return Err(corrupt(
            "colour",
            "JPEG truncated: no end-of-image marker after its scan",
        ));
    }
    let mut dec = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(data), opts);
    dec.decode_headers().map_err(jpeg)?;
    let (w, h) = dec
        .dimensions()
        .ok_or_else(|| corrupt("colour", "JPEG without dimensions"))?;
    check_pixels("colour", w as u32, h as u32)?;
    let size = dec
        .output_buffer_size()
        .ok_or_else(|| corrupt("colour", "JPEG without dimensions"))?;
    if size != w * h * 3 {
        return Err(corrupt("colour", "JPEG decoded to an unexpected size"));
    }
    // Not zeroed: the decoder writes every byte of the output whenever it succeeds, also for a
    // damaged scan, so nothing of an earlier frame can show. The test
    // `every_byte_of_a_damaged_jpeg_is_written_and_a_cut_one_is_refused` holds the decoder to
    // that; zeroing 6 MB a frame cost 3 % of the frame pass.
    pixels.resize(size, 0);
    dec.decode_into(&mut pixels).map_err(jpeg)?;
    Ok(RgbImage {
        width: w as u32,
        height: h as u32,
        data: pixels,
    })
}

struct PngPixels {
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    buf: Vec<u8>,
}

fn decode_png(data: &[u8], role: &'static str) -> Result<PngPixels, ImageError> {
    let mut dec = png::Decoder::new(std::io::Cursor::new(data));
    dec.set_transformations(png::Transformations::EXPAND);
    let mut reader = dec
        .read_info()
        .map_err(|e| corrupt(role, format!("PNG: {e}")))?;
    let (w, h) = (reader.info().width, reader.info().height);
    check_pixels(role, w, h)?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| corrupt(role, "PNG too large"))?;
    let mut buf = Vec::new();
    buf.try_reserve_exact(size)
        .map_err(|_| corrupt(role, format!("PNG of {w}x{h} does not fit in memory")))?;
    buf.resize(size, 0);
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| corrupt(role, format!("PNG: {e}")))?;
    buf.truncate(info.buffer_size());
    Ok(PngPixels {
        width: info.width,
        height: info.height,
        color: info.color_type,
        depth: info.bit_depth,
        buf,
    })
}

fn png_to_rgb(p: PngPixels) -> Result<RgbImage, ImageError> {
    let n = p.width as usize * p.height as usize;
    let data = match (p.color, p.depth) {
        (png::ColorType::Rgb, png::BitDepth::Eight) => p.buf,
        (png::ColorType::Rgba, png::BitDepth::Eight) => p
            .buf
            .chunks_exact(4)
            .flat_map(|c| [c[0], c[1], c[2]])
            .collect(),
        (png::ColorType::Grayscale, png::BitDepth::Eight) => {
            p.buf.iter().flat_map(|&g| [g, g, g]).collect()
        }
        (c, d) => {
            return Err(corrupt(
                "colour",
                format!("PNG colour type {c:?} at {d:?} bits is not RGB8"),
            ));
        }
    };
    if data.len() != n * 3 {
        return Err(corrupt("colour", "PNG decoded to an unexpected size"));
    }
    Ok(RgbImage {
        width: p.width,
        height: p.height,
        data,
    })
}

fn check_pixels(role: &'static str, w: u32, h: u32) -> Result<(), ImageError> {
    if w == 0 || h == 0 {
        return Err(corrupt(role, format!("image size {w}x{h} is empty")));
    }
    if u64::from(w) * u64::from(h) > MAX_PIXELS {
        return Err(corrupt(
            role,
            format!("image size {w}x{h} exceeds the {MAX_PIXELS}-pixel limit"),
        ));
    }
    Ok(())
}

/// Decode a raw sensor_msgs/Image colour payload (`bgr8` or `rgb8`).
pub fn decode_rgb_raw(
    encoding: &str,
    width: u32,
    height: u32,
    step: u32,
    data: &[u8],
) -> Result<RgbImage, ImageError> {
    let bgr = match encoding {
        "bgr8" => true,
        "rgb8" => false,
        other => {
            return Err(ImageError::Unsupported {
                role: "colour",
                encoding: other.to_string(),
                supported: RGB_SUPPORTED,
            });
        }
    };
    check_pixels("colour", width, height)?;
    let row = width as usize * 3;
    let step = step as usize;
    if step < row || data.len() < step * height as usize {
        return Err(corrupt(
            "colour",
            format!(
                "{width}x{height} {encoding} needs {} bytes with step {step}, payload has {}",
                step * height as usize,
                data.len()
            ),
        ));
    }
    let mut out = Vec::with_capacity(row * height as usize);
    for r in data.chunks(step).take(height as usize) {
        for px in r[..row].chunks_exact(3) {
            if bgr {
                out.extend_from_slice(&[px[2], px[1], px[0]]);
            } else {
                out.extend_from_slice(px);
            }
        }
    }
    Ok(RgbImage {
        width,
        height,
        data: out,
    })
}

/// Decode a raw sensor_msgs/Image depth payload (`16UC1` millimetres or `32FC1` metres).
pub fn decode_depth_raw(
    encoding: &str,
    width: u32,
    height: u32,
    step: u32,
    big_endian: bool,
    data: &[u8],
) -> Result<DepthImage, ImageError> {
    let bpp = match encoding {
        "16UC1" | "mono16" => 2usize,
        "32FC1" => 4usize,
        other => {
            return Err(ImageError::Unsupported {
                role: "depth",
                encoding: other.to_string(),
                supported: DEPTH_SUPPORTED,
            });
        }
    };
    check_pixels("depth", width, height)?;
    let row = width as usize * bpp;
    let step = step as usize;
    if step < row || data.len() < step * height as usize {
        return Err(corrupt(
            "depth",
            format!(
                "{width}x{height} {encoding} needs {} bytes with step {step}, payload has {}",
                step * height as usize,
                data.len()
            ),
        ));
    }
    let mut m = Vec::with_capacity(width as usize * height as usize);
    for r in data.chunks(step).take(height as usize) {
        let r = &r[..row];
        if bpp == 2 {
            for b in r.chunks_exact(2) {
                let v = if big_endian {
                    u16::from_be_bytes([b[0], b[1]])
                } else {
                    u16::from_le_bytes([b[0], b[1]])
                };
                m.push(v as f32 * 0.001);
            }
        } else {
            for b in r.chunks_exact(4) {
                let a = [b[0], b[1], b[2], b[3]];
                let v = if big_endian {
                    f32::from_be_bytes(a)
                } else {
                    f32::from_le_bytes(a)
                };
                m.push(if v.is_finite() && v > 0.0 { v } else { 0.0 });
            }
        }
    }
    Ok(DepthImage { width, height, m })
}

/// Decode a CompressedImage depth payload: a 16-bit greyscale PNG in millimetres, optionally
/// behind the 12-byte header of ROS's compressed_depth_image_transport.
pub fn decode_depth_compressed(format: &str, data: &[u8]) -> Result<DepthImage, ImageError> {
    let png_data = if data.starts_with(b"\x89PNG") {
        data
    } else if data.get(12..16) == Some(b"\x89PNG") {
        &data[12..]
    } else {
        return Err(ImageError::Unsupported {
            role: "depth",
            encoding: format.to_string(),
            supported: DEPTH_SUPPORTED,
        });
    };
    let p = decode_png(png_data, "depth")?;
    if p.color != png::ColorType::Grayscale || p.depth != png::BitDepth::Sixteen {
        return Err(corrupt(
            "depth",
            format!(
                "PNG is {:?} at {:?} bits; 16-bit greyscale (mm) is needed",
                p.color, p.depth
            ),
        ));
    }
    let m: Vec<f32> = p
        .buf
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]) as f32 * 0.001)
        .collect();
    if m.len() != p.width as usize * p.height as usize {
        return Err(corrupt("depth", "PNG decoded to an unexpected size"));
    }
    Ok(DepthImage {
        width: p.width,
        height: p.height,
        m,
    })
}

/// Encode a 16-bit greyscale PNG (big-endian samples, as PNG stores them) of depth in mm.
pub fn encode_depth_png(width: u32, height: u32, mm: &[u16]) -> Result<Vec<u8>, ImageError> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        let mut w = enc
            .write_header()
            .map_err(|e| corrupt("depth", format!("PNG encode: {e}")))?;
        let bytes: Vec<u8> = mm.iter().flat_map(|v| v.to_be_bytes()).collect();
        w.write_image_data(&bytes)
            .map_err(|e| corrupt("depth", format!("PNG encode: {e}")))?;
    }
    Ok(out)
}

/// Encode RGB8 as JPEG at `quality` (1–100).
pub fn encode_jpeg(img: &RgbImage, quality: u8) -> Result<Vec<u8>, ImageError> {
    let mut out = Vec::new();
    let enc = jpeg_encoder::Encoder::new(&mut out, quality);
    let (w, h) = (
        u16::try_from(img.width).map_err(|_| corrupt("colour", "too wide for JPEG"))?,
        u16::try_from(img.height).map_err(|_| corrupt("colour", "too tall for JPEG"))?,
    );
    enc.encode(&img.data, w, h, jpeg_encoder::ColorType::Rgb)
        .map_err(|e| corrupt("colour", format!("JPEG encode: {e}")))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(w: u32, h: u32) -> RgbImage {
        let data = (0..w * h)
            .flat_map(|i| [(i % 251) as u8, (i / w * 3 % 256) as u8, 90])
            .collect();
        RgbImage {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn every_byte_of_a_damaged_jpeg_is_written_and_a_cut_one_is_refused() {
        // decode_jpeg does not clear the reused buffer: whatever the decoder accepts, it must
        // write in full. Baseline 4:2:0 and 4:4:4, progressive, odd sizes; damaged everywhere.
        let (w, h) = (67u32, 45u32);
        let img = pattern(w, h);
        let mut checked = 0;
        for (progressive, sampling) in [
            (false, jpeg_encoder::SamplingFactor::F_2_2),
            (false, jpeg_encoder::SamplingFactor::F_1_1),
            (true, jpeg_encoder::SamplingFactor::F_2_2),
        ] {
            let mut jpg = Vec::new();
            let mut enc = jpeg_encoder::Encoder::new(&mut jpg, 90);
            enc.set_progressive(progressive);
            enc.set_sampling_factor(sampling);
            enc.encode(&img.data, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
                .unwrap();
            let size = (w * h * 3) as usize;
            assert!(decode_jpeg(&jpg, vec![0; size]).is_ok());
            for cut in 2..jpg.len() {
                let e = decode_jpeg(&jpg[..cut], vec![0; size]).unwrap_err();
                assert!(e.to_string().contains("JPEG"), "cut at {cut}: {e}");
            }
            // Eight bytes zeroed at every third place, the end-of-image marker kept.
            for at in (2..jpg.len() - 10).step_by(3) {
                let mut data = jpg.clone();
                data[at..at + 8].fill(0);
                let zeros = decode_jpeg(&data, vec![0; size]);
                let ones = decode_jpeg(&data, vec![255; size]);
                match (zeros, ones) {
                    (Ok(a), Ok(b)) => {
                        assert_eq!(a, b, "damage at {at} of {}: unwritten bytes", jpg.len());
                        checked += 1;
                    }
                    (Err(_), Err(_)) => {}
                    (a, b) => panic!("damage at {at}: {:?} vs {:?}", a.is_ok(), b.is_ok()),
                }
            }
        }
        assert!(checked > 100, "only {checked} damaged JPEGs decoded");
    }

    #[test]
    fn jpeg_round_trip_keeps_size_and_roughly_the_colours() {
        let img = pattern(64, 48);
        let jpg = encode_jpeg(&img, 95).unwrap();
        assert_eq!(compressed_size(&jpg), Some((64, 48)));
        let back = decode_rgb_compressed("bgr8; jpeg compressed bgr8", &jpg).unwrap();
        assert_eq!((back.width, back.height), (64, 48));
        let err: f64 = img
            .data
            .iter()
            .zip(&back.data)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .sum::<f64>()
            / img.data.len() as f64;
        assert!(err < 12.0, "mean abs error {err}");
    }

    #[test]
    fn depth_png_round_trip_is_exact_in_millimetres() {
        let mm: Vec<u16> = (0..32 * 24).map(|i| (i * 7 % 5000) as u16).collect();
        let png = encode_depth_png(32, 24, &mm).unwrap();
        let d = decode_depth_compressed("16UC1; png compressed", &png).unwrap();
        let back: Vec<u16> = d.m.iter().map(|v| (v * 1000.0).round() as u16).collect();
        assert_eq!(back, mm);
        let mut with_header = vec![0u8; 12];
        with_header.extend_from_slice(&png);
        assert!(decode_depth_compressed("16UC1; compressedDepth png", &with_header).is_ok());
    }

    #[test]
    fn raw_depth_both_encodings_and_endiannesses() {
        let le: Vec<u8> = [1200u16, 0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let d = decode_depth_raw("16UC1", 2, 1, 4, false, &le).unwrap();
        assert_eq!(d.m, vec![1.2, 0.0]);
        let be: Vec<u8> = [1.5f32, f32::NAN]
            .iter()
            .flat_map(|v| v.to_be_bytes())
            .collect();
        let d = decode_depth_raw("32FC1", 2, 1, 8, true, &be).unwrap();
        assert_eq!(d.m, vec![1.5, 0.0]);
        assert!(matches!(
            decode_depth_raw("16UC1", 4, 4, 8, false, &le),
            Err(ImageError::Corrupt { .. })
        ));
        assert!(matches!(
            decode_depth_raw("mono8", 2, 1, 2, false, &le),
            Err(ImageError::Unsupported { .. })
        ));
    }

    #[test]
    fn raw_bgr_is_swapped_to_rgb() {
        let d = decode_rgb_raw("bgr8", 1, 1, 3, &[1, 2, 3]).unwrap();
        assert_eq!(d.data, vec![3, 2, 1]);
        let d = decode_rgb_raw("rgb8", 1, 1, 4, &[1, 2, 3, 0]).unwrap();
        assert_eq!(d.data, vec![1, 2, 3]);
    }

    #[test]
    fn empty_or_huge_sizes_are_errors_not_panics_or_allocations() {
        assert!(decode_depth_raw("16UC1", 0, 5, 0, false, &[]).is_err());
        assert!(decode_rgb_raw("bgr8", 0, 0, 0, &[]).is_err());
        assert!(decode_depth_raw("16UC1", 100_000, 100_000, 200_000, false, &[0; 8]).is_err());
        // A PNG header claiming 2^31 x 2^31 pixels.
        let mut png = encode_depth_png(1, 1, &[5]).unwrap();
        png[16..20].copy_from_slice(&0x7FFF_FFFFu32.to_be_bytes());
        png[20..24].copy_from_slice(&0x7FFF_FFFFu32.to_be_bytes());
        assert!(decode_depth_compressed("png", &png).is_err());
    }

    #[test]
    fn garbage_never_panics() {
        let mut x = 0x1234_5678_u32;
        for n in 0..200 {
            let mut data = vec![0xFF, 0xD8];
            for _ in 0..n {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                data.push(x as u8);
            }
            let _ = compressed_size(&data);
            let _ = decode_rgb_compressed("jpeg", &data);
            let _ = decode_depth_compressed("png", &data);
        }
    }
}
