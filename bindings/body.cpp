#include <pybind11/eigen.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include "arrays.hpp"
#include "pb4u/body_query.hpp"
#include "pb4u/error.hpp"
#include "pb4u/motion.hpp"
#include "pb4u/skeleton.hpp"
#include "pb4u/swept_body.hpp"

namespace pb4u::py_bind {

namespace {

py::dict surface_points(const std::vector<SurfacePoint>& points) {
    const auto n = static_cast<Eigen::Index>(points.size());
    VecXi face(n);
    MatX3 point(n, 3), bary(n, 3), normal(n, 3);
    VecX distance(n);
    for (Eigen::Index i = 0; i < n; ++i) {
        const SurfacePoint& s = points[static_cast<size_t>(i)];
        face[i] = s.face;
        point.row(i) = s.point.transpose();
        bary.row(i) = s.barycentric.transpose();
        normal.row(i) = s.normal.transpose();
        distance[i] = s.distance;
    }
    py::dict out;
    out["face"] = face;
    out["point"] = point;
    out["barycentric"] = bary;
    out["normal"] = normal;
    out["distance"] = distance;
    return out;
}

py::dict penetration_dict(const PenetrationReport& r) {
    py::dict out;
    out["count"] = r.count;
    out["max_depth"] = r.max_depth;
    out["vertices"] = r.vertices;
    return out;
}

py::dict push_out_dict(const PushOutReport& r) {
    py::dict out = penetration_dict(r);
    out["iterations"] = r.iterations;
    out["converged"] = r.converged;
    out["max_stretch"] = r.max_stretch;
    out["naive_stretch"] = r.naive_stretch;
    return out;
}

using Point = std::array<double, 3>;

Vec3d vec(const Point& p) { return Vec3d(p[0], p[1], p[2]); }

/// (face, time, barycentric) of a swept hit; face -1 where there is none.
py::tuple hit_tuple(const SweptHit& h) {
    return py::make_tuple(h.face, h.time, Point{h.barycentric[0], h.barycentric[1], h.barycentric[2]});
}

}  // namespace

void bind_body(py::module_& m) {
    py::class_<SweptBody>(m, "SweptBody",
                          "A body moving linearly over a step: continuous collision of garment vertices against its\n"
                          "moving triangles, and the step filter (pb4u::SweptBody). SweptBody(faces, num_vertices).")
        .def(py::init([](const py::object& faces, Index num_vertices) {
                 const IndexArray f = index_matrix(faces, "faces", 3);
                 return SweptBody(as_triangles(f), num_vertices);
             }),
             py::arg("faces"), py::arg("num_vertices"))
        .def("set_motion", [](SweptBody& s, const py::object& from, const py::object& to) {
            const FloatArray a = float_matrix(from, "from", 3), b = float_matrix(to, "to", 3);
            s.set_motion(as_points(a), as_points(b));
        }, py::arg("from"), py::arg("to"), "The body's (V×3) positions at the step's start and end.")
        .def("first_entry", [](const SweptBody& s, const Point& p0, const Point& p1) {
            return hit_tuple(s.first_entry(vec(p0), vec(p1)));
        }, py::arg("p0"), py::arg("p1"),
           "(face, time, barycentric) where the path p0 → p1 first enters the body; face -1: it does not.")
        .def("last_exit", [](const SweptBody& s, const Point& p0, const Point& p1) {
            return hit_tuple(s.last_exit(vec(p0), vec(p1)));
        }, py::arg("p0"), py::arg("p1"),
           "(face, time, barycentric) where the path p0 → p1 last leaves the body; face -1: it does not.")
        .def("filter", [](SweptBody& s, const py::object& from, const py::object& to, double margin, int passes,
                          double graze) {
            const MatX3d x0 = double_points(from, "x0");
            MatX3d x1 = double_points(to, "x1", static_cast<Index>(x0.rows()));
            const StepFilterReport r = s.filter(x0, x1, margin, passes, {}, graze);
            return py::make_tuple(x1, py::dict(py::arg("corrected") = r.corrected, py::arg("unresolved") = r.unresolved,
                                               py::arg("largest_correction") = r.largest_correction));
        }, py::arg("x0"), py::arg("x1"), py::arg("margin") = 1e-3, py::arg("passes") = 4,
           py::arg("graze") = 0.0,
           "The step filter on (N×3) paths x0 → x1: returns (x1 corrected, report). A path that comes out of the "
           "body again after cutting at most graze metres into it (a slide over a bump) is left as it is; 0 "
           "corrects every entry.")
        .def_property_readonly("num_faces", &SweptBody::num_faces);

    py::class_<BodyQuery>(m, "BodyQuery", "Exact nearest points on a (moving) body surface, signed distances.")
        .def(py::init([](const py::object& vertices, const py::object& faces) {
                 const MeshArgs mesh(vertices, faces);
                 return BodyQuery(mesh.points(), mesh.triangles());
             }),
             py::arg("vertices"), py::arg("faces"))
        .def_property_readonly("inside_out", &BodyQuery::inside_out,
                               "True when the body's faces wind inward; its normals were turned outward.")
        .def("update", [](BodyQuery& q, const py::object& vertices) {
            const FloatArray v = float_matrix(vertices, "vertices", 3);
            q.update(as_points(v));
        }, py::arg("vertices"), "Moves the body (same topology) and refits the BVH.")
        .def("closest", [](const BodyQuery& q, const py::object& points, Scalar radius, const py::object& hint) {
            const FloatArray p = float_matrix(points, "points", 3);
            std::vector<SurfacePoint> out;
            if (hint.is_none()) {
                py::gil_scoped_release release;
                q.closest(as_points(p), radius, out);
            } else {
                const auto faces = py::array_t<Index, py::array::c_style | py::array::forcecast>::ensure(hint);
                if (!faces || faces.ndim() != 1 || faces.shape(0) != p.shape(0)) {
                    throw py::value_error("hint must be an integer array of shape (" + std::to_string(p.shape(0)) +
                                          ",): a body face per point, -1 for none.");
                }
                out.resize(static_cast<size_t>(p.shape(0)));
                for (py::ssize_t i = 0; i < p.shape(0); ++i) out[static_cast<size_t>(i)].face = faces.data()[i];
                py::gil_scoped_release release;
                q.closest_near(as_points(p), radius, out);
            }
            return surface_points(out);
        }, py::arg("points"), py::arg("radius") = std::numeric_limits<Scalar>::infinity(), py::arg("hint") = py::none(),
           "Nearest surface points within radius: dict of face (-1: none), point, barycentric, normal, distance "
           "(signed, negative inside). hint (N, int): a body face per point to try first (-1: none), e.g. the "
           "faces of an earlier query of nearby points; it makes the query faster and leaves the answer the "
           "nearest point.")
        .def("interpolate", [](const BodyQuery& q, const py::object& per_vertex, const py::object& face,
                                const py::object& barycentric) {
            const FloatArray values = float_matrix(per_vertex, "per_vertex", 3);
            const FloatArray bary = float_matrix(barycentric, "barycentric", 3);
            const auto faces = py::array_t<Index, py::array::c_style | py::array::forcecast>::ensure(face);
            if (!faces || faces.ndim() != 1 || faces.shape(0) != bary.shape(0)) {
                throw py::value_error("face must be an integer array of shape (" + std::to_string(bary.shape(0)) + ",).");
            }
            py::array_t<Scalar> out({bary.shape(0), py::ssize_t(3)});
            const auto v = as_points(values);
            Scalar* o = out.mutable_data();
            for (py::ssize_t i = 0; i < bary.shape(0); ++i) {
                SurfacePoint at;
                at.face = faces.data()[i];
                PB4U_CHECK(at.face < q.num_faces(), "face ", at.face, " is not a face of the body.");
                at.barycentric = Vec3(bary.data()[3 * i], bary.data()[3 * i + 1], bary.data()[3 * i + 2]);
                const Vec3 p = q.interpolate(v, at);
                for (int c = 0; c < 3; ++c) o[3 * i + c] = p[c];
            }
            return out;
        }, py::arg("per_vertex"), py::arg("face"), py::arg("barycentric"),
           "Per-vertex body values (Vb×3) at surface points given by face (-1: none, zero) and barycentric "
           "coordinates: the engine's own interpolation.")
        .def_property_readonly("num_vertices", &BodyQuery::num_vertices)
        .def_property_readonly("num_faces", &BodyQuery::num_faces);

    m.def("find_penetrations", [](const BodyQuery& q, const py::object& points) {
        const FloatArray p = float_matrix(points, "points", 3);
        return penetration_dict(find_penetrations(q, as_points(p)));
    }, py::arg("body"), py::arg("points"), "Points inside the body: dict of count, max_depth, vertices.");
    m.def("push_out", [](const BodyQuery& q, const py::object& points, Scalar margin, const py::object& edges,
                         const py::object& rest_lengths, int max_rounds) {
        const FloatArray p = float_matrix(points, "points", 3);
        MatX3 moved = as_points(p);
        if (edges.is_none() != rest_lengths.is_none()) {
            throw py::value_error("push_out needs both edges and rest_lengths, or neither.");
        }
        if (edges.is_none()) return py::make_tuple(moved, penetration_dict(push_out(q, moved, margin)));
        const IndexArray e = index_matrix(edges, "edges", 2);
        const FloatArray l = FloatArray::ensure(rest_lengths);
        if (!l || l.ndim() != 1 || l.shape(0) != e.shape(0)) {
            throw py::value_error("rest_lengths must be a 1-D array of one length per edge (" +
                                  std::to_string(e.shape(0)) + ").");
        }
        const Eigen::Map<const MatX2i> edge_view(e.data(), e.shape(0), 2);
        const Eigen::Map<const VecX> length_view(l.data(), l.shape(0));
        const PushOutReport r = push_out(q, moved, edge_view, length_view, margin, max_rounds);
        return py::make_tuple(moved, push_out_dict(r));
    }, py::arg("body"), py::arg("points"), py::arg("margin") = 2e-3f, py::kw_only(), py::arg("edges") = py::none(),
       py::arg("rest_lengths") = py::none(), py::arg("max_rounds") = 1000,
       "Returns (moved points, report): points inside the body moved onto its surface plus margin. With "
       "edges (E×2) and their rest_lengths (E), the mesh's edges are then relaxed to at most max(rest length, "
       "given length) in rounds, pushing out again what that carries inside (pb4u_sim's start): the report "
       "adds iterations, converged, max_stretch and naive_stretch (the largest edge ratio each point moved "
       "alone would give).");
}

}  // namespace pb4u::py_bind
