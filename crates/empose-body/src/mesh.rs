//! Mesh topology (incident faces) and Wavefront OBJ output (with named groups) and input for checking round trips.

use std::fmt::Write as _;
use std::io;
use std::path::Path;

use crate::Vec3;

/// For each vertex, the faces that use it, in face order.
pub fn incident_faces(faces: &[[u32; 3]], num_vertices: usize) -> Vec<Vec<usize>> {
    let mut out = vec![Vec::new(); num_vertices];
    for (f, tri) in faces.iter().enumerate() {
        for &v in tri {
            out[v as usize].push(f);
        }
    }
    out
}

/// A named part of an OBJ file.
pub struct ObjGroup<'a> {
    /// Object name (`o` line).
    pub name: &'a str,
    /// Vertex positions.
    pub vertices: &'a [Vec3],
    /// Triangles indexing `vertices` (0-based).
    pub faces: &'a [[u32; 3]],
}

/// Renders groups as OBJ text (vertex indices 1-based, running across groups).
pub fn obj_string(header: &str, groups: &[ObjGroup<'_>]) -> String {
    let mut s = String::new();
    for line in header.lines() {
        let _ = writeln!(s, "# {line}");
    }
    let mut base = 1usize;
    for g in groups {
        let _ = writeln!(s, "o {}", g.name);
        for v in g.vertices {
            let _ = writeln!(s, "v {:.6} {:.6} {:.6}", v.x, v.y, v.z);
        }
        for f in g.faces {
            let _ = writeln!(s, "f {} {} {}", f[0] as usize + base, f[1] as usize + base, f[2] as usize + base);
        }
        base += g.vertices.len();
    }
    s
}

/// Writes OBJ text to `path` atomically.
pub fn write_atomic(path: &Path, text: &str) -> io::Result<()> {
    empose_io::write_bytes(path, text.as_bytes())
}

/// A parsed OBJ: object names with their vertex and face ranges.
#[derive(Debug, Default)]
pub struct ObjMesh {
    /// All vertices.
    pub vertices: Vec<Vec3>,
    /// All triangles, 0-based over `vertices`.
    pub faces: Vec<[u32; 3]>,
    /// (name, first vertex, vertex count) per `o` line.
    pub objects: Vec<(String, usize, usize)>,
}

/// Parses the `o`, `v` and triangular `f` lines of an OBJ file; errors name the line.
pub fn parse_obj(text: &str) -> Result<ObjMesh, String> {
    let mut m = ObjMesh::default();
    for (no, line) in text.lines().enumerate() {
        let mut it = line.split_whitespace();
        match it.next() {
            Some("o") => m.objects.push((it.collect::<Vec<_>>().join(" "), m.vertices.len(), 0)),
            Some("v") => {
                let xs: Vec<f64> = it
                    .map(|t| t.parse::<f64>())
                    .collect::<Result<_, _>>()
                    .map_err(|e| format!("line {}: {e}", no + 1))?;
                if xs.len() < 3 {
                    return Err(format!("line {}: vertex needs 3 coordinates", no + 1));
                }
                m.vertices.push(Vec3::new(xs[0], xs[1], xs[2]));
                if let Some(o) = m.objects.last_mut() {
                    o.2 += 1;
                }
            }
            Some("f") => {
                let idx: Vec<u32> = it
                    .map(|t| t.split('/').next().unwrap_or("").parse::<u32>().map(|i| i - 1))
                    .collect::<Result<_, _>>()
                    .map_err(|e| format!("line {}: {e}", no + 1))?;
                if idx.len() != 3 {
                    return Err(format!("line {}: expected a triangle", no + 1));
                }
                m.faces.push([idx[0], idx[1], idx[2]]);
            }
            _ => {}
        }
    }
    Ok(m)
}
