// pb4u_cpp's skeletons, animations, skinned bodies and body motions.
#include <pybind11/eigen.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include "arrays.hpp"
#include "pb4u/error.hpp"
#include "pb4u/motion.hpp"
#include "pb4u/skeleton.hpp"

namespace pb4u::py_bind {
namespace {

MatX3 positions_at(const BodyMotion& motion, double t) {
    MatX3 out(motion.num_vertices(), 3);
    motion.positions(t, out);
    return out;
}

}  // namespace

void bind_motion(py::module_& m) {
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
}

}  // namespace pb4u::py_bind
