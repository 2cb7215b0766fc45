#!/usr/bin/env python3
"""Writes the broken-mesh corpus used by tests/bad_input.rs, and EXPECTED.tsv: for each file,
a fragment its one-line error must contain (the location, then what is wrong)."""
import struct, os

here = os.path.dirname(os.path.abspath(__file__))
expected = []

def put(name, data, want):
    mode = 'wb' if isinstance(data, bytes) else 'w'
    with open(os.path.join(here, name), mode) as f:
        f.write(data)
    expected.append((name, want))

V = "Vertices\n4\n0 0 0 0\n1 0 0 0\n0 1 0 0\n0 0 1 0\n"
H = "MeshVersionFormatted 2\nDimension 3\n"
T = "Tetrahedra\n1\n1 2 3 4 0\n"
put("medit_empty.mesh", "", "MeshVersionFormatted` is missing")
put("medit_no_header.mesh", V + T + "End\n", "line 1: not a MEDIT file")
put("medit_dim2.mesh", "MeshVersionFormatted 2\nDimension 2\n" + V + T, "line 2: only 3D meshes")
put("medit_truncated_vertices.mesh", H + "Vertices\n4\n0 0 0 0\n1 0 0 0\n0 1", "line 7: file ended while reading vertex 3")
put("medit_bad_number.mesh", H + "Vertices\n4\n0 0 0 0\n1 x 0 0\n0 1 0 0\n0 0 1 0\n" + T, "line 6: expected a number, found `x`")
put("medit_nan.mesh", H + "Vertices\n4\n0 0 0 0\n1 0 nan 0\n0 1 0 0\n0 0 1 0\n" + T, "line 6: non-finite number `nan`")
put("medit_inf.mesh", H + "Vertices\n4\n0 0 0 0\n1 0 0 0\n0 1 inf 0\n0 0 1 0\n" + T, "line 7: non-finite number `inf`")
put("medit_index_zero.mesh", H + V + "Tetrahedra\n1\n0 2 3 4 0\n", "line 11: tetrahedron 1: vertex index 0 out of range")
put("medit_index_too_big.mesh", H + V + "Tetrahedra\n1\n1 2 3 9 0\n", "line 11: tetrahedron 1 references vertex 9")
put("medit_repeated_index.mesh", H + V + "Tetrahedra\n1\n1 2 2 4 0\n", "(line 11) repeats vertex")
put("medit_inverted.mesh", H + V + "Tetrahedra\n1\n1 3 2 4 0\n", "(line 11); pass --reorient")
put("medit_zero_volume.mesh", H + "Vertices\n4\n0 0 0 0\n1 0 0 0\n0 1 0 0\n1 1 0 0\n" + T, "(line 11) [0, 1, 2, 3] has zero volume")
put("medit_unknown_keyword.mesh", H + V + "Tetrahedrons\n1\n1 2 3 4 0\n", "line 9: unknown keyword `Tetrahedrons`")
put("medit_no_tets.mesh", H + V + "End\n", "no `Tetrahedra` section")
put("medit_negative_count.mesh", H + "Vertices\n-4\n", "line 4: expected a non-negative integer for the vertex count")
put("medit_binary_garbage.mesh", bytes(range(256)) * 4, "not a text file")
put("medit_two_vertex_sections.mesh", H + V + V + T, "line 9: a second `Vertices` section")
put("medit_only_tets_empty.mesh", H + "Vertices\n0\nTetrahedra\n0\nEnd\n", "no tetrahedra")

G = "$MeshFormat\n2.2 0 8\n$EndMeshFormat\n"
N = "$Nodes\n4\n1 0 0 0\n2 1 0 0\n3 0 1 0\n4 0 0 1\n$EndNodes\n"
E = "$Elements\n1\n1 4 2 0 1 1 2 3 4\n$EndElements\n"
put("gmsh_empty.msh", "", "end of file")
put("gmsh_not_gmsh.msh", "hello\n", "line 1: not a Gmsh file")
put("gmsh_version3.msh", "$MeshFormat\n3.0 0 8\n$EndMeshFormat\n" + N + E, "unsupported Gmsh version 3.0")
put("gmsh_elements_first.msh", G + E + N, "line 4: `$Elements` comes before `$Nodes`")
put("gmsh_short_node_count.msh", G + "$Nodes\n5\n1 0 0 0\n2 1 0 0\n3 0 1 0\n4 0 0 1\n$EndNodes\n" + E, "line 10: a node needs `tag x y z`")
put("gmsh_long_node_count.msh", G + "$Nodes\n3\n1 0 0 0\n2 1 0 0\n3 0 1 0\n4 0 0 1\n$EndNodes\n" + E, "line 9: expected `$EndNodes`, found `4 0 0 1` (wrong count?)")
put("gmsh_unknown_node.msh", G + N + "$Elements\n1\n1 4 2 0 1 1 2 3 7\n$EndElements\n", "line 13: element references unknown node 7")
put("gmsh_bad_element_arity.msh", G + N + "$Elements\n1\n1 4 2 0 1 1 2 3\n$EndElements\n", "line 13: element 1 of type 4 with 2 tags needs 9 numbers")
put("gmsh_unknown_type.msh", G + N + "$Elements\n1\n1 99 0 1 2\n$EndElements\n", "line 13: unknown element type 99")
put("gmsh_nan_node.msh", G + "$Nodes\n4\n1 0 0 0\n2 1 NaN 0\n3 0 1 0\n4 0 0 1\n$EndNodes\n" + E, "line 7: node 2: non-finite number")
put("gmsh_unclosed_section.msh", G + "$PhysicalNames\n1\n3 1 \"body\"\n", "never closed by `$EndPhysicalNames`")
put("gmsh_inverted.msh", G + N + "$Elements\n1\n1 4 2 0 1 1 3 2 4\n$EndElements\n", "(line 13); pass --reorient")
put("gmsh_duplicate_tag.msh", G + "$Nodes\n4\n1 0 0 0\n1 1 0 0\n3 0 1 0\n4 0 0 1\n$EndNodes\n" + E, "node tag 1 appears twice")

def binary_msh(nodes, tets, count_nodes=None, count_elems=None, cut=None, marker=1):
    b = b"$MeshFormat\n2.2 1 8\n" + struct.pack('<i', marker) + b"\n$EndMeshFormat\n$Nodes\n"
    b += b"%d\n" % (len(nodes) if count_nodes is None else count_nodes)
    for i, p in enumerate(nodes):
        b += struct.pack('<iddd', i + 1, *p)
    b += b"\n$EndNodes\n$Elements\n%d\n" % (len(tets) if count_elems is None else count_elems)
    b += struct.pack('<iii', 4, len(tets), 0)
    for i, t in enumerate(tets):
        b += struct.pack('<iiiii', i + 1, *t)
    b += b"\n$EndElements\n"
    return b[:cut] if cut else b

nodes = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)]
good = binary_msh(nodes, [(1, 2, 3, 4)])
put("gmsh_bin_truncated_nodes.msh", good[:70], "byte 69: file ended inside binary node z")
put("gmsh_bin_bad_marker.msh", binary_msh(nodes, [(1, 2, 3, 4)], marker=7), "byte 20: bad endianness marker 7")
put("gmsh_bin_wrong_node_count.msh", binary_msh(nodes, [(1, 2, 3, 4)], count_nodes=3), "byte 133: expected `$EndNodes` after the binary data")
put("gmsh_bin_bad_node_ref.msh", binary_msh(nodes, [(1, 2, 3, 40)]), "byte 196: element references unknown node 40")
put("gmsh_bin_nan.msh", binary_msh([(0, 0, 0), (1, float('nan'), 0), (0, 1, 0), (0, 0, 1)], [(1, 2, 3, 4)]), "byte 77: node 2 has a non-finite coordinate")
put("gmsh_bin_block_overflow.msh", binary_msh(nodes, [(1, 2, 3, 4)], count_elems=0) , "byte 184: expected `$EndElements` after the binary data")

G41 = "$MeshFormat\n4.1 0 8\n$EndMeshFormat\n"
put("gmsh41_short_block.msh", G41 + "$Nodes\n1 4 1 4\n3 1 0 4\n1\n2\n3\n4\n0 0 0\n1 0 0\n0 1 0\n$EndNodes\n", "line 14: expected `x y z`, found `$EndNodes`")
put("gmsh41_count_mismatch.msh", G41 + "$Nodes\n1 5 1 5\n3 1 0 4\n1\n2\n3\n4\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n$EndNodes\n", "`$Nodes` announced 5 nodes, blocks hold 4")
put("gmsh41_parametric.msh", G41 + "$Nodes\n1 4 1 4\n3 1 1 4\n", "line 6: parametric nodes are not supported")

NODE = "4 3 0 0\n1 0 0 0\n2 1 0 0\n3 0 1 0\n4 0 0 1\n"
put("tetgen_bad_dim.node", "4 2 0 0\n", "line 1: dimension must be 3")
put("tetgen_bad_dim.ele", "1 4 0\n1 1 2 3 4\n", "unused")
put("tetgen_out_of_order.node", "4 3 0 0\n1 0 0 0\n3 1 0 0\n2 0 1 0\n4 0 0 1\n", "line 3: point index 3 out of sequence")
put("tetgen_out_of_order.ele", "1 4 0\n1 1 2 3 4\n", "unused")
put("tetgen_bad_ref.node", NODE, "unused")
put("tetgen_bad_ref.ele", "1 4 0\n1 1 2 3 5\n", "line 2: tetrahedron 1 references point 5")
put("tetgen_extra_data.node", NODE, "unused")
put("tetgen_extra_data.ele", "1 4 0\n1 1 2 3 4\n2 1 2 3 4\n", "line 3: unexpected `2` after the 1 tetrahedra")
put("tetgen_missing_ele.node", NODE, "No such file")

with open(os.path.join(here, "EXPECTED.tsv"), "w") as f:
    f.write("# file\tfragment of the expected one-line error (files marked `unused` are read as the partner of a .node)\n")
    for name, want in expected:
        if want != "unused":
            f.write(f"{name}\t{want}\n")
print(len([e for e in expected if e[1] != 'unused']), "broken inputs")
