//! Gmsh `.msh`: version 2.2 (ASCII and binary, as TetWild writes) and 4.1 (ASCII). Only
//! 4-node tetrahedra are kept; other element types are skipped. Node tags may be any positive
//! integers. The first tag of a 2.2 element (its physical group) and the entity tag of a 4.1
//! block become the tet label.

use super::{LoadedMesh, cursor::Bytes, cursor::parse_finite};
use crate::error::{Error, Location, Result};
use crate::mesh::TetMesh;
use std::collections::HashMap;
use std::path::Path;

const TET4: i64 = 4;

/// Nodes per element for the Gmsh element types (needed to skip non-tet elements).
fn nodes_per_element(kind: i64) -> Option<usize> {
    Some(match kind {
        1 => 2,
        2 => 3,
        3 => 4,
        4 => 4,
        5 => 8,
        6 => 6,
        7 => 5,
        8 => 3,
        9 => 6,
        10 => 9,
        11 => 10,
        12 => 27,
        13 => 18,
        14 => 14,
        15 => 1,
        16 => 8,
        17 => 20,
        18 => 15,
        19 => 13,
        _ => return None,
    })
}

/// Maps node tags to 0-based indices; dense 1..=n tags (the usual case) need no hash map.
struct NodeIndex {
    dense: bool,
    map: HashMap<u64, u32>,
}

impl NodeIndex {
    fn new(tags: &[u64]) -> std::result::Result<Self, String> {
        let dense = tags.iter().enumerate().all(|(i, &t)| t == i as u64 + 1);
        let mut map = HashMap::new();
        if !dense {
            map.reserve(tags.len());
            for (i, &t) in tags.iter().enumerate() {
                if map.insert(t, i as u32).is_some() {
                    return Err(format!("node tag {t} appears twice"));
                }
            }
        }
        Ok(NodeIndex { dense, map })
    }
    fn get(&self, tag: i64, n: usize) -> Option<u32> {
        if tag <= 0 {
            return None;
        }
        if self.dense {
            ((tag as usize) <= n).then(|| (tag - 1) as u32)
        } else {
            self.map.get(&(tag as u64)).copied()
        }
    }
}

fn ints(line: &str, cur: &Bytes, what: &str) -> Result<Vec<i64>> {
    line.split_ascii_whitespace()
        .map(|t| {
            t.parse::<i64>()
                .map_err(|_| cur.err_line_prev(format!("expected integers in {what}, found `{t}`")))
        })
        .collect()
}

impl Bytes<'_> {
    /// An error on the line just read.
    fn err_line_prev(&self, msg: impl Into<String>) -> Error {
        let e = self.err_line(msg);
        match e {
            Error::Parse { file, msg, .. } => Error::Parse {
                file,
                at: crate::error::Location::Line(self.line() - 1),
                msg,
            },
            e => e,
        }
    }
}

pub fn parse(file: &Path, data: &[u8]) -> Result<LoadedMesh> {
    let mut cur = Bytes::new(file, data);
    let first = cur.expect_line("the `$MeshFormat` header")?;
    if first != "$MeshFormat" {
        return Err(cur.err_line_prev(format!(
            "not a Gmsh file: expected `$MeshFormat`, found `{}`",
            truncate(first)
        )));
    }
    let fmt = cur.expect_line("the mesh format line")?;
    let parts: Vec<&str> = fmt.split_ascii_whitespace().collect();
    if parts.len() != 3 {
        return Err(cur.err_line_prev(format!(
            "expected `version file-type data-size`, found `{}`",
            truncate(fmt)
        )));
    }
    let version = parts[0];
    let binary = match parts[1] {
        "0" => false,
        "1" => true,
        t => {
            return Err(cur.err_line_prev(format!(
                "file-type must be 0 (ASCII) or 1 (binary), found `{t}`"
            )));
        }
    };
    if binary {
        if parts[2] != "8" {
            return Err(
                cur.err_line_prev(format!("binary data-size must be 8, found `{}`", parts[2]))
            );
        }
        let at = cur.pos();
        cur.little_endian = true;
        let one = cur.read_i32("endianness marker")?;
        cur.little_endian = match one {
            1 => true,
            0x0100_0000 => false,
            _ => return Err(cur.err_byte(at, format!("bad endianness marker {one} (expected 1)"))),
        };
        // The marker is followed by a newline before `$EndMeshFormat`.
    }
    let end = cur.expect_line("`$EndMeshFormat`")?;
    if end != "$EndMeshFormat" {
        return Err(cur.err_line_prev(format!(
            "expected `$EndMeshFormat`, found `{}`",
            truncate(end)
        )));
    }
    match (version, binary) {
        ("2.2" | "2.1" | "2", _) => parse_sections(
            &mut cur,
            |c| read_nodes_v2(c, binary),
            |c, n, index, out| read_elements_v2(c, binary, n, index, out),
        ),
        ("4.1", false) => parse_sections(&mut cur, read_nodes_v41, read_elements_v41),
        ("4.1", true) => Err(Error::Unsupported(format!(
            "{}: binary Gmsh 4.1 (save as ASCII 4.1 or 2.2)",
            file.display()
        ))),
        (v, _) => Err(cur.err_line(format!(
            "unsupported Gmsh version {v} (2.2 and 4.1 are supported)"
        ))),
    }
}

fn truncate(s: &str) -> String {
    s.chars().take(40).collect()
}

/// The section loop shared by both versions: `$Nodes` then `$Elements` (read by the
/// version's readers), any other section skipped to its `$End` tag.
fn parse_sections(
    cur: &mut Bytes,
    mut read_nodes: impl FnMut(&mut Bytes) -> Result<(Vec<[f64; 3]>, NodeIndex)>,
    mut read_elements: impl FnMut(&mut Bytes, usize, &NodeIndex, &mut Elements) -> Result<()>,
) -> Result<LoadedMesh> {
    let mut nodes: Option<(Vec<[f64; 3]>, NodeIndex)> = None;
    let mut elements = Elements::default();
    let mut saw_elements = false;
    while let Some(line) = cur.read_line()? {
        match line.trim() {
            "" => continue,
            "$Nodes" => {
                if nodes.is_some() {
                    return Err(cur.err_line_prev("a second `$Nodes` section"));
                }
                nodes = Some(read_nodes(cur)?);
            }
            "$Elements" => {
                let Some((verts, index)) = nodes.as_ref() else {
                    return Err(cur.err_line_prev("`$Elements` comes before `$Nodes`"));
                };
                if saw_elements {
                    return Err(cur.err_line_prev("a second `$Elements` section"));
                }
                saw_elements = true;
                read_elements(cur, verts.len(), index, &mut elements)?;
            }
            s if s.starts_with('$') && !s.starts_with("$End") => {
                let tag = format!("$End{}", &s[1..]);
                cur.skip_past(&tag)?;
            }
            s => {
                return Err(cur.err_line_prev(format!(
                    "expected a section like `$Nodes`, found `{}`",
                    truncate(s)
                )));
            }
        }
    }
    let (vertices, _) = nodes.ok_or_else(|| cur.err_line("no `$Nodes` section"))?;
    if !saw_elements {
        return Err(cur.err_line("no `$Elements` section"));
    }
    Ok(elements.into_loaded(vertices))
}

fn read_count(cur: &mut Bytes, what: &str) -> Result<usize> {
    let l = cur.expect_line(what)?;
    l.parse::<usize>()
        .map_err(|_| cur.err_line_prev(format!("expected {what}, found `{}`", truncate(l))))
}

/// Checks the closing tag of a section. After a binary block the newline before the tag is
/// optional (TetWild omits it) and anything else is reported by byte offset.
fn expect_end(cur: &mut Bytes, tag: &str, binary: bool) -> Result<()> {
    if binary {
        cur.skip_newlines();
        let at = cur.pos();
        if !cur.starts_with(tag.as_bytes()) {
            return Err(cur.err_byte(
                at,
                format!("expected `{tag}` after the binary data (wrong count?)"),
            ));
        }
    }
    let l = cur.expect_line(tag)?;
    if l != tag {
        return Err(cur.err_line_prev(format!(
            "expected `{tag}`, found `{}` (wrong count?)",
            truncate(l)
        )));
    }
    Ok(())
}

fn read_nodes_v2(cur: &mut Bytes, binary: bool) -> Result<(Vec<[f64; 3]>, NodeIndex)> {
    let n = read_count(cur, "the node count")?;
    let mut tags = Vec::with_capacity(n.min(1 << 20));
    let mut verts = Vec::with_capacity(n.min(1 << 20));
    for i in 0..n {
        if binary {
            let at = cur.pos();
            let tag = cur.read_i32("node tag")?;
            let p = [
                cur.read_f64("node x")?,
                cur.read_f64("node y")?,
                cur.read_f64("node z")?,
            ];
            if tag <= 0 {
                return Err(cur.err_byte(at, format!("node {} has non-positive tag {tag}", i + 1)));
            }
            if let Some(c) = p.iter().find(|c| !c.is_finite()) {
                return Err(cur.err_byte(at, format!("node {tag} has a non-finite coordinate {c}")));
            }
            tags.push(tag as u64);
            verts.push(p);
        } else {
            let l = cur.expect_line("a node")?;
            let f: Vec<&str> = l.split_ascii_whitespace().collect();
            if f.len() < 4 {
                return Err(
                    cur.err_line_prev(format!("a node needs `tag x y z`, found `{}`", truncate(l)))
                );
            }
            let tag: u64 = f[0]
                .parse()
                .ok()
                .filter(|&t| t > 0)
                .ok_or_else(|| cur.err_line_prev(format!("bad node tag `{}`", f[0])))?;
            let mut p = [0.0; 3];
            for d in 0..3 {
                p[d] = parse_finite(f[1 + d])
                    .map_err(|m| cur.err_line_prev(format!("node {tag}: {m}")))?;
            }
            tags.push(tag);
            verts.push(p);
        }
    }
    expect_end(cur, "$EndNodes", binary)?;
    let index = NodeIndex::new(&tags).map_err(|m| cur.err_line(m))?;
    Ok((verts, index))
}

/// Tets read so far with their labels and file locations.
#[derive(Default)]
struct Elements {
    tets: Vec<[u32; 4]>,
    labels: Vec<i32>,
    locations: Vec<Location>,
}

impl Elements {
    fn into_loaded(self, vertices: Vec<[f64; 3]>) -> LoadedMesh {
        LoadedMesh {
            mesh: TetMesh {
                vertices,
                tets: self.tets,
            },
            labels: Some(self.labels),
            tet_locations: Some(self.locations),
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn push_element(
    cur: &Bytes,
    kind: i64,
    tags: &[i64],
    node_tags: &[i64],
    n: usize,
    index: &NodeIndex,
    out: &mut Elements,
    at: Location,
    err: &dyn Fn(&Bytes, String) -> Error,
) -> Result<()> {
    if kind != TET4 {
        return Ok(());
    }
    let mut tet = [0u32; 4];
    for (slot, &t) in tet.iter_mut().zip(node_tags) {
        *slot = index
            .get(t, n)
            .ok_or_else(|| err(cur, format!("element references unknown node {t}")))?;
    }
    out.tets.push(tet);
    out.labels.push(
        tags.first()
            .map_or(0, |&t| t.clamp(i32::MIN as i64, i32::MAX as i64) as i32),
    );
    out.locations.push(at);
    Ok(())
}

fn read_elements_v2(
    cur: &mut Bytes,
    binary: bool,
    n: usize,
    index: &NodeIndex,
    out: &mut Elements,
) -> Result<()> {
    let total = read_count(cur, "the element count")?;
    if binary {
        let mut read = 0usize;
        while read < total {
            let at = cur.pos();
            let kind = cur.read_i32("element block header")? as i64;
            let count = cur.read_i32("element block header")?;
            let ntags = cur.read_i32("element block header")?;
            let nn = nodes_per_element(kind)
                .ok_or_else(|| cur.err_byte(at, format!("unknown element type {kind}")))?;
            if count <= 0 || !(0..=64).contains(&ntags) || read + count as usize > total {
                return Err(cur.err_byte(
                    at,
                    format!("bad element block header (count {count}, tags {ntags})"),
                ));
            }
            let mut rec = vec![0i64; 1 + ntags as usize + nn];
            for _ in 0..count {
                let at = cur.pos();
                for r in rec.iter_mut() {
                    *r = cur.read_i32("element record")? as i64;
                }
                let err = |c: &Bytes, m: String| c.err_byte(at, m);
                push_element(
                    cur,
                    kind,
                    &rec[1..1 + ntags as usize],
                    &rec[1 + ntags as usize..],
                    n,
                    index,
                    out,
                    Location::Byte(at),
                    &err,
                )?;
            }
            read += count as usize;
        }
    } else {
        for _ in 0..total {
            let l = cur.expect_line("an element")?;
            let v = ints(l, cur, "an element")?;
            if v.len() < 3 {
                return Err(cur.err_line_prev("an element needs `id type ntags ...`"));
            }
            let (kind, ntags) = (v[1], v[2]);
            let nn = nodes_per_element(kind)
                .ok_or_else(|| cur.err_line_prev(format!("unknown element type {kind}")))?;
            if ntags < 0 || v.len() != 3 + ntags as usize + nn {
                return Err(cur.err_line_prev(format!(
                    "element {} of type {kind} with {ntags} tags needs {} numbers, found {}",
                    v[0],
                    3 + ntags.max(0) as usize + nn,
                    v.len()
                )));
            }
            let err = |c: &Bytes, m: String| c.err_line_prev(m);
            let line = Location::Line(cur.line() - 1);
            push_element(
                cur,
                kind,
                &v[3..3 + ntags as usize],
                &v[3 + ntags as usize..],
                n,
                index,
                out,
                line,
                &err,
            )?;
        }
    }
    expect_end(cur, "$EndElements", binary)
}

/// The `$Nodes` section of Gmsh 4.1 (entity blocks of tags, then coordinates).
fn read_nodes_v41(cur: &mut Bytes) -> Result<(Vec<[f64; 3]>, NodeIndex)> {
    let h = ints(
        cur.expect_line("the `$Nodes` header")?,
        cur,
        "the `$Nodes` header",
    )?;
    if h.len() != 4 || h[0] < 0 || h[1] < 0 {
        return Err(
            cur.err_line_prev("`$Nodes` header must be `numEntityBlocks numNodes minTag maxTag`")
        );
    }
    let total = h[1] as usize;
    let mut tags = Vec::with_capacity(total.min(1 << 20));
    let mut verts = Vec::with_capacity(total.min(1 << 20));
    for _ in 0..h[0] {
        let b = ints(
            cur.expect_line("a node block header")?,
            cur,
            "a node block header",
        )?;
        if b.len() != 4 || b[3] < 0 {
            return Err(cur.err_line_prev(
                "node block header must be `entityDim entityTag parametric numNodes`",
            ));
        }
        if b[2] != 0 {
            return Err(cur.err_line_prev("parametric nodes are not supported"));
        }
        let count = b[3] as usize;
        if tags.len() + count > total {
            return Err(cur.err_line_prev(format!(
                "node blocks hold more than the {total} nodes announced"
            )));
        }
        for _ in 0..count {
            let l = cur.expect_line("a node tag")?;
            let t: u64 = l
                .parse()
                .ok()
                .filter(|&t| t > 0)
                .ok_or_else(|| cur.err_line_prev(format!("bad node tag `{}`", truncate(l))))?;
            tags.push(t);
        }
        for _ in 0..count {
            let l = cur.expect_line("node coordinates")?;
            let f: Vec<&str> = l.split_ascii_whitespace().collect();
            if f.len() != 3 {
                return Err(cur.err_line_prev(format!("expected `x y z`, found `{}`", truncate(l))));
            }
            let mut p = [0.0; 3];
            for d in 0..3 {
                p[d] = parse_finite(f[d]).map_err(|m| cur.err_line_prev(m))?;
            }
            verts.push(p);
        }
    }
    if verts.len() != total {
        return Err(cur.err_line(format!(
            "`$Nodes` announced {total} nodes, blocks hold {}",
            verts.len()
        )));
    }
    expect_end(cur, "$EndNodes", false)?;
    let index = NodeIndex::new(&tags).map_err(|m| cur.err_line(m))?;
    Ok((verts, index))
}

/// The `$Elements` section of Gmsh 4.1 (entity blocks of one element type each).
fn read_elements_v41(
    cur: &mut Bytes,
    n: usize,
    index: &NodeIndex,
    elements: &mut Elements,
) -> Result<()> {
    let h = ints(
        cur.expect_line("the `$Elements` header")?,
        cur,
        "the `$Elements` header",
    )?;
    if h.len() != 4 || h[0] < 0 || h[1] < 0 {
        return Err(cur.err_line_prev(
            "`$Elements` header must be `numEntityBlocks numElements minTag maxTag`",
        ));
    }
    let mut seen = 0usize;
    for _ in 0..h[0] {
        let b = ints(
            cur.expect_line("an element block header")?,
            cur,
            "an element block header",
        )?;
        if b.len() != 4 || b[3] < 0 {
            return Err(cur.err_line_prev(
                "element block header must be `entityDim entityTag elementType numElements`",
            ));
        }
        let (entity, kind, count) = (b[1], b[2], b[3] as usize);
        let nn = nodes_per_element(kind)
            .ok_or_else(|| cur.err_line_prev(format!("unknown element type {kind}")))?;
        seen += count;
        if seen > h[1] as usize {
            return Err(cur.err_line_prev(format!(
                "element blocks hold more than the {} elements announced",
                h[1]
            )));
        }
        for _ in 0..count {
            let v = ints(cur.expect_line("an element")?, cur, "an element")?;
            if v.len() != 1 + nn {
                return Err(cur.err_line_prev(format!(
                    "element of type {kind} needs a tag and {nn} nodes, found {} numbers",
                    v.len()
                )));
            }
            let err = |c: &Bytes, m: String| c.err_line_prev(m);
            let line = Location::Line(cur.line() - 1);
            push_element(
                cur,
                kind,
                &[entity],
                &v[1..],
                n,
                index,
                elements,
                line,
                &err,
            )?;
        }
    }
    if seen != h[1] as usize {
        return Err(cur.err_line(format!(
            "`$Elements` announced {} elements, blocks hold {seen}",
            h[1]
        )));
    }
    expect_end(cur, "$EndElements", false)?;
    Ok(())
}

/// Writes Gmsh 2.2 ASCII (used by tests and for exchange with tools that read only Gmsh).
pub fn write_v22_ascii(mesh: &TetMesh) -> String {
    use std::fmt::Write as _;
    let mut s = String::from("$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$Nodes\n");
    let _ = writeln!(s, "{}", mesh.vertices.len());
    for (i, p) in mesh.vertices.iter().enumerate() {
        let _ = writeln!(s, "{} {:?} {:?} {:?}", i + 1, p[0], p[1], p[2]);
    }
    let _ = writeln!(s, "$EndNodes\n$Elements\n{}", mesh.tets.len());
    for (i, t) in mesh.tets.iter().enumerate() {
        let _ = writeln!(
            s,
            "{} 4 2 1 1 {} {} {} {}",
            i + 1,
            t[0] + 1,
            t[1] + 1,
            t[2] + 1,
            t[3] + 1
        );
    }
    s.push_str("$EndElements\n");
    s
}

/// Writes Gmsh 4.1 ASCII with one volume entity holding all nodes and tets.
pub fn write_v41_ascii(mesh: &TetMesh) -> String {
    use std::fmt::Write as _;
    let (n, m) = (mesh.vertices.len(), mesh.tets.len());
    let mut s = String::from("$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n");
    let _ = writeln!(s, "1 {n} 1 {n}\n3 1 0 {n}");
    for i in 0..n {
        let _ = writeln!(s, "{}", i + 1);
    }
    for p in &mesh.vertices {
        let _ = writeln!(s, "{:?} {:?} {:?}", p[0], p[1], p[2]);
    }
    let _ = writeln!(s, "$EndNodes\n$Elements\n1 {m} 1 {m}\n3 1 4 {m}");
    for (i, t) in mesh.tets.iter().enumerate() {
        let _ = writeln!(
            s,
            "{} {} {} {} {}",
            i + 1,
            t[0] + 1,
            t[1] + 1,
            t[2] + 1,
            t[3] + 1
        );
    }
    s.push_str("$EndElements\n");
    s
}

/// Writes Gmsh 2.2 binary (little-endian), the layout TetWild produces.
pub fn write_v22_binary(mesh: &TetMesh) -> Vec<u8> {
    let mut b = Vec::with_capacity(32 * mesh.vertices.len() + 24 * mesh.tets.len() + 128);
    b.extend_from_slice(b"$MeshFormat\n2.2 1 8\n");
    b.extend_from_slice(&1i32.to_le_bytes());
    b.extend_from_slice(b"\n$EndMeshFormat\n$Nodes\n");
    b.extend_from_slice(format!("{}\n", mesh.vertices.len()).as_bytes());
    for (i, p) in mesh.vertices.iter().enumerate() {
        b.extend_from_slice(&(i as i32 + 1).to_le_bytes());
        for c in p {
            b.extend_from_slice(&c.to_le_bytes());
        }
    }
    b.extend_from_slice(b"\n$EndNodes\n$Elements\n");
    b.extend_from_slice(format!("{}\n", mesh.tets.len()).as_bytes());
    for v in [4i32, mesh.tets.len() as i32, 0] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    for (i, t) in mesh.tets.iter().enumerate() {
        b.extend_from_slice(&(i as i32 + 1).to_le_bytes());
        for &v in t {
            b.extend_from_slice(&(v as i32 + 1).to_le_bytes());
        }
    }
    b.extend_from_slice(b"\n$EndElements\n");
    b
}
