//! CDR for every message: `write_cdr`/`read_cdr` write or read the fields in `.msg` order,
//! nested types inline; `encode`/`decode` add or check the encapsulation header.

use crate::io::cdr::{CdrError, CdrReader, CdrWriter, Endianness};

use super::{
    CameraInfo, CompressedImage, Header, Image, Quaternion, RegionOfInterest, TfMessage, Time,
    Transform, TransformStamped, Vector3,
};

impl Time {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            sec: r.i32()?,
            nanosec: r.u32()?,
        })
    }
}

impl Header {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        self.stamp.write_cdr(w);
        w.string(&self.frame_id);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            stamp: Time::read_cdr(r)?,
            frame_id: r.string()?.to_owned(),
        })
    }
}

impl<'a> CompressedImage<'a> {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        w.string(&self.format);
        w.bytes(self.data);
    }

    /// Reads the fields from `r`, borrowing `data`.
    pub fn read_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read_cdr(r)?,
            format: r.string()?.to_owned(),
            data: r.bytes()?,
        })
    }

    /// Encodes the message as a complete CDR payload.
    pub fn encode(&self, endianness: Endianness) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(endianness, self.data.len().saturating_add(128));
        self.write_cdr(&mut w);
        w.finish()
    }

    /// Decodes a complete CDR payload, borrowing `data` from it.
    pub fn decode(payload: &'a [u8]) -> Result<Self, CdrError> {
        Self::read_cdr(&mut CdrReader::new(payload)?)
    }
}

impl<'a> Image<'a> {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.encoding);
        w.u8(self.is_bigendian);
        w.u32(self.step);
        w.bytes(self.data);
    }

    /// Reads the fields from `r`, borrowing `data`.
    pub fn read_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read_cdr(r)?,
            height: r.u32()?,
            width: r.u32()?,
            encoding: r.string()?.to_owned(),
            is_bigendian: r.u8()?,
            step: r.u32()?,
            data: r.bytes()?,
        })
    }

    /// Encodes the message as a complete CDR payload.
    pub fn encode(&self, endianness: Endianness) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(endianness, self.data.len().saturating_add(128));
        self.write_cdr(&mut w);
        w.finish()
    }

    /// Decodes a complete CDR payload, borrowing `data` from it.
    pub fn decode(payload: &'a [u8]) -> Result<Self, CdrError> {
        Self::read_cdr(&mut CdrReader::new(payload)?)
    }
}

impl RegionOfInterest {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        w.u32(self.x_offset);
        w.u32(self.y_offset);
        w.u32(self.height);
        w.u32(self.width);
        w.bool(self.do_rectify);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            x_offset: r.u32()?,
            y_offset: r.u32()?,
            height: r.u32()?,
            width: r.u32()?,
            do_rectify: r.bool()?,
        })
    }
}

impl CameraInfo {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.distortion_model);
        w.f64_seq(&self.d);
        w.f64_array(&self.k);
        w.f64_array(&self.r);
        w.f64_array(&self.p);
        w.u32(self.binning_x);
        w.u32(self.binning_y);
        self.roi.write_cdr(w);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read_cdr(r)?,
            height: r.u32()?,
            width: r.u32()?,
            distortion_model: r.string()?.to_owned(),
            d: r.f64_seq()?,
            k: r.f64_array()?,
            r: r.f64_array()?,
            p: r.f64_array()?,
            binning_x: r.u32()?,
            binning_y: r.u32()?,
            roi: RegionOfInterest::read_cdr(r)?,
        })
    }
}

impl Vector3 {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        w.f64(self.x);
        w.f64(self.y);
        w.f64(self.z);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            x: r.f64()?,
            y: r.f64()?,
            z: r.f64()?,
        })
    }
}

impl Quaternion {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        w.f64(self.x);
        w.f64(self.y);
        w.f64(self.z);
        w.f64(self.w);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            x: r.f64()?,
            y: r.f64()?,
            z: r.f64()?,
            w: r.f64()?,
        })
    }
}

impl Transform {
    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        self.translation.write_cdr(w);
        self.rotation.write_cdr(w);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            translation: Vector3::read_cdr(r)?,
            rotation: Quaternion::read_cdr(r)?,
        })
    }
}

impl TransformStamped {
    /// Smallest possible encoded size (two empty strings with zero length, no padding):
    /// stamp 8 + two string lengths 8 + seven `float64` 56. Guards the sequence count of
    /// [`TfMessage`].
    const MIN_ENCODED_LEN: usize = 8 + 4 + 4 + 7 * 8;

    /// Appends the fields to `w`.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        w.string(&self.child_frame_id);
        self.transform.write_cdr(w);
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read_cdr(r)?,
            child_frame_id: r.string()?.to_owned(),
            transform: Transform::read_cdr(r)?,
        })
    }
}

impl TfMessage {
    /// Appends the fields to `w`.
    ///
    /// # Panics
    ///
    /// If there are more than `u32::MAX` transforms.
    pub fn write_cdr(&self, w: &mut CdrWriter) {
        w.seq_len(self.transforms.len());
        for t in &self.transforms {
            t.write_cdr(w);
        }
    }

    /// Reads the fields from `r`.
    pub fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let count = r.seq_len_min(TransformStamped::MIN_ENCODED_LEN)?;
        let mut transforms = Vec::with_capacity(count);
        for _ in 0..count {
            transforms.push(TransformStamped::read_cdr(r)?);
        }
        Ok(Self { transforms })
    }
}

/// Implements `encode`/`decode` for message types that own all their fields.
macro_rules! owned_codec {
    ($($ty:ident),* $(,)?) => {
        $(
            impl $ty {
                /// Encodes the message as a complete CDR payload (encapsulation header
                /// included).
                pub fn encode(&self, endianness: Endianness) -> Vec<u8> {
                    let mut w = CdrWriter::new(endianness);
                    self.write_cdr(&mut w);
                    w.finish()
                }

                /// Decodes a complete CDR payload in either byte order. Trailing bytes
                /// after the last field are ignored.
                pub fn decode(payload: &[u8]) -> Result<Self, CdrError> {
                    Self::read_cdr(&mut CdrReader::new(payload)?)
                }
            }
        )*
    };
}

owned_codec!(
    Time,
    Header,
    RegionOfInterest,
    CameraInfo,
    Vector3,
    Quaternion,
    Transform,
    TransformStamped,
    TfMessage,
);

#[cfg(test)]
mod tests {
    use super::*;

    const BOTH: [Endianness; 2] = [Endianness::Little, Endianness::Big];

    fn header(frame: &str) -> Header {
        Header {
            stamp: Time {
                sec: 1_700_000_123,
                nanosec: 456_789,
            },
            frame_id: frame.to_owned(),
        }
    }

    fn camera_info() -> CameraInfo {
        CameraInfo {
            header: header("camera_color_optical_frame"),
            height: 480,
            width: 640,
            distortion_model: "plumb_bob".to_owned(),
            d: vec![0.1, -0.2, 0.001, 0.002, 0.05],
            k: [615.0, 0.0, 320.5, 0.0, 615.5, 240.25, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                615.0, 0.0, 320.5, 0.0, 0.0, 615.5, 240.25, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            binning_x: 1,
            binning_y: 2,
            roi: RegionOfInterest {
                x_offset: 3,
                y_offset: 4,
                height: 5,
                width: 6,
                do_rectify: true,
            },
        }
    }

    fn tf_message() -> TfMessage {
        TfMessage {
            transforms: vec![
                TransformStamped {
                    header: header("world"),
                    child_frame_id: "arm".to_owned(),
                    transform: Transform {
                        translation: Vector3 {
                            x: 1.0,
                            y: -2.0,
                            z: 0.5,
                        },
                        rotation: Quaternion {
                            x: 0.0,
                            y: 0.0,
                            z: std::f64::consts::FRAC_1_SQRT_2,
                            w: std::f64::consts::FRAC_1_SQRT_2,
                        },
                    },
                },
                TransformStamped {
                    header: header("arm"),
                    child_frame_id: "gripper_x".to_owned(),
                    transform: Transform::default(),
                },
            ],
        }
    }

    /// Deterministic xorshift64 so the fuzz-ish tests need no `rand`.
    struct XorShift(u64);

    impl XorShift {
        fn next(&mut self) -> u64 {
            let mut x = self.0;
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            self.0 = x;
            x
        }
    }

    #[test]
    fn time_and_header_little_endian_layout() {
        let t = Time {
            sec: 0x0102_0304,
            nanosec: 0x0a0b_0c0d,
        };
        assert_eq!(
            t.encode(Endianness::Little),
            [
                0x00, 0x01, 0x00, 0x00, 0x04, 0x03, 0x02, 0x01, 0x0d, 0x0c, 0x0b, 0x0a
            ]
        );
        let h = Header {
            stamp: Time { sec: 5, nanosec: 7 },
            frame_id: "ab".to_owned(),
        };
        let expected: [u8; 19] = [
            0x00, 0x01, 0x00, 0x00, // encapsulation: CDR_LE
            0x05, 0x00, 0x00, 0x00, // stamp.sec
            0x07, 0x00, 0x00, 0x00, // stamp.nanosec
            0x03, 0x00, 0x00, 0x00, // frame_id length incl. NUL
            b'a', b'b', 0x00, // frame_id
        ];
        assert_eq!(h.encode(Endianness::Little), expected);
        assert_eq!(Header::decode(&expected), Ok(h.clone()));
        let be = h.encode(Endianness::Big);
        assert_eq!(
            be,
            [
                0, 0, 0, 0, 0, 0, 0, 5, 0, 0, 0, 7, 0, 0, 0, 3, b'a', b'b', 0
            ]
        );
        assert_eq!(Header::decode(&be), Ok(h));
    }

    #[test]
    fn compressed_image_round_trip() {
        let data = [0xff_u8, 0xd8, 0xff, 0xe0, 0x00];
        for frame in ["c", "cam", "camera_1"] {
            let msg = CompressedImage {
                header: header(frame),
                format: "jpeg".to_owned(),
                data: &data,
            };
            for e in BOTH {
                let bytes = msg.encode(e);
                assert_eq!(CompressedImage::decode(&bytes), Ok(msg.clone()));
            }
        }
    }

    #[test]
    fn image_round_trip() {
        let pixels: Vec<u8> = (0..=255).collect();
        for encoding in ["rgb8", "mono16", "16UC1", "32FC1"] {
            let msg = Image {
                header: header("depth_optical"),
                height: 8,
                width: 16,
                encoding: encoding.to_owned(),
                is_bigendian: 1,
                step: 32,
                data: &pixels,
            };
            for e in BOTH {
                let bytes = msg.encode(e);
                let back = Image::decode(&bytes).expect("decodes");
                assert_eq!(back, msg);
                // Zero copy: the decoded data points into the payload.
                assert!(bytes.as_ptr_range().contains(&back.data.as_ptr()));
            }
        }
    }

    #[test]
    fn camera_info_round_trip() {
        for e in BOTH {
            let mut msg = camera_info();
            assert_eq!(CameraInfo::decode(&msg.encode(e)), Ok(msg.clone()));
            msg.d.clear();
            msg.distortion_model = "rational_polynomial".to_owned();
            assert_eq!(CameraInfo::decode(&msg.encode(e)), Ok(msg));
        }
    }

    #[test]
    fn camera_info_k_is_eight_aligned() {
        for e in BOTH {
            // frame "cam" (16 body bytes of header), height+width (24), "plumb_bob"
            // (4 + 10 = 38), d count padded to 40..44; k must then pad from 44 to 48.
            let msg = CameraInfo {
                header: header("cam"),
                distortion_model: "plumb_bob".to_owned(),
                d: vec![],
                k: [1.0; 9],
                ..camera_info()
            };
            let bytes = msg.encode(e);
            let mut r = CdrReader::new(&bytes).expect("header");
            Header::read_cdr(&mut r).expect("header");
            r.u32().expect("height");
            r.u32().expect("width");
            r.string().expect("distortion_model");
            assert_eq!(r.f64_seq(), Ok(vec![]));
            assert_eq!(r.position(), 4 + 44);
            r.f64_array::<9>().expect("k");
            let k_start = r.position() - 9 * 8;
            assert_eq!(k_start, 4 + 48);
            assert_eq!((k_start - 4) % 8, 0);
            assert_eq!(bytes.get(4 + 44..4 + 48), Some(&[0u8; 4][..]));
            let one = match e {
                Endianness::Little => 1.0f64.to_le_bytes(),
                Endianness::Big => 1.0f64.to_be_bytes(),
            };
            assert_eq!(bytes.get(k_start..k_start + 8), Some(&one[..]));

            // With a non-empty d, k still starts 8-aligned.
            let msg = camera_info();
            let bytes = msg.encode(e);
            let mut r = CdrReader::new(&bytes).expect("header");
            Header::read_cdr(&mut r).expect("header");
            r.u32().expect("height");
            r.u32().expect("width");
            r.string().expect("distortion_model");
            r.f64_seq().expect("d");
            r.f64_array::<9>().expect("k");
            assert_eq!((r.position() - 9 * 8 - 4) % 8, 0);
        }
    }

    #[test]
    fn tf_message_round_trip() {
        for e in BOTH {
            let msg = tf_message();
            assert_eq!(TfMessage::decode(&msg.encode(e)), Ok(msg));
            let empty = TfMessage::default();
            assert_eq!(TfMessage::decode(&empty.encode(e)), Ok(empty));
        }
    }

    #[test]
    fn trailing_padding_is_ignored() {
        let mut bytes = header("abc").encode(Endianness::Little);
        bytes.extend_from_slice(&[0, 0]);
        assert_eq!(Header::decode(&bytes), Ok(header("abc")));
    }

    #[test]
    fn every_strict_prefix_is_an_error() {
        let pixels = [7u8; 33];
        let image = Image {
            header: header("frame"),
            height: 3,
            width: 11,
            encoding: "mono8".to_owned(),
            is_bigendian: 0,
            step: 11,
            data: &pixels,
        };
        for e in BOTH {
            let info = camera_info().encode(e);
            for n in 0..info.len() {
                assert!(CameraInfo::decode(&info[..n]).is_err(), "prefix {n}");
            }
            let img = image.encode(e);
            for n in 0..img.len() {
                assert!(Image::decode(&img[..n]).is_err(), "prefix {n}");
            }
            let tf = tf_message().encode(e);
            for n in 0..tf.len() {
                assert!(TfMessage::decode(&tf[..n]).is_err(), "prefix {n}");
            }
        }
    }

    #[test]
    fn random_byte_flips_never_panic() {
        let pixels = [1u8, 2, 3, 4, 5, 6];
        let image = Image {
            header: header("f"),
            height: 2,
            width: 3,
            encoding: "mono8".to_owned(),
            is_bigendian: 0,
            step: 3,
            data: &pixels,
        }
        .encode(Endianness::Little);
        let compressed = CompressedImage {
            header: header("frame"),
            format: "png".to_owned(),
            data: &pixels,
        }
        .encode(Endianness::Big);
        let info = camera_info().encode(Endianness::Little);
        let tf = tf_message().encode(Endianness::Big);
        let mut rng = XorShift(0x9e37_79b9_7f4a_7c15);
        let mut outcomes = [0usize; 2];
        for round in 0..400 {
            for original in [&image, &compressed, &info, &tf] {
                let mut bytes = original.clone();
                let flips = 1 + (rng.next() % 4) as usize;
                for _ in 0..flips {
                    let at = (rng.next() % bytes.len() as u64) as usize;
                    if let Some(b) = bytes.get_mut(at) {
                        *b ^= 1 << (rng.next() % 8);
                        if round % 3 == 0 {
                            *b = (rng.next() & 0xff) as u8;
                        }
                    }
                }
                let results = [
                    Image::decode(&bytes).is_ok(),
                    CompressedImage::decode(&bytes).is_ok(),
                    CameraInfo::decode(&bytes).is_ok(),
                    TfMessage::decode(&bytes).is_ok(),
                ];
                for ok in results {
                    outcomes[usize::from(ok)] += 1;
                }
            }
        }
        // Both outcomes occur: flips in padding or payload bytes still decode.
        assert!(outcomes[0] > 0 && outcomes[1] > 0, "{outcomes:?}");
    }

    #[test]
    fn huge_counts_are_errors_without_allocating() {
        for e in BOTH {
            let mut w = CdrWriter::new(e);
            w.u32(u32::MAX);
            let bytes = w.finish();
            let err = TfMessage::decode(&bytes).expect_err("huge transforms count");
            assert!(err.what.contains("sequence length 4294967295"), "{err}");

            // A plausible-looking image whose data length is far too big.
            let mut w = CdrWriter::new(e);
            header("x").write_cdr(&mut w);
            w.u32(1);
            w.u32(1);
            w.string("rgb8");
            w.u8(0);
            w.u32(3);
            w.u32(0xffff_fff0);
            w.u8(1);
            let bytes = w.finish();
            assert!(Image::decode(&bytes).is_err());

            let mut w = CdrWriter::new(e);
            header("x").write_cdr(&mut w);
            w.u32(1);
            w.u32(1);
            w.string("plumb_bob");
            w.u32(500_000_000);
            let bytes = w.finish();
            assert!(CameraInfo::decode(&bytes).is_err());
        }
    }
}
