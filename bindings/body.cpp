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

std::vector<MatX3> frames_from(const py::object& obj, const char* name) {
    const auto a = py::array_t<Scalar, py::array::c_style | py::array::forcecast>::ensure(obj);
    if (!a || a.ndim() != 3 || a.shape(2) != 3) {
        throw py::value_error(std::string(name) + " must be an array of shape (frames, V, 3).");
    }
    std::vector<MatX3> frames(static_cast<size_t>(a.shape(0)));
    for (py::ssize_t f = 0; f < a.shape(0); ++f) {
        frames[static_cast<size_t>(f)] = Eigen::Map<const MatX3>(a.data(f, 0, 0), a.shape(1), 3);
    }
    return frames;
}

py::array_t<Scalar> frames_to(const std::vector<MatX3>& frames) {
    const py::ssize_t n = static_cast<py::ssize_t>(frames.size());
    const py::ssize_t v = n ? static_cast<py::ssize_t>(frames[0].rows()) : 0;
    py::array_t<Scalar> out({n, v, py::ssize_t(3)});
    for (py::ssize_t f = 0; f < n; ++f) {
        std::copy(frames[static_cast<size_t>(f)].data(), frames[static_cast<size_t>(f)].data() + 3 * v,
                  out.mutable_data(f, 0, 0));
    }
    return out;
}

MatX3 positions_at(const BodyMotion& motion, double t) {
    MatX3 out(motion.num_vertices(), 3);
    motion.positions(t, out);
    return out;
}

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
        .def("first_entry", [](const SweptBody& s, const std::array<double, 3>& p0, const std::array<double, 3>& p1) {
            const SweptHit h = s.first_entry(Vec3d(p0[0], p0[1], p0[2]), Vec3d(p1[0], p1[1], p1[2]));
            return py::make_tuple(h.face, h.time,
                                  std::array<double, 3>{h.barycentric[0], h.barycentric[1], h.barycentric[2]});
        }, py::arg("p0"), py::arg("p1"),
           "(face, time, barycentric) where the path p0 → p1 first enters the body; face -1: it does not.")
        .def("filter", [](SweptBody& s, const py::object& from, const py::object& to, double margin, int passes) {
            const MatX3d x0 = double_points(from, "x0");
            MatX3d x1 = double_points(to, "x1", x0.rows());
            const StepFilterReport r = s.filter(x0, x1, margin, passes);
            return py::make_tuple(x1, py::dict(py::arg("corrected") = r.corrected, py::arg("unresolved") = r.unresolved,
                                               py::arg("largest_correction") = r.largest_correction));
        }, py::arg("x0"), py::arg("x1"), py::arg("margin") = 1e-3, py::arg("passes") = 4,
           "The step filter on (N×3) paths x0 → x1: returns (x1 corrected, report).")
        .def_property_readonly("num_faces", &SweptBody::num_faces);

    py::class_<BodyQuery>(m, "BodyQuery", "Exact nearest points on a (moving) body surface, signed distances.")
        .def(py::init([](const py::object& vertices, const py::object& faces) {
                 const MeshArgs mesh(vertices, faces);
                 return BodyQuery(mesh.points(), mesh.triangles());
             }),
             py::arg("vertices"), py::arg("faces"))
        .def("update", [](BodyQuery& q, const py::object& vertices) {
            const FloatArray v = float_matrix(vertices, "vertices", 3);
            q.update(as_points(v));
        }, py::arg("vertices"), "Moves the body (same topology) and refits the BVH.")
        .def("closest", [](const BodyQuery& q, const py::object& points, Scalar radius) {
            const FloatArray p = float_matrix(points, "points", 3);
            std::vector<SurfacePoint> out;
            {
                py::gil_scoped_release release;
                q.closest(as_points(p), radius, out);
            }
            return surface_points(out);
        }, py::arg("points"), py::arg("radius") = std::numeric_limits<Scalar>::infinity(),
           "Nearest surface points within radius: dict of face (-1: none), point, barycentric, normal, distance "
           "(signed, negative inside).")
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
    m.def("push_out", [](const BodyQuery& q, const py::object& points, Scalar margin) {
        const FloatArray p = float_matrix(points, "points", 3);
        MatX3 moved = as_points(p);
        const PenetrationReport r = push_out(q, moved, margin);
        return py::make_tuple(moved, penetration_dict(r));
    }, py::arg("body"), py::arg("points"), py::arg("margin") = 2e-3f,
       "Returns (moved points, report): points inside the body moved onto its surface plus margin.");

    py::class_<Animation>(m, "Animation", "A keyframed animation of a skeleton.")
        .def_readonly("name", &Animation::name)
        .def_readonly("duration", &Animation::duration)
        .def("track", [](const Animation& a, Index joint) {
            if (joint < 0 || static_cast<size_t>(joint) >= a.tracks.size()) {
                throw py::index_error("joint " + std::to_string(joint) + " is out of range");
            }
            const JointTrack& t = a.tracks[static_cast<size_t>(joint)];
            MatX3 translations(static_cast<Eigen::Index>(t.translations.size()), 3);
            for (size_t k = 0; k < t.translations.size(); ++k) translations.row(static_cast<Eigen::Index>(k)) = t.translations[k].transpose();
            RowMat<Scalar, 4> rotations(static_cast<Eigen::Index>(t.rotations.size()), 4);  // x, y, z, w
            for (size_t k = 0; k < t.rotations.size(); ++k) rotations.row(static_cast<Eigen::Index>(k)) = t.rotations[k].coeffs().transpose();
            py::dict d;
            d["translation_times"] = t.translation_times;
            d["translations"] = translations;
            d["rotation_times"] = t.rotation_times;
            d["rotations"] = rotations;
            return d;
        }, py::arg("joint"), "Keyframes of one joint: times, translations (K, 3), rotations (K, 4) as x, y, z, w.");

    py::class_<SkinnedBody, std::shared_ptr<SkinnedBody>>(m, "SkinnedBody", "A body with skeleton, skin and animations.")
        .def_readonly("mesh", &SkinnedBody::mesh)
        .def_property_readonly("bind_vertices", [](const SkinnedBody& b) -> const MatX3& { return b.bind_vertices; },
                               py::return_value_policy::reference_internal)
        .def_property_readonly("joint_names", [](const SkinnedBody& b) { return b.skeleton.names; })
        .def_property_readonly("joint_parents", [](const SkinnedBody& b) { return b.skeleton.parents; })
        .def_property_readonly("weight_joints", [](const SkinnedBody& b) -> const RowMat<Index, 4>& { return b.weights.joints; },
                               py::return_value_policy::reference_internal)
        .def_property_readonly("weights", [](const SkinnedBody& b) -> const RowMat<Scalar, 4>& { return b.weights.weights; },
                               py::return_value_policy::reference_internal)
        .def_readonly("animations", &SkinnedBody::animations)
        .def("rest_positions", [](const SkinnedBody& b) { return b.pose(b.skeleton.rest_local); },
             "(V, 3) positions of the rest pose, through the skin.");

    m.def("load_skinned_body", [](const std::filesystem::path& path, double scale, const std::string& up) {
        LoadOptions options;
        options.scale = scale;
        options.up = up == "z" ? UpAxis::Z : UpAxis::Y;
        return std::make_shared<SkinnedBody>(load_skinned_body(path, options));
    }, py::arg("path"), py::kw_only(), py::arg("scale") = 1.0, py::arg("up") = "y",
       "Loads a body with its skeleton, skin and animations (glTF/GLB, FBX, COLLADA).");

    m.def("random_motion_params", [](const std::string& kind, std::uint64_t seed) {
        const MotionParams p = random_motion_params(parse_motion(kind), seed);
        py::dict d;
        d["kind"] = kind;
        d["duration"] = p.duration;
        d["period"] = p.period;
        d["amplitude"] = p.amplitude;
        d["raise_angle"] = p.raise_angle;
        d["turns_per_second"] = p.turns_per_second;
        d["jump_height"] = p.jump_height;
        d["ramp"] = p.ramp;
        return d;
    }, py::arg("kind"), py::arg("seed"), "Parameters of a procedural motion drawn from `seed`.");
    m.def("procedural_motion", [](const SkinnedBody& body, const py::dict& params) {
        MotionParams p;
        p.kind = parse_motion(params["kind"].cast<std::string>());
        const auto get = [&](const char* key, double& value) {
            if (params.contains(key)) value = params[key].cast<double>();
        };
        get("duration", p.duration);
        get("period", p.period);
        get("amplitude", p.amplitude);
        get("raise_angle", p.raise_angle);
        get("turns_per_second", p.turns_per_second);
        get("jump_height", p.jump_height);
        get("ramp", p.ramp);
        return procedural_motion(body.skeleton, p);
    }, py::arg("body"), py::arg("params"), "A procedural animation of a mannequin-named skeleton.");

    m.def("skinning_matrices", [](const SkinnedBody& body, const Animation& animation, const std::vector<double>& times) {
        const auto joints = static_cast<py::ssize_t>(body.skeleton.names.size());
        py::array_t<Scalar> out({static_cast<py::ssize_t>(times.size()), joints, py::ssize_t(3), py::ssize_t(4)});
        for (size_t k = 0; k < times.size(); ++k) {
            const auto world = body.skeleton.world(animation.sample(body.skeleton, times[k]));
            for (py::ssize_t j = 0; j < joints; ++j) {
                const Eigen::Matrix<Scalar, 4, 4> mj =
                    (world[static_cast<size_t>(j)] * body.skeleton.inverse_bind[static_cast<size_t>(j)]).matrix();
                for (int r = 0; r < 3; ++r)
                    for (int c = 0; c < 4; ++c) *out.mutable_data(static_cast<py::ssize_t>(k), j, r, c) = mj(r, c);
            }
        }
        return out;
    }, py::arg("body"), py::arg("animation"), py::arg("times"),
       "(T, J, 3, 4) linear-blend skinning matrices world·inverse_bind of each joint at each time: the body at "
       "time t is sum_k weights[:, k] * M[t, weight_joints[:, k]] @ [bind_vertices, 1].");

    py::class_<BodyMotion>(m, "BodyMotion", "Where the body is at any time (seconds).")
        .def_property_readonly("num_vertices", &BodyMotion::num_vertices)
        .def_property_readonly("duration", &BodyMotion::duration)
        .def_property_readonly("is_static", &BodyMotion::is_static)
        .def("positions", &positions_at, py::arg("t"), "(V, 3) body positions at time t.")
        .def("velocities", &BodyMotion::velocities, py::arg("t"), py::arg("dt"), "(V, 3) velocities in m/s at t.");
    py::class_<StaticMotion, BodyMotion>(m, "StaticMotion")
        .def(py::init([](const py::object& vertices) {
            const FloatArray v = float_matrix(vertices, "vertices", 3);
            return StaticMotion(as_points(v));
        }), py::arg("vertices"));
    py::class_<SequenceMotion, BodyMotion>(m, "SequenceMotion")
        .def(py::init([](const py::object& frames, double fps, bool loop) {
            return SequenceMotion(frames_from(frames, "frames"), fps, loop);
        }), py::arg("frames"), py::arg("fps"), py::arg("loop") = false);
    py::class_<SkeletalMotion, BodyMotion>(m, "SkeletalMotion")
        .def(py::init<std::shared_ptr<const SkinnedBody>, Animation, bool>(), py::arg("body"), py::arg("animation"),
             py::arg("loop") = false);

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
