#include <pybind11/eigen.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include "arrays.hpp"
#include "pb4u/motion.hpp"
#include "pb4u/error.hpp"
#include "pb4u/mesh.hpp"

namespace pb4u::py_bind {

namespace {
UpAxis parse_up(const std::string& up) {
    if (up == "y" || up == "Y") return UpAxis::Y;
    if (up == "z" || up == "Z") return UpAxis::Z;
    throw py::value_error("up must be 'y' or 'z', not '" + up + "'.");
}
}  // namespace

void bind_mesh(py::module_& m) {
    const auto ro = py::return_value_policy::reference_internal;

    py::class_<MeshReport>(m, "MeshReport", "What loading found and changed; nothing here is fatal.")
        .def_readonly("source_vertices", &MeshReport::source_vertices)
        .def_readonly("source_faces", &MeshReport::source_faces)
        .def_readonly("welded_vertices", &MeshReport::welded_vertices)
        .def_readonly("collapsed_faces", &MeshReport::collapsed_faces)
        .def_readonly("degenerate_faces", &MeshReport::degenerate_faces)
        .def_readonly("isolated_vertices", &MeshReport::isolated_vertices)
        .def("__repr__", [](const MeshReport& r) {
            return "MeshReport(source_vertices=" + std::to_string(r.source_vertices) +
                   ", source_faces=" + std::to_string(r.source_faces) +
                   ", welded_vertices=" + std::to_string(r.welded_vertices) +
                   ", collapsed_faces=" + std::to_string(r.collapsed_faces) +
                   ", degenerate_faces=" + std::to_string(r.degenerate_faces) +
                   ", isolated_vertices=" + std::to_string(r.isolated_vertices) + ")";
        });

    py::class_<Mesh>(m, "Mesh", "A triangle mesh: float32 (V, 3) vertices in metres, int32 (F, 3) faces.")
        .def_property_readonly("vertices", [](const Mesh& s) -> const MatX3& { return s.vertices; }, ro,
                               "(V, 3) float32 positions, metres, y up")
        .def_property_readonly("faces", [](const Mesh& s) -> const MatX3i& { return s.faces; }, ro,
                               "(F, 3) int32 vertex indices")
        .def_property_readonly("source_to_vertex", [](const Mesh& s) -> const VecXi& { return s.source_to_vertex; },
                               ro, "(source_vertices,) index of each file vertex after welding")
        .def_readonly("report", &Mesh::report)
        .def_readonly("source", &Mesh::source)
        .def_property_readonly("num_vertices", &Mesh::num_vertices)
        .def_property_readonly("num_faces", &Mesh::num_faces)
        .def("__repr__", [](const Mesh& s) {
            return "Mesh(vertices=" + std::to_string(s.num_vertices()) + ", faces=" + std::to_string(s.num_faces()) +
                   (s.source.empty() ? "" : ", source='" + s.source + "'") + ")";
        });

    m.def("supported_mesh_formats", &supported_mesh_formats,
          "Returns the file extensions (lower case, no dot) that load_mesh reads.");

    m.def(
        "load_mesh",
        [](const std::filesystem::path& path, double scale, const std::string& up, bool weld, double weld_tolerance) {
            LoadOptions options;
            options.scale = scale;
            options.up = parse_up(up);
            options.weld = weld;
            options.weld_tolerance = weld_tolerance;
            py::gil_scoped_release release;
            return load_mesh(path, options);
        },
        py::arg("path"), py::kw_only(), py::arg("scale") = 1.0, py::arg("up") = "y", py::arg("weld") = true,
        py::arg("weld_tolerance") = 1e-6,
        "Loads a triangle mesh (OBJ, PLY, STL, glTF/GLB, FBX, COLLADA, ...). Raises pb4u_cpp.Error with a "
        "sentence for a missing file, an unknown format or a broken mesh.");

    m.def(
        "make_mesh",
        [](const py::object& vertices, const py::object& faces) {
            const MeshArgs mesh(vertices, faces);
            return make_mesh(mesh.points(), mesh.triangles());
        },
        py::arg("vertices"), py::arg("faces"),
        "Builds a mesh from (V, 3) vertices and (F, 3) faces, checked as load_mesh checks a file.");

    m.def(
        "save_obj",
        [](const std::filesystem::path& path, const py::object& vertices, const py::object& faces) {
            const MeshArgs mesh(vertices, faces);
            save_obj(path, mesh.points(), mesh.triangles());
        },
        py::arg("path"), py::arg("vertices"), py::arg("faces"),
        "Writes a single-frame OBJ, whole or not at all.");

    // point caches and OBJ sequences, with the rest of mesh I/O
    m.def("read_pc2", [](const std::filesystem::path& path) {
        const PointCache c = read_pc2(path);
        return py::make_tuple(frames_to(c.frames), c.start_frame, c.sample_rate);
    }, py::arg("path"), "Returns (frames (F, V, 3), start_frame, sample_rate).");
    m.def("write_pc2", [](const std::filesystem::path& path, const py::object& frames, double start, double rate) {
        write_pc2(path, frames_from(frames, "frames"), start, rate);
    }, py::arg("path"), py::arg("frames"), py::arg("start_frame") = 0.0, py::arg("sample_rate") = 1.0);
    m.def("read_obj_sequence", [](const std::string& pattern) { return frames_to(read_obj_sequence(pattern)); },
          py::arg("pattern"), "Frames (F, V, 3) of an OBJ sequence (a folder, or a name with ####).");
    m.def("write_obj_sequence", [](const std::string& pattern, const py::object& frames, const py::object& faces,
                                   int first) {
        const IndexArray f = index_matrix(faces, "faces", 3);
        write_obj_sequence(pattern, frames_from(frames, "frames"), as_triangles(f), first);
    }, py::arg("pattern"), py::arg("frames"), py::arg("faces"), py::arg("first") = 0);
}

}  // namespace pb4u::py_bind
