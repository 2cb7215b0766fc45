//! VTK XML unstructured grid (`.vtu`) and time-series collections (`.pvd`) for ParaView.
//! Arrays are written base64-encoded ("binary" inline format) with UInt64 headers: compact,
//! exact, and still one self-contained XML file.

use crate::mesh::TetMesh;
use base64::Engine as _;
use std::fmt::Write as _;

/// A named array attached to points or cells; 1 or 3 components.
pub enum Field<'a> {
    Scalar(&'a str, &'a [f64]),
    Vector(&'a str, &'a [[f64; 3]]),
    Int(&'a str, &'a [i32]),
}

fn encode(bytes: &[u8]) -> String {
    let mut buf = Vec::with_capacity(8 + bytes.len());
    buf.extend_from_slice(&(bytes.len() as u64).to_le_bytes());
    buf.extend_from_slice(bytes);
    base64::engine::general_purpose::STANDARD.encode(buf)
}

fn f64_bytes(v: impl Iterator<Item = f64>) -> Vec<u8> {
    v.flat_map(|x| x.to_le_bytes()).collect()
}

fn array(s: &mut String, field: &Field) {
    let (name, ty, comps, data) = match field {
        Field::Scalar(n, v) => (*n, "Float64", 1, f64_bytes(v.iter().copied())),
        Field::Vector(n, v) => (*n, "Float64", 3, f64_bytes(v.iter().flatten().copied())),
        Field::Int(n, v) => (
            *n,
            "Int32",
            1,
            v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        ),
    };
    let _ = writeln!(
        s,
        "<DataArray type=\"{ty}\" Name=\"{name}\" NumberOfComponents=\"{comps}\" format=\"binary\">{}</DataArray>",
        encode(&data)
    );
}

/// Writes the mesh at `positions` (deformed or rest) with point and cell fields.
pub fn write(
    mesh: &TetMesh,
    positions: &[[f64; 3]],
    point_data: &[Field],
    cell_data: &[Field],
) -> String {
    let (n, m) = (positions.len(), mesh.tets.len());
    let mut s = String::with_capacity(48 * n + 64 * m + 1024);
    s.push_str("<?xml version=\"1.0\"?>\n<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n<UnstructuredGrid>\n");
    let _ = writeln!(s, "<Piece NumberOfPoints=\"{n}\" NumberOfCells=\"{m}\">");
    s.push_str("<Points>\n");
    array(&mut s, &Field::Vector("Points", positions));
    s.push_str("</Points>\n<Cells>\n");
    let conn: Vec<u8> = mesh
        .tets
        .iter()
        .flatten()
        .flat_map(|&v| (v as i64).to_le_bytes())
        .collect();
    let offsets: Vec<u8> = (1..=m).flat_map(|i| (4 * i as i64).to_le_bytes()).collect();
    let types = vec![10u8; m]; // VTK_TETRA
    let _ = writeln!(
        s,
        "<DataArray type=\"Int64\" Name=\"connectivity\" format=\"binary\">{}</DataArray>",
        encode(&conn)
    );
    let _ = writeln!(
        s,
        "<DataArray type=\"Int64\" Name=\"offsets\" format=\"binary\">{}</DataArray>",
        encode(&offsets)
    );
    let _ = writeln!(
        s,
        "<DataArray type=\"UInt8\" Name=\"types\" format=\"binary\">{}</DataArray>",
        encode(&types)
    );
    s.push_str("</Cells>\n<PointData>\n");
    for f in point_data {
        array(&mut s, f);
    }
    s.push_str("</PointData>\n<CellData>\n");
    for f in cell_data {
        array(&mut s, f);
    }
    s.push_str("</CellData>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n");
    s
}

/// A ParaView collection listing frame files with their times.
pub fn write_pvd(frames: &[(f64, String)]) -> String {
    let mut s = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\">\n<Collection>\n",
    );
    for (t, file) in frames {
        let _ = writeln!(
            s,
            "<DataSet timestep=\"{t:?}\" part=\"0\" file=\"{file}\"/>"
        );
    }
    s.push_str("</Collection>\n</VTKFile>\n");
    s
}
