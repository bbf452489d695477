//! Biovision Hierarchy (BVH) motion files: reading (plain or gzip) and writing.
//!
//! Any hierarchy, any channel order and count per joint, end sites, any frame
//! time. A malformed file is an error naming the line and what was expected; no
//! input makes the reader panic (there is a cargo-fuzz target for that).

use std::fmt::Write as _;
use std::io::Read;
use std::path::Path;

use empose_math::{chain, rotation, Mat3, Vec3};

/// One channel of a BVH joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    /// Translation along X.
    Xposition,
    /// Translation along Y.
    Yposition,
    /// Translation along Z.
    Zposition,
    /// Rotation about X, degrees.
    Xrotation,
    /// Rotation about Y, degrees.
    Yrotation,
    /// Rotation about Z, degrees.
    Zrotation,
}

impl Channel {
    fn parse(s: &str) -> Option<Self> {
        Some(match s.to_ascii_lowercase().as_str() {
            "xposition" => Self::Xposition,
            "yposition" => Self::Yposition,
            "zposition" => Self::Zposition,
            "xrotation" => Self::Xrotation,
            "yrotation" => Self::Yrotation,
            "zrotation" => Self::Zrotation,
            _ => return None,
        })
    }

    /// The name as BVH writes it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Xposition => "Xposition",
            Self::Yposition => "Yposition",
            Self::Zposition => "Zposition",
            Self::Xrotation => "Xrotation",
            Self::Yrotation => "Yrotation",
            Self::Zrotation => "Zrotation",
        }
    }

    /// Axis index 0..3.
    pub fn axis(self) -> usize {
        match self {
            Self::Xposition | Self::Xrotation => 0,
            Self::Yposition | Self::Yrotation => 1,
            Self::Zposition | Self::Zrotation => 2,
        }
    }

    /// Whether this is a rotation channel.
    pub fn is_rotation(self) -> bool {
        matches!(self, Self::Xrotation | Self::Yrotation | Self::Zrotation)
    }
}

/// Most text a `.bvh.gz` may decompress to (512 MiB: hours of motion at 120 fps);
/// a compression bomb is refused instead of filling memory.
pub const MAX_TEXT_BYTES: usize = 512 << 20;

/// A joint of the hierarchy.
#[derive(Debug, Clone, PartialEq)]
pub struct BvhJoint {
    /// Joint name.
    pub name: String,
    /// Parent joint, `None` for the root.
    pub parent: Option<usize>,
    /// Rest offset from the parent, in the file's units.
    pub offset: Vec3,
    /// Channels in file order.
    pub channels: Vec<Channel>,
    /// Index of this joint's first channel within a frame.
    pub channel_start: usize,
    /// Offset of the end site, for joints that have one.
    pub end_site: Option<Vec3>,
}

/// Largest offset or channel value accepted: a million units (10 km in centimetres,
/// or 2,800 turns) is past any capture; beyond, squares overflow.
pub const MAX_VALUE: f64 = 1e6;
/// Shortest frame time accepted, seconds (10 kHz).
pub const MIN_FRAME_TIME_S: f64 = 1e-4;
/// Longest frame time accepted, seconds (one frame a minute).
pub const MAX_FRAME_TIME_S: f64 = 60.0;

/// A parsed BVH file.
#[derive(Debug, Clone, PartialEq)]
pub struct Bvh {
    /// Joints, parents before children, in file order.
    pub joints: Vec<BvhJoint>,
    /// Seconds per frame.
    pub frame_time: f64,
    /// Channel values, frame-major: `frames x channel_count`.
    pub values: Vec<f64>,
}

/// A BVH parse error: the line (1-based) and what was expected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("line {line}: {message}")]
pub struct BvhError {
    /// 1-based line number.
    pub line: usize,
    /// What was wrong.
    pub message: String,
}

/// An error reading a BVH file from disk.
#[derive(Debug, thiserror::Error)]
pub enum BvhFileError {
    /// The file could not be read or decompressed.
    #[error("{path}: {cause}")]
    Io { path: String, cause: std::io::Error },
    /// The content is malformed.
    #[error("{path}: {cause}")]
    Parse { path: String, cause: BvhError },
}

impl Bvh {
    /// Number of channels per frame.
    pub fn channel_count(&self) -> usize {
        self.joints.iter().map(|j| j.channels.len()).sum()
    }

    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.values.len().checked_div(self.channel_count()).unwrap_or(0)
    }

    /// The channel values of frame `f`.
    pub fn frame(&self, f: usize) -> &[f64] {
        let c = self.channel_count();
        &self.values[f * c..(f + 1) * c]
    }

    /// Index of a joint by name.
    pub fn joint(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Reads a `.bvh` or gzip-compressed `.bvh.gz` file (detected by content).
    pub fn read(path: impl AsRef<Path>) -> Result<Self, BvhFileError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let io = |cause| BvhFileError::Io { path: name.clone(), cause };
        if path.is_dir() {
            return Err(io(std::io::Error::new(std::io::ErrorKind::InvalidInput, "is a folder, not a .bvh file")));
        }
        let bytes = std::fs::read(path).map_err(io)?;
        Self::from_bytes(&name, &bytes)
    }

    /// Parses the bytes of a `.bvh` or `.bvh.gz` file; `name` stands for the
    /// file in messages. Decompressed text is bounded by [`MAX_TEXT_BYTES`].
    pub fn from_bytes(name: &str, bytes: &[u8]) -> Result<Self, BvhFileError> {
        Self::from_bytes_within(name, bytes, MAX_TEXT_BYTES)
    }

    fn from_bytes_within(name: &str, bytes: &[u8], max_text: usize) -> Result<Self, BvhFileError> {
        let io = |cause| BvhFileError::Io { path: name.to_string(), cause };
        let text = if bytes.starts_with(&[0x1f, 0x8b]) {
            let mut s = String::new();
            let limit = max_text as u64;
            flate2::read::MultiGzDecoder::new(bytes).take(limit + 1).read_to_string(&mut s).map_err(io)?;
            if s.len() as u64 > limit {
                return Err(io(std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    format!("decompresses to more than {limit} bytes of text"),
                )));
            }
            s
        } else {
            String::from_utf8(bytes.to_vec())
                .map_err(|e| io(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))?
        };
        Self::parse(&text).map_err(|cause| BvhFileError::Parse { path: name.to_string(), cause })
    }

    /// Parses BVH text.
    pub fn parse(text: &str) -> Result<Self, BvhError> {
        // Editors on Windows may begin the file with a UTF-8 byte-order mark.
        Parser::new(text.strip_prefix('\u{feff}').unwrap_or(text)).file()
    }

    /// Local rotation of joint `j` in frame `f`: the product of its rotation
    /// channels in file order (BVH's convention, e.g. `Zrotation Xrotation
    /// Yrotation` is `Rz Rx Ry`), so that `x_parent = offset + R x_child`.
    pub fn local_rotation(&self, f: usize, j: usize) -> Mat3 {
        let joint = &self.joints[j];
        let vals = &self.frame(f)[joint.channel_start..joint.channel_start + joint.channels.len()];
        let mut r = Mat3::identity();
        for (c, v) in joint.channels.iter().zip(vals) {
            if c.is_rotation() {
                let mut axis = Vec3::zeros();
                axis[c.axis()] = v.to_radians();
                r *= rotation::exp(&axis);
            }
        }
        r
    }

    /// Local translation of joint `j` in frame `f`: its position channels when it
    /// has them (they replace the offset, as most exporters write), else its offset.
    pub fn local_translation(&self, f: usize, j: usize) -> Vec3 {
        let joint = &self.joints[j];
        let vals = &self.frame(f)[joint.channel_start..joint.channel_start + joint.channels.len()];
        let mut t = joint.offset;
        for (c, v) in joint.channels.iter().zip(vals) {
            if !c.is_rotation() {
                t[c.axis()] = *v;
            }
        }
        t
    }

    /// World rotations and positions of every joint in frame `f`.
    pub fn world(&self, f: usize) -> (Vec<Mat3>, Vec<Vec3>) {
        let n = self.joints.len();
        let local: Vec<Mat3> = (0..n).map(|j| self.local_rotation(f, j)).collect();
        let parents: Vec<Option<usize>> = self.joints.iter().map(|j| j.parent).collect();
        let order: Vec<usize> = (0..n).collect(); // file order is parents first
        let (mut rot, mut pos) = (vec![Mat3::identity(); n], vec![Vec3::zeros(); n]);
        chain::forward(
            &order,
            &parents,
            &local,
            |j| self.local_translation(f, j),
            |j| self.local_translation(f, j),
            &mut rot,
            &mut pos,
        );
        (rot, pos)
    }

    /// Writes BVH text (tabs for nesting, 6 decimals).
    pub fn to_text(&self) -> String {
        let mut s = String::from("HIERARCHY\n");
        let children =
            |p: usize| self.joints.iter().enumerate().filter(move |(_, j)| j.parent == Some(p)).map(|(i, _)| i);
        fn write_joint(bvh: &Bvh, s: &mut String, j: usize, depth: usize, children: &dyn Fn(usize) -> Vec<usize>) {
            let ind = "\t".repeat(depth);
            let joint = &bvh.joints[j];
            let kw = if joint.parent.is_none() { "ROOT" } else { "JOINT" };
            let _ = writeln!(s, "{ind}{kw} {}\n{ind}{{", joint.name);
            let o = joint.offset;
            let _ = writeln!(s, "{ind}\tOFFSET {:.6} {:.6} {:.6}", o.x, o.y, o.z);
            let names: Vec<&str> = joint.channels.iter().map(|c| c.name()).collect();
            let _ = writeln!(s, "{ind}\tCHANNELS {} {}", names.len(), names.join(" "));
            for c in children(j) {
                write_joint(bvh, s, c, depth + 1, children);
            }
            if let Some(e) = joint.end_site {
                let _ = writeln!(
                    s,
                    "{ind}\tEnd Site\n{ind}\t{{\n{ind}\t\tOFFSET {:.6} {:.6} {:.6}\n{ind}\t}}",
                    e.x, e.y, e.z
                );
            }
            let _ = writeln!(s, "{ind}}}");
        }
        let kids = |p: usize| children(p).collect::<Vec<_>>();
        for (r, _) in self.joints.iter().enumerate().filter(|(_, j)| j.parent.is_none()) {
            write_joint(self, &mut s, r, 0, &kids);
        }
        let _ = writeln!(s, "MOTION\nFrames: {}\nFrame Time: {:.8}", self.frames(), self.frame_time);
        let c = self.channel_count().max(1);
        for frame in self.values.chunks(c) {
            let line: Vec<String> = frame.iter().map(|v| format!("{v:.6}")).collect();
            let _ = writeln!(s, "{}", line.join(" "));
        }
        s
    }
}

struct Parser<'a> {
    lines: Vec<&'a str>,
    line: usize,
    tokens: Vec<&'a str>,
    pos: usize,
}

impl<'a> Parser<'a> {
    fn new(text: &'a str) -> Self {
        Self { lines: text.lines().collect(), line: 0, tokens: Vec::new(), pos: 0 }
    }

    fn err<T>(&self, message: impl Into<String>) -> Result<T, BvhError> {
        Err(BvhError { line: self.line.max(1), message: message.into() })
    }

    /// The next token of the hierarchy section, crossing lines.
    fn next(&mut self) -> Option<&'a str> {
        loop {
            if self.pos < self.tokens.len() {
                self.pos += 1;
                return Some(self.tokens[self.pos - 1]);
            }
            if self.line >= self.lines.len() {
                return None;
            }
            self.tokens = self.lines[self.line].split_whitespace().collect();
            self.pos = 0;
            self.line += 1;
        }
    }

    fn expect_token(&mut self, what: &str) -> Result<&'a str, BvhError> {
        match self.next() {
            Some(t) => Ok(t),
            None => self.err(format!("file ends where {what} was expected")),
        }
    }

    fn keyword(&mut self, kw: &str) -> Result<(), BvhError> {
        let t = self.expect_token(&format!("'{kw}'"))?;
        if t.eq_ignore_ascii_case(kw) {
            Ok(())
        } else {
            self.err(format!("expected '{kw}', found '{t}'"))
        }
    }

    fn number(&mut self, what: &str) -> Result<f64, BvhError> {
        let t = self.expect_token(what)?;
        match t.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => self.err(format!("expected {what} (a finite number), found '{t}'")),
        }
    }

    fn vec3(&mut self, what: &str) -> Result<Vec3, BvhError> {
        let mut v = Vec3::zeros();
        for k in 0..3 {
            v[k] = self.number(what)?;
            if v[k].abs() > MAX_VALUE {
                return self.err(format!("{what} {:?} is larger than {MAX_VALUE:e}", v[k]));
            }
        }
        Ok(v)
    }

    fn file(mut self) -> Result<Bvh, BvhError> {
        self.keyword("HIERARCHY")?;
        let mut joints = Vec::new();
        let mut channels = 0usize;
        loop {
            let t = self.expect_token("'ROOT' or 'MOTION'")?;
            if t.eq_ignore_ascii_case("ROOT") {
                if !joints.is_empty() {
                    return self.err("a second ROOT: only one skeleton per file is supported");
                }
                self.joint(None, &mut joints, &mut channels, 0)?;
            } else if t.eq_ignore_ascii_case("MOTION") {
                break;
            } else {
                return self.err(format!("expected 'ROOT' or 'MOTION', found '{t}'"));
            }
        }
        if joints.is_empty() {
            return self.err("no ROOT joint before MOTION");
        }
        self.keyword("Frames:")?;
        let frames_token = self.expect_token("the frame count")?;
        let frames: usize = match frames_token.parse() {
            Ok(n) => n,
            Err(_) => {
                return self.err(format!("expected the frame count (a non-negative integer), found '{frames_token}'"))
            }
        };
        self.keyword("Frame")?;
        self.keyword("Time:")?;
        let frame_time = self.number("the frame time")?;
        if !(MIN_FRAME_TIME_S..=MAX_FRAME_TIME_S).contains(&frame_time) {
            return self.err(format!(
                "frame time {frame_time:?} s: expected {MIN_FRAME_TIME_S} to {MAX_FRAME_TIME_S} s (10 kHz to one frame a minute)"
            ));
        }
        if self.pos < self.tokens.len() {
            return self.err("unexpected values after the frame time on the same line");
        }
        // One frame per line; blank lines are ignored.
        let mut values = Vec::with_capacity(frames.min(1 << 16) * channels);
        let mut read = 0usize;
        while self.line < self.lines.len() {
            let line_no = self.line + 1;
            let text = self.lines[self.line];
            self.line += 1;
            let toks: Vec<&str> = text.split_whitespace().collect();
            if toks.is_empty() {
                continue;
            }
            if read == frames {
                return Err(BvhError {
                    line: line_no,
                    message: format!("more frame data than the {frames} frames the header declares"),
                });
            }
            if toks.len() != channels {
                return Err(BvhError {
                    line: line_no,
                    message: format!(
                        "frame {} has {} values, but the hierarchy declares {channels} channels",
                        read + 1,
                        toks.len()
                    ),
                });
            }
            for (c, t) in toks.iter().enumerate() {
                match t.parse::<f64>() {
                    Ok(v) if v.is_finite() && v.abs() <= MAX_VALUE => values.push(v),
                    _ => {
                        return Err(BvhError {
                            line: line_no,
                            message: format!(
                                "frame {}, channel {}: '{t}' is not a finite number of at most {MAX_VALUE:e}",
                                read + 1,
                                c + 1
                            ),
                        })
                    }
                }
            }
            read += 1;
        }
        if read != frames {
            return Err(BvhError {
                line: self.lines.len(),
                message: format!("the header declares {frames} frames, but the file holds {read} (truncated?)"),
            });
        }
        Ok(Bvh { joints, frame_time, values })
    }

    fn joint(
        &mut self,
        parent: Option<usize>,
        joints: &mut Vec<BvhJoint>,
        channels: &mut usize,
        depth: usize,
    ) -> Result<(), BvhError> {
        if depth > 256 {
            return self.err("hierarchy nested deeper than 256 joints");
        }
        let name = self.expect_token("a joint name")?.to_string();
        if joints.iter().any(|j: &BvhJoint| j.name == name) {
            return self.err(format!("joint name '{name}' appears twice"));
        }
        self.keyword("{")?;
        self.keyword("OFFSET")?;
        let offset = self.vec3("an OFFSET value")?;
        let index = joints.len();
        joints.push(BvhJoint { name, parent, offset, channels: Vec::new(), channel_start: *channels, end_site: None });
        loop {
            let t = self.expect_token("'CHANNELS', 'JOINT', 'End Site' or '}'")?;
            if t.eq_ignore_ascii_case("CHANNELS") {
                if !joints[index].channels.is_empty() {
                    return self.err("a second CHANNELS line for the same joint");
                }
                if joints.len() > index + 1 {
                    return self.err("CHANNELS must come before the joint's children");
                }
                let count_tok = self.expect_token("the channel count")?;
                let count: usize = match count_tok.parse() {
                    Ok(n) if n <= 6 => n,
                    _ => return self.err(format!("expected a channel count from 0 to 6, found '{count_tok}'")),
                };
                let mut list = Vec::with_capacity(count);
                for _ in 0..count {
                    let c = self.expect_token("a channel name")?;
                    match Channel::parse(c) {
                        Some(ch) if !list.contains(&ch) => list.push(ch),
                        Some(_) => return self.err(format!("channel '{c}' repeated")),
                        None => {
                            return self.err(format!("unknown channel '{c}' (expected X/Y/Z position or rotation)"))
                        }
                    }
                }
                *channels += count;
                joints[index].channels = list;
            } else if t.eq_ignore_ascii_case("JOINT") {
                self.joint(Some(index), joints, channels, depth + 1)?;
            } else if t.eq_ignore_ascii_case("End") {
                self.keyword("Site")?;
                self.keyword("{")?;
                self.keyword("OFFSET")?;
                let e = self.vec3("an End Site OFFSET value")?;
                self.keyword("}")?;
                joints[index].end_site = Some(e);
            } else if t == "}" {
                return Ok(());
            } else {
                return self.err(format!("expected 'CHANNELS', 'JOINT', 'End Site' or '}}', found '{t}'"));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn gz(text: &[u8]) -> Vec<u8> {
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        enc.write_all(text).unwrap();
        enc.finish().unwrap()
    }

    #[test]
    fn a_gzip_that_inflates_past_the_limit_is_refused() {
        let text = b"HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n}\nMOTION\nFrames: 1\nFrame Time: 0.01\n0 0 0\n";
        assert_eq!(Bvh::from_bytes("a.bvh.gz", &gz(text)).unwrap().frames(), 1);
        let e = Bvh::from_bytes_within("bomb.bvh.gz", &gz(&vec![b' '; 4096]), 1000).unwrap_err().to_string();
        assert!(e.contains("bomb.bvh.gz") && e.contains("more than 1000 bytes"), "{e}");
    }
}
