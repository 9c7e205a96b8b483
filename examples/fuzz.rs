//! Fuzzing reachflow's readers of untrusted input, on stable Rust.
//!
//! ```sh
//! cargo run --example fuzz -- --seconds 600 mcap      # one target for ten minutes
//! benches/fuzz.sh 600                                  # every target, two at a time
//! ```
//!
//! Each target is a reader a user's file reaches: the MCAP record walk and its recovery, the index
//! and the frame stream with their panic guard (`mcap`), the CDR reader (`cdr`), the ROS 2
//! message decoders (`ros2`), the JPEG, PNG and raw image decoders (`image`), the pipeline YAML
//! loader (`pipeline`) and the calibration-file readers (`calibration`). Its corpus is seeded from
//! what the tests use: bags recorded by the simulator in every layout the writer has, their
//! messages and images, the shipped and the invalid pipelines (`pipelines/`, `tests/invalid/`) and
//! calibration files in both formats.
//!
//! Inputs are seeds changed by random mutations (bit flips, interesting integers, cuts, inserts,
//! repeats, splices of two seeds; line edits for text). There is no coverage feedback (that needs
//! a nightly compiler and an instrumented build of every dependency), so this is a mutation
//! fuzzer, not a guided one; it runs in the test build and needs nothing installed.
//!
//! A finding is any of: a panic (or the reader's panic guard reporting one), an input that runs
//! longer than `--hang-seconds` (the process stops, the input kept), or one that makes the
//! process hold more than `--max-alloc` bytes at once. Each finding is written to
//! `OUT/<target>/` (default `runs/fuzz/`), with the input the target was running in
//! `OUT/<target>/current` until it returns. The last line per target is a summary: inputs run,
//! findings, peak memory.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use reachflow::io::cdr::CdrReader;
use reachflow::io::mcap_reader::{self, ReadError, ReadOptions, Topics};
use reachflow::io::mcap_scan::{self, Event, Mode};
use reachflow::io::ros2::{CameraInfo, CompressedImage, Header, Image, TfMessage};

/// Counts the bytes the process holds, to catch inputs that make it hold too much.
struct Counting;

static HELD: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);
/// `--replay` with `--trap BYTES`: abort at an allocation this large, for a debugger's backtrace.
static TRAP: AtomicUsize = AtomicUsize::new(usize::MAX);

// SAFETY: every call is forwarded to the system allocator unchanged; only counters are added.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if l.size() > TRAP.load(Ordering::Relaxed) {
            std::process::abort();
        }
        // SAFETY: as `System.alloc`, with the caller's layout.
        let p = unsafe { System.alloc(l) };
        if !p.is_null() {
            let now = HELD.fetch_add(l.size(), Ordering::Relaxed) + l.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: `p` came from `alloc` with this layout.
        unsafe { System.dealloc(p, l) };
        HELD.fetch_sub(l.size(), Ordering::Relaxed);
    }

    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        if new > TRAP.load(Ordering::Relaxed) {
            std::process::abort();
        }
        // SAFETY: as `System.realloc`, with the caller's pointer and layout.
        let q = unsafe { System.realloc(p, l, new) };
        if !q.is_null() {
            if new >= l.size() {
                let now = HELD.fetch_add(new - l.size(), Ordering::Relaxed) + new - l.size();
                PEAK.fetch_max(now, Ordering::Relaxed);
            } else {
                HELD.fetch_sub(l.size() - new, Ordering::Relaxed);
            }
        }
        q
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// A small, fast generator (xorshift64*): the fuzzer needs speed and a seed, not quality.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
}

/// What one input did wrong, if anything.
type Outcome = Result<(), String>;

/// A reader under test.
struct Target {
    name: &'static str,
    /// Inputs are text (line edits are tried too).
    text: bool,
    seeds: fn(&Path) -> Vec<Vec<u8>>,
    run: fn(&[u8], &Path) -> Outcome,
}

const TARGETS: &[Target] = &[
    Target {
        name: "mcap",
        text: false,
        seeds: bag_seeds,
        run: run_mcap,
    },
    Target {
        name: "cdr",
        text: false,
        seeds: message_seeds,
        run: run_cdr,
    },
    Target {
        name: "ros2",
        text: false,
        seeds: message_seeds,
        run: run_ros2,
    },
    Target {
        name: "image",
        text: false,
        seeds: image_seeds,
        run: run_image,
    },
    Target {
        name: "pipeline",
        text: true,
        seeds: pipeline_seeds,
        run: run_pipeline,
    },
    Target {
        name: "calibration",
        text: true,
        seeds: calibration_seeds,
        run: run_calibration,
    },
];

// ---------------------------------------------------------------- seeds

/// Bags from the simulator in the layouts its writer has: zstd, lz4 and plain chunks, no chunks,
/// no summary, big-endian CDR; JPEG, PNG and raw colour; mm, metre and PNG depth.
fn bag_seeds(scratch: &Path) -> Vec<Vec<u8>> {
    use reachflow::sim::{DepthEncoding, RgbEncoding, SceneKind, SessionSpec, write_session};
    let base = || {
        let mut s = SessionSpec::kinect("seed", 3, 5);
        s.rgb_size = (32, 24);
        s.depth_size = (16, 12);
        s.scene = SceneKind::Pattern;
        s
    };
    let mut specs = Vec::new();
    for (rgb, depth) in [
        (RgbEncoding::Jpeg, DepthEncoding::Mm16),
        (RgbEncoding::Png, DepthEncoding::Png16),
        (RgbEncoding::RawBgr8, DepthEncoding::M32),
        (RgbEncoding::RawRgb8, DepthEncoding::Mm16),
    ] {
        let mut s = base();
        s.rgb_encoding = rgb;
        s.depth_encoding = depth;
        specs.push(s);
    }
    let mut s = base();
    s.writer.compression = Some(mcap::Compression::Lz4);
    specs.push(s);
    let mut s = base();
    s.writer.compression = None;
    specs.push(s);
    let mut s = base();
    s.writer.chunked = false;
    specs.push(s);
    let mut s = base();
    s.writer.summary = false;
    specs.push(s);
    let mut s = base();
    s.writer.endianness = reachflow::io::cdr::Endianness::Big;
    specs.push(s);
    let mut s = base();
    s.drop_depth = vec![1];
    specs.push(s);
    specs
        .iter()
        .enumerate()
        .filter_map(|(i, s)| {
            let path = scratch.join(format!("seed-{i}.mcap"));
            write_session(&path, s, &|_| {}).ok()?;
            std::fs::read(&path).ok()
        })
        .collect()
}

/// Every message payload of the seed bags.
fn message_seeds(scratch: &Path) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    for bag in bag_seeds(scratch) {
        let _ = mcap_scan::walk(&bag, Mode::Fail, &mut |e| {
            if let Event::Message(m) = e {
                out.push(m.data.to_vec());
            }
            Ok(())
        });
    }
    out.sort();
    out.dedup();
    out
}

/// The seed bags' image payloads (compressed data, raw pixels) and a PNG depth image.
fn image_seeds(scratch: &Path) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    for m in message_seeds(scratch) {
        if let Ok(c) = CompressedImage::decode(&m) {
            out.push(c.data.to_vec());
        } else if let Ok(i) = Image::decode(&m) {
            // Raw pixels, led by the size and encoding as `run_image` reads them.
            let mut v = vec![i.width as u8, i.height as u8, (i.step & 0xff) as u8, 0];
            v.extend_from_slice(i.data);
            out.push(v);
        }
    }
    let mm: Vec<u16> = (0..16 * 12).map(|i| (i * 37) as u16).collect();
    if let Ok(png) = reachflow::image::encode_depth_png(16, 12, &mm) {
        out.push(png);
    }
    out
}

fn files_in(dir: &Path, ext: &str) -> Vec<Vec<u8>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    v.sort();
    v.into_iter()
        .filter(|p| p.extension().is_some_and(|x| x == ext))
        .filter_map(|p| std::fs::read(p).ok())
        .collect()
}

/// The shipped and the invalid pipelines.
fn pipeline_seeds(_scratch: &Path) -> Vec<Vec<u8>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut v = files_in(&root.join("pipelines"), "yaml");
    v.extend(files_in(&root.join("tests/invalid"), "yaml"));
    v
}

/// Calibration files in ROS (camera_calibration_parsers) and OpenCV (FileStorage) form.
fn calibration_seeds(scratch: &Path) -> Vec<Vec<u8>> {
    let mut v = Vec::new();
    let c = reachflow::io::folders::Calibration {
        width: 640,
        height: 480,
        k: [525.0, 0.0, 319.5, 0.0, 525.0, 239.5, 0.0, 0.0, 1.0],
        d: [0.1, -0.2, 0.0, 0.001, 0.05],
    };
    let path = scratch.join("seed-calibration.yaml");
    if reachflow::io::folders::write_calibration(&path, "rgb", &c).is_ok()
        && let Ok(b) = std::fs::read(&path)
    {
        v.push(b);
    }
    v.push(
        b"%YAML:1.0\ncameraMatrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1.0590e+03, 0., 9.5e+02, 0.,\n       1.0590e+03, 5.3e+02, 0., 0., 1. ]\ndistortionCoefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ 0.05, -0.1, 0., 0., 0.02 ]\nimage_width: 1920\nimage_height: 1080\n"
            .to_vec(),
    );
    v
}

// ---------------------------------------------------------------- targets

/// A guard's report of a panic is a finding like the panic itself.
fn panicked(r: &Result<impl Sized, ReadError>) -> Outcome {
    match r {
        Err(e @ ReadError::Panic { .. }) => Err(e.to_string()),
        _ => Ok(()),
    }
}

fn run_mcap(data: &[u8], scratch: &Path) -> Outcome {
    for mode in [Mode::Recover, Mode::Fail] {
        let _ = mcap_scan::walk(data, mode, &mut |e| {
            if let Event::Message(m) = e {
                let _ = Image::decode(m.data);
                let _ = CompressedImage::decode(m.data);
            }
            Ok(())
        });
    }
    let file = scratch.join("input.mcap");
    std::fs::write(&file, data).map_err(|e| format!("scratch file: {e}"))?;
    for mode in [Mode::Recover, Mode::Fail] {
        let opts = ReadOptions {
            topics: Topics::default(),
            mode,
            sync_tolerance_ms: 20.0,
        };
        let idx = mcap_reader::index_file(&file, &opts);
        panicked(&idx)?;
        if let Ok(idx) = idx {
            let needs = reachflow::io::frame::Needs {
                rgb: true,
                depth: true,
                gt: true,
            };
            let session: Arc<str> = Arc::from(idx.session.as_str());
            let streamed = mcap_reader::stream_frames(&idx, mode, &mut |raw| {
                let _ = reachflow::io::frame::decode(session.clone(), &raw, needs);
                Ok(())
            });
            panicked(&streamed)?;
        }
    }
    Ok(())
}

/// The input's first bytes choose a sequence of reads; the rest is the CDR payload.
fn run_cdr(data: &[u8], _scratch: &Path) -> Outcome {
    let split = data.len().min(16);
    let (ops, payload) = data.split_at(split);
    let Ok(mut r) = CdrReader::new(payload) else {
        return Ok(());
    };
    for &op in ops.iter().cycle().take(256) {
        let ok = match op % 14 {
            0 => r.u8().is_ok(),
            1 => r.u16().is_ok(),
            2 => r.i16().is_ok(),
            3 => r.u32().is_ok(),
            4 => r.i32().is_ok(),
            5 => r.u64().is_ok(),
            6 => r.i64().is_ok(),
            7 => r.f32().is_ok(),
            8 => r.f64().is_ok(),
            9 => r.bool().is_ok(),
            10 => r.string().is_ok(),
            11 => r.bytes().is_ok(),
            12 => r.f64_seq().is_ok(),
            _ => r.f64_array::<9>().is_ok(),
        };
        if !ok {
            break;
        }
    }
    Ok(())
}

fn run_ros2(data: &[u8], _scratch: &Path) -> Outcome {
    let _ = Image::decode(data);
    let _ = CompressedImage::decode(data);
    let _ = CameraInfo::decode(data);
    let _ = TfMessage::decode(data);
    let _ = Header::decode(data);
    Ok(())
}

fn run_image(data: &[u8], _scratch: &Path) -> Outcome {
    use reachflow::image as im;
    for format in ["jpeg", "png", "rgb8; jpeg compressed bgr8", ""] {
        let _ = im::decode_rgb_compressed(format, data);
    }
    for format in ["16UC1; png compressed", "16UC1; compressedDepth png", "png"] {
        let _ = im::decode_depth_compressed(format, data);
    }
    let _ = im::compressed_size(data);
    // Raw pixels: the first bytes are the width, height and step, as a header would give them.
    if data.len() >= 4 {
        let (w, h, step) = (
            u32::from(data[0]),
            u32::from(data[1]),
            u32::from(data[2]) * 4,
        );
        let px = &data[4..];
        for enc in ["bgr8", "rgb8", "mono8"] {
            let _ = im::decode_rgb_raw(enc, w, h, step, px);
        }
        for enc in ["16UC1", "32FC1", "mono16"] {
            let _ = im::decode_depth_raw(enc, w, h, step, data[3] & 1 == 1, px);
        }
    }
    Ok(())
}

fn run_pipeline(data: &[u8], scratch: &Path) -> Outcome {
    let text = String::from_utf8_lossy(data);
    let _ = reachflow::config::parse(&scratch.join("fuzz.yaml"), &text);
    Ok(())
}

fn run_calibration(data: &[u8], scratch: &Path) -> Outcome {
    let file = scratch.join("input-calibration.yaml");
    std::fs::write(&file, data).map_err(|e| format!("scratch file: {e}"))?;
    let _ = reachflow::io::folders::read_calibration(&file);
    Ok(())
}

// ---------------------------------------------------------------- mutations

const INTERESTING: &[u64] = &[
    0,
    1,
    2,
    0x7f,
    0x80,
    0xff,
    0x100,
    0x7fff,
    0xffff,
    0x7fff_ffff,
    0xffff_ffff,
    u64::MAX,
    u64::MAX / 2,
];

/// A changed copy of a seed (with bytes of `other` for splices).
fn mutate(rng: &mut Rng, seed: &[u8], other: &[u8], text: bool) -> Vec<u8> {
    let mut v = seed.to_vec();
    for _ in 0..1 + rng.below(8) {
        let n = v.len();
        match rng.below(if text { 11 } else { 9 }) {
            0 if n > 0 => {
                let i = rng.below(n);
                v[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = rng.below(n);
                v[i] = rng.next() as u8;
            }
            2 if n >= 8 => {
                // An interesting little- or big-endian integer over 1, 2, 4 or 8 bytes.
                let width = [1, 2, 4, 8][rng.below(4)];
                let i = rng.below(n - width + 1);
                let x = INTERESTING[rng.below(INTERESTING.len())];
                let bytes = if rng.below(2) == 0 {
                    x.to_le_bytes()
                } else {
                    x.to_be_bytes()
                };
                v[i..i + width].copy_from_slice(&bytes[..width]);
            }
            3 if n > 0 => v.truncate(rng.below(n)),
            4 => {
                let i = rng.below(n + 1);
                let len = 1 + rng.below(16);
                let bytes: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
                v.splice(i..i, bytes);
            }
            5 if n > 1 => {
                let a = rng.below(n);
                let b = (a + 1 + rng.below(64)).min(n);
                v.drain(a..b);
            }
            6 if n > 1 => {
                // Repeat a range.
                let a = rng.below(n);
                let b = (a + 1 + rng.below(256)).min(n);
                let piece = v[a..b].to_vec();
                let at = rng.below(v.len() + 1);
                v.splice(at..at, piece);
            }
            7 if !other.is_empty() => {
                // Splice: this seed's head, the other's tail.
                let a = rng.below(n + 1);
                let b = rng.below(other.len());
                v.truncate(a);
                v.extend_from_slice(&other[b..]);
            }
            8 if n > 0 => {
                // A run of one byte (zeros, 0xff) over part of the input.
                let a = rng.below(n);
                let b = (a + 1 + rng.below(4096)).min(n);
                let byte = [0u8, 0xff, rng.next() as u8][rng.below(3)];
                v[a..b].fill(byte);
            }
            9 => {
                // Text: a line repeated, dropped or moved.
                let mut lines: Vec<Vec<u8>> =
                    v.split(|&b| b == b'\n').map(<[u8]>::to_vec).collect();
                let k = lines.len();
                if k > 1 {
                    let i = rng.below(k);
                    match rng.below(3) {
                        0 => {
                            let l = lines[i].clone();
                            lines.insert(rng.below(k), l);
                        }
                        1 => {
                            lines.remove(i);
                        }
                        _ => lines.swap(i, rng.below(k)),
                    }
                    v = lines.join(&b'\n');
                }
            }
            10 => {
                // Text: a token YAML or a number parser cares about.
                let tokens: &[&[u8]] = &[
                    b": ",
                    b"- ",
                    b"[",
                    b"]",
                    b"{",
                    b"}",
                    b"&a ",
                    b"*a",
                    b"!!",
                    b"'",
                    b"\"",
                    b"#",
                    b"\t",
                    b"\n  ",
                    b"~",
                    b"null",
                    b"-1",
                    b"1e309",
                    b"NaN",
                    b".inf",
                    b"0x",
                    b"99999999999999999999",
                    b"<<: *a",
                    b"\xc3\x28",
                    b"---\n",
                    b"...\n",
                ];
                let t = tokens[rng.below(tokens.len())];
                let i = rng.below(n + 1);
                v.splice(i..i, t.iter().copied());
            }
            _ => {}
        }
    }
    v
}

// ---------------------------------------------------------------- driver

struct Options {
    seconds: u64,
    out: PathBuf,
    max_alloc: usize,
    hang: Duration,
    seed: u64,
    targets: Vec<String>,
    /// Run this one input through the targets (panics printed), to reproduce a finding.
    replay: Option<PathBuf>,
}

fn options() -> Result<Options, String> {
    let mut o = Options {
        seconds: 60,
        out: PathBuf::from("runs/fuzz"),
        max_alloc: 1 << 30,
        hang: Duration::from_secs(20),
        seed: 0x5eed,
        targets: Vec::new(),
        replay: None,
    };
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = |what: &str| args.next().ok_or(format!("{a} needs {what}"));
        match a.as_str() {
            "--seconds" => {
                o.seconds = value("a number")?
                    .parse()
                    .map_err(|e| format!("{a}: {e}"))?
            }
            "--out" => o.out = PathBuf::from(value("a folder")?),
            "--max-alloc" => {
                o.max_alloc = value("bytes")?.parse().map_err(|e| format!("{a}: {e}"))?
            }
            "--hang-seconds" => {
                o.hang = Duration::from_secs(
                    value("a number")?
                        .parse()
                        .map_err(|e| format!("{a}: {e}"))?,
                )
            }
            "--seed" => {
                o.seed = value("a number")?
                    .parse()
                    .map_err(|e| format!("{a}: {e}"))?
            }
            "--replay" => o.replay = Some(PathBuf::from(value("a file")?)),
            "--trap" => TRAP.store(
                value("bytes")?.parse().map_err(|e| format!("{a}: {e}"))?,
                Ordering::Relaxed,
            ),
            "-h" | "--help" => {
                let names: Vec<&str> = TARGETS.iter().map(|t| t.name).collect();
                println!(
                    "cargo run --example fuzz -- [--seconds N (60)] [--out DIR (runs/fuzz)] \
                     [--max-alloc BYTES (1 GiB)] [--hang-seconds N (20)] [--seed N] [--replay FILE] \
                     [TARGET...]\n\
                     targets: {}",
                    names.join(", ")
                );
                std::process::exit(0);
            }
            t if !t.starts_with('-') => o.targets.push(t.to_string()),
            _ => return Err(format!("unknown option {a} (see --help)")),
        }
    }
    if o.targets.is_empty() {
        o.targets = TARGETS.iter().map(|t| t.name.to_string()).collect();
    }
    Ok(o)
}

/// When the running input started (ms since the fuzzer started; 0: none running).
static STARTED_MS: AtomicU64 = AtomicU64::new(0);
static QUIET_PANICS: AtomicBool = AtomicBool::new(false);

/// Fuzz `t` for `o.seconds`: its summary line, and how many findings it made.
fn fuzz(t: &Target, o: &Options, clock: Instant) -> Result<(String, u64), String> {
    let dir = o.out.join(t.name);
    let scratch = dir.join("scratch");
    std::fs::create_dir_all(&scratch).map_err(|e| format!("{}: {e}", scratch.display()))?;
    let seeds = (t.seeds)(&scratch);
    if seeds.is_empty() {
        return Err(format!("{}: no seeds", t.name));
    }
    let mut rng = Rng(o.seed ^ (t.name.len() as u64) << 32 | 1);
    let (mut runs, mut panics, mut big, mut slow) = (0u64, 0u64, 0u64, 0u64);
    let mut worst_peak = 0usize;
    let end = Instant::now() + Duration::from_secs(o.seconds);
    let current = dir.join("current");
    let mut i = 0usize;
    while Instant::now() < end {
        // The seeds as they are first, then changed copies.
        let input = if i < seeds.len() {
            seeds[i].clone()
        } else {
            let a = rng.below(seeds.len());
            let b = rng.below(seeds.len());
            mutate(&mut rng, &seeds[a], &seeds[b], t.text)
        };
        i += 1;
        std::fs::write(&current, &input).map_err(|e| format!("{}: {e}", current.display()))?;
        let base = HELD.load(Ordering::Relaxed);
        PEAK.store(base, Ordering::Relaxed);
        let started = Instant::now();
        STARTED_MS.store(clock.elapsed().as_millis() as u64 + 1, Ordering::Relaxed);
        let r =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| (t.run)(&input, &scratch)));
        STARTED_MS.store(0, Ordering::Relaxed);
        let took = started.elapsed();
        let peak = PEAK.load(Ordering::Relaxed).saturating_sub(base);
        worst_peak = worst_peak.max(peak);
        runs += 1;
        let finding = match r {
            Err(p) => {
                panics += 1;
                let what = p
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| p.downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                Some(format!("panic: {what}"))
            }
            Ok(Err(what)) => {
                panics += 1;
                Some(what)
            }
            Ok(Ok(())) if peak > o.max_alloc => {
                big += 1;
                Some(format!(
                    "held {peak} bytes at once, more than --max-alloc {}",
                    o.max_alloc
                ))
            }
            Ok(Ok(())) if took > o.hang / 4 => {
                slow += 1;
                Some(format!("took {:.1} s", took.as_secs_f64()))
            }
            Ok(Ok(())) => None,
        };
        if let Some(what) = finding {
            let name = format!("finding-{runs}");
            let _ = std::fs::write(dir.join(&name), &input);
            let _ = std::fs::write(dir.join(format!("{name}.txt")), &what);
            eprintln!("{}: {name} ({} bytes): {what}", t.name, input.len());
        }
    }
    let _ = std::fs::remove_file(&current);
    let _ = std::fs::remove_dir_all(&scratch);
    let summary = format!(
        "{}: {runs} inputs in {} s from {} seeds: {panics} panics, {big} over --max-alloc, {slow} \
         slower than {:.0} s; peak {:.1} MiB held by one input",
        t.name,
        o.seconds,
        seeds.len(),
        o.hang.as_secs_f64() / 4.0,
        worst_peak as f64 / (1 << 20) as f64
    );
    Ok((summary, panics + big + slow))
}

fn main() {
    let o = match options() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    };
    if let Some(file) = &o.replay {
        let input = std::fs::read(file).unwrap_or_else(|e| {
            eprintln!("error: {}: {e}", file.display());
            std::process::exit(2);
        });
        let scratch = o.out.join("replay");
        let _ = std::fs::create_dir_all(&scratch);
        for name in &o.targets {
            if let Some(t) = TARGETS.iter().find(|t| t.name == name) {
                let base = HELD.load(Ordering::Relaxed);
                PEAK.store(base, Ordering::Relaxed);
                let r = (t.run)(&input, &scratch);
                let peak = PEAK.load(Ordering::Relaxed) - base;
                println!("{name}: {r:?}, peak {peak} bytes held");
            }
        }
        return;
    }
    // Panics are counted, not printed (the findings say what they were).
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !QUIET_PANICS.load(Ordering::Relaxed) {
            default_hook(info);
        }
    }));
    QUIET_PANICS.store(true, Ordering::Relaxed);
    let clock = Instant::now();
    // A hang cannot be interrupted inside the reader: the watchdog ends the process, and the
    // input is the target's `current` file.
    let hang = o.hang;
    std::thread::spawn(move || {
        loop {
            std::thread::sleep(Duration::from_millis(500));
            let s = STARTED_MS.load(Ordering::Relaxed);
            if s > 0 && clock.elapsed().as_millis() as u64 > s - 1 + hang.as_millis() as u64 {
                eprintln!(
                    "hang: an input ran longer than {} s; it is the target's `current` file",
                    hang.as_secs()
                );
                std::process::exit(3);
            }
        }
    });
    let mut failed = false;
    for name in &o.targets {
        let Some(t) = TARGETS.iter().find(|t| t.name == name) else {
            eprintln!("error: no target `{name}` (see --help)");
            std::process::exit(2);
        };
        match fuzz(t, &o, clock) {
            Ok((summary, findings)) => {
                failed |= findings > 0;
                println!("{summary}");
            }
            Err(e) => {
                eprintln!("error: {e}");
                failed = true;
            }
        }
    }
    std::process::exit(i32::from(failed));
}
