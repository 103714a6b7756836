#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include "arrays.hpp"
#include "pb4u/mesh.hpp"
#include "pb4u/topology.hpp"

namespace pb4u::py_bind {

void bind_topology(py::module_& m) {
    const auto ro = py::return_value_policy::reference_internal;
#define PB4U_ARRAY(cls, field, doc) \
    def_property_readonly(#field, [](const cls& s) -> const auto& { return s.field; }, ro, doc)

    py::class_<Topology>(m, "Topology", "Connectivity of a triangle mesh, computed once.")
        .def_readonly("num_vertices", &Topology::num_vertices)
        .PB4U_ARRAY(Topology, faces, "(F, 3) triangles")
        .PB4U_ARRAY(Topology, edges, "(E, 2) unique undirected edges, lower index first")
        .PB4U_ARRAY(Topology, edge_face_count, "(E,) triangles sharing each edge")
        .PB4U_ARRAY(Topology, receiver_offsets, "(V+1,) CSR offsets of the directed edges grouped by receiver")
        .PB4U_ARRAY(Topology, senders, "(2E,) sender of each directed edge")
        .PB4U_ARRAY(Topology, receivers, "(2E,) receiver of each directed edge")
        .PB4U_ARRAY(Topology, directed_edge, "(2E,) undirected edge id of each directed edge")
        .PB4U_ARRAY(Topology, hinges, "(H, 4) v0, v1 shared edge (as in face f0), v2 opposite in f0, v3 in f1")
        .PB4U_ARRAY(Topology, hinge_faces, "(H, 2) the two faces of each hinge")
        .PB4U_ARRAY(Topology, hinge_edge, "(H,) undirected edge id of each hinge")
        .def_readonly("boundary_loops", &Topology::boundary_loops)
        .def_readonly("non_manifold_edges", &Topology::non_manifold_edges)
        .def_readonly("inconsistent_winding_edges", &Topology::inconsistent_winding_edges)
        .def_readonly("isolated_vertices", &Topology::isolated_vertices)
        .def_property_readonly("num_edges", &Topology::num_edges)
        .def_property_readonly("num_faces", &Topology::num_faces)
        .def_property_readonly("num_hinges", &Topology::num_hinges);

    py::class_<RestGeometry>(m, "RestGeometry", "Rest-state lengths, areas, masses and normals.")
        .PB4U_ARRAY(RestGeometry, edge_lengths, "(E,) metres")
        .PB4U_ARRAY(RestGeometry, face_areas, "(F,) square metres")
        .PB4U_ARRAY(RestGeometry, vertex_masses, "(V,) kg, lumped")
        .PB4U_ARRAY(RestGeometry, vertex_normals, "(V, 3) area-weighted unit normals")
        .PB4U_ARRAY(RestGeometry, vertex_edge_lengths, "(V,) mean incident rest edge length, metres")
        .def_readonly("mean_edge_length", &RestGeometry::mean_edge_length)
        .def_readonly("total_area", &RestGeometry::total_area)
        .def_readonly("degenerate_faces", &RestGeometry::degenerate_faces);
#undef PB4U_ARRAY

    m.def(
        "build_topology",
        [](const Mesh& mesh) { return build_topology(mesh.num_vertices(), mesh.faces); }, py::arg("mesh"),
        "Builds the topology of a mesh.");
    m.def(
        "build_topology",
        [](Index num_vertices, const py::object& faces) {
            const IndexArray f = index_matrix(faces, "faces", 3);
            return build_topology(num_vertices, as_triangles(f));
        },
        py::arg("num_vertices"), py::arg("faces"), "Builds the topology of (F, 3) faces over num_vertices vertices.");
    m.def(
        "rest_geometry",
        [](const py::object& rest, const Topology& topology, double area_density) {
            const FloatArray v = float_matrix(rest, "rest", 3);
            return rest_geometry(as_points(v), topology, area_density);
        },
        py::arg("rest"), py::arg("topology"), py::arg("area_density") = 0.20022,
        "Rest geometry of (V, 3) positions; area_density in kg/m² (default: the SNUG/HOOD cotton).");
    m.def(
        "vertex_normals",
        [](const py::object& positions, const py::object& faces) {
            const MeshArgs mesh(positions, faces, "positions");
            return vertex_normals(mesh.points(), mesh.triangles());
        },
        py::arg("positions"), py::arg("faces"), "(V, 3) area-weighted unit vertex normals.");
}

}  // namespace pb4u::py_bind
