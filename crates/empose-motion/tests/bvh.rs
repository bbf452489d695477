//! BVH reading: hand-written files with odd channel orders, every malformed-input
//! case as an error with its line, round trips, gzip, and never a panic.

use empose_math::{rotation, Mat3, Vec3};
use empose_motion::{Bvh, Channel};
use proptest::prelude::*;

const ODD: &str = "HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Yrotation Xposition Zrotation Yposition Xrotation Zposition
  JOINT chest
  {
    OFFSET 0 10 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    JOINT head
    {
      OFFSET 0 5 0
      CHANNELS 0
      End Site
      {
        OFFSET 0 2 0
      }
    }
  }
  JOINT leg
  {
    OFFSET 3 -1 0
    CHANNELS 1 Zrotation
    End Site { OFFSET 0 -8 0 }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 1 0 2 0 3 0 0 0 0
90 1 0 2 0 3 90 0 0 45

";

fn rz(deg: f64) -> Mat3 {
    rotation::exp(&Vec3::new(0.0, 0.0, deg.to_radians()))
}
fn rx(deg: f64) -> Mat3 {
    rotation::exp(&Vec3::new(deg.to_radians(), 0.0, 0.0))
}
fn ry(deg: f64) -> Mat3 {
    rotation::exp(&Vec3::new(0.0, deg.to_radians(), 0.0))
}

#[test]
fn odd_channel_orders_parse_and_pose() {
    let b = Bvh::parse(ODD).unwrap();
    assert_eq!(b.joints.len(), 4);
    assert_eq!(b.channel_count(), 10);
    assert_eq!(b.frames(), 2);
    assert!((b.frame_time - 0.0333333).abs() < 1e-12);
    assert_eq!(b.joints[0].channels[0], Channel::Yrotation);
    assert_eq!(b.joints[1].channel_start, 6);
    assert_eq!(b.joints[2].channels.len(), 0);
    assert_eq!(b.joints[2].end_site, Some(Vec3::new(0.0, 2.0, 0.0)));
    assert_eq!(b.joints[3].parent, Some(0));
    assert_eq!(b.joints[3].channel_start, 9);
    // Frame 0: root at (1, 2, 3), no rotation.
    let (_, pos) = b.world(0);
    assert!((pos[0] - Vec3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
    assert!((pos[2] - Vec3::new(1.0, 17.0, 3.0)).norm() < 1e-12);
    // Frame 1: root Yrot 90 then Zrot 0 then Xrot 0 -> R = Ry(90); chest Xrot 90.
    let (rot, pos) = b.world(1);
    assert!((rot[0] - ry(90.0)).norm() < 1e-12);
    assert!((rot[1] - ry(90.0) * rx(90.0)).norm() < 1e-12);
    let leg = Vec3::new(1.0, 2.0, 3.0) + ry(90.0) * Vec3::new(3.0, -1.0, 0.0);
    assert!((pos[3] - leg).norm() < 1e-12);
    assert!((rot[3] - ry(90.0) * rz(45.0)).norm() < 1e-12);
}

#[test]
fn channel_product_follows_file_order() {
    let text = "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n10 20 30\n";
    let b = Bvh::parse(text).unwrap();
    assert!((b.local_rotation(0, 0) - rz(10.0) * rx(20.0) * ry(30.0)).norm() < 1e-12);
}

fn err_of(text: &str) -> (usize, String) {
    let e = Bvh::parse(text).unwrap_err();
    (e.line, e.message)
}

#[test]
fn malformed_inputs_name_the_line() {
    // Truncated inside the hierarchy.
    let (l, m) = err_of("HIERARCHY\nROOT a\n{\nOFFSET 0 0");
    assert!(m.contains("file ends"), "{l}: {m}");
    // Frame with too few values.
    let (l, m) = err_of(&ODD.replace("90 1 0 2 0 3 90 0 0 45", "90 1 0 2 0 3 90 0 0"));
    assert_eq!(l, 31);
    assert!(m.contains("frame 2 has 9 values") && m.contains("10 channels"), "{m}");
    // Non-numeric value.
    let (l, m) = err_of(&ODD.replace("0 1 0 2 0 3 0 0 0 0", "0 1 0 2 zero 3 0 0 0 0"));
    assert_eq!(l, 30);
    assert!(m.contains("'zero'") && m.contains("channel 5"), "{m}");
    // NaN is not a value.
    let (_, m) = err_of(&ODD.replace("0 1 0 2 0 3 0 0 0 0", "0 1 0 2 nan 3 0 0 0 0"));
    assert!(m.contains("finite"), "{m}");
    // Frame count disagreeing with the data, both ways.
    let (_, m) = err_of(&ODD.replace("Frames: 2", "Frames: 3"));
    assert!(m.contains("declares 3 frames") && m.contains("holds 2"), "{m}");
    let (l, m) = err_of(&ODD.replace("Frames: 2", "Frames: 1"));
    assert_eq!(l, 31);
    assert!(m.contains("more frame data"), "{m}");
    // Channel count disagreeing with the listed channels.
    let (l, m) = err_of(&ODD.replace("CHANNELS 3 Xrotation", "CHANNELS 4 Xrotation"));
    assert_eq!(l, 10, "{m}"); // the count promised a 4th channel; the next token is on line 10
    assert!(m.contains("channel"), "{m}");
    // Unknown channel, bad count, bad keyword, bad offset.
    let (_, m) = err_of(&ODD.replace("Yrotation Zrotation\n", "Wrotation Zrotation\n"));
    assert!(m.contains("unknown channel 'Wrotation'"), "{m}");
    let (_, m) = err_of(&ODD.replace("CHANNELS 1 Zrotation", "CHANNELS 9 Zrotation"));
    assert!(m.contains("0 to 6"), "{m}");
    let (l, m) = err_of(&ODD.replace("OFFSET 3 -1 0", "OFSET 3 -1 0"));
    assert_eq!(l, 22);
    assert!(m.contains("expected 'OFFSET'"), "{m}");
    let (_, m) = err_of(&ODD.replace("OFFSET 0 10 0", "OFFSET 0 ten 0"));
    assert!(m.contains("'ten'"), "{m}");
    // Missing MOTION header pieces.
    for bad in ["-1", "0", "1e300"] {
        let (l, m) = err_of(&ODD.replace("Frame Time: 0.0333333", &format!("Frame Time: {bad}")));
        assert!(l == 29 && m.contains("frame time") && m.len() < 120 && m.contains("expected"), "{l}: {m}");
    }
    // Values no capture has, which would overflow: an offset of 1e308, a channel of 1e300.
    let (l, m) = err_of(&ODD.replace("OFFSET 0 0 0", "OFFSET 1e308 0 0"));
    assert!(l == 4 && m.contains("larger than"), "{l}: {m}");
    let (l, m) = err_of(&ODD.replace("0 1 0 2 0 3 0 0 0 0", "0 1e300 0 2 0 3 0 0 0 0"));
    assert!(l == 30 && m.contains("channel 2") && m.contains("at most"), "{l}: {m}");
    let (_, m) = err_of(&ODD.replace("Frames: 2", "Frames: two"));
    assert!(m.contains("frame count"), "{m}");
    let (_, m) = err_of("");
    assert!(m.contains("HIERARCHY"), "{m}");
    let (_, m) = err_of("HIERARCHY\nMOTION\nFrames: 0\nFrame Time: 0.1\n");
    assert!(m.contains("no ROOT"), "{m}");
    let (_, m) = err_of(&ODD.replace("JOINT leg", "JOINT chest"));
    assert!(m.contains("twice"), "{m}");
}

#[test]
fn a_byte_order_mark_is_accepted() {
    let with_bom = format!("\u{feff}{ODD}");
    assert_eq!(Bvh::parse(&with_bom).unwrap(), Bvh::parse(ODD).unwrap());
}

#[test]
fn round_trip_through_text() {
    let a = Bvh::parse(ODD).unwrap();
    let b = Bvh::parse(&a.to_text()).unwrap();
    assert_eq!(a.joints.len(), b.joints.len());
    for (x, y) in a.joints.iter().zip(&b.joints) {
        assert_eq!(
            (&x.name, x.parent, &x.channels, x.channel_start),
            (&y.name, y.parent, &y.channels, y.channel_start)
        );
        assert!((x.offset - y.offset).norm() < 1e-6);
        assert_eq!(x.end_site.is_some(), y.end_site.is_some());
    }
    assert!((a.frame_time - b.frame_time).abs() < 1e-8);
    assert!(a.values.iter().zip(&b.values).all(|(x, y)| (x - y).abs() < 1e-6));
}

#[test]
fn gzip_files_are_read() {
    use std::io::Write;
    let dir = std::env::temp_dir().join(format!("empose-bvh-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("a.bvh.gz");
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    enc.write_all(ODD.as_bytes()).unwrap();
    std::fs::write(&path, enc.finish().unwrap()).unwrap();
    assert_eq!(Bvh::read(&path).unwrap(), Bvh::parse(ODD).unwrap());
    let plain = dir.join("a.bvh");
    std::fs::write(&plain, ODD).unwrap();
    assert_eq!(Bvh::read(&plain).unwrap().frames(), 2);
    let e = Bvh::read(dir.join("missing.bvh")).unwrap_err().to_string();
    assert!(e.contains("missing.bvh"), "{e}");
    std::fs::write(&plain, ODD.replace("Frames: 2", "Frames: 5")).unwrap();
    let e = Bvh::read(&plain).unwrap_err().to_string();
    assert!(e.contains("a.bvh") && e.contains("line"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn staged_bandai_clip_parses() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/bandai-namco/dataset-2/data/dataset-2_walk_feminine_002.bvh.gz");
    if !path.exists() {
        eprintln!("SKIPPED staged_bandai_clip_parses: needs ../shared/data/bandai-namco (not present)");
        return;
    }
    let b = Bvh::read(&path).unwrap();
    assert_eq!(b.joints.len(), 22);
    assert_eq!(b.frames(), 255);
    assert_eq!(b.joints[0].name, "joint_Root");
    assert!((b.frame_time - 1.0 / 30.0).abs() < 1e-6);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, .. ProptestConfig::default() })]

    #[test]
    fn arbitrary_text_never_panics(s in "\\PC{0,400}") {
        let _ = Bvh::parse(&s);
    }

    #[test]
    fn mutated_files_never_panic(cut in 0usize..ODD.len(), insert in "[0-9a-zA-Z{}. \\n-]{0,12}", drop in 0usize..20) {
        let mut s = ODD.to_string();
        let cut = (0..=cut).rev().find(|&i| s.is_char_boundary(i)).unwrap_or(0);
        let end = (cut + drop).min(s.len());
        s.replace_range(cut..end, &insert);
        let _ = Bvh::parse(&s);
        let _ = Bvh::parse(&s[..cut]);
    }
}
