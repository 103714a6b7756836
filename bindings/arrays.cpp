#include "arrays.hpp"

#include <sstream>

namespace pb4u::py_bind {
namespace {

std::string shape_of(const py::array& a) {
    std::ostringstream out;
    out << '(';
    for (py::ssize_t d = 0; d < a.ndim(); ++d) out << (d ? ", " : "") << a.shape(d);
    out << (a.ndim() == 1 ? ",)" : ")");
    return out.str();
}

py::array checked(const py::handle& obj, const char* name, py::ssize_t cols, const char* kinds,
                  const char* expected) {
    py::array a = py::array::ensure(obj);
    if (!a) throw py::value_error(std::string(name) + " must be a numpy array (or convertible to one).");
    const char kind = a.dtype().kind();
    if (std::string(kinds).find(kind) == std::string::npos) {
        throw py::value_error(std::string(name) + " must hold " + expected + ", not dtype " +
                              std::string(py::str(a.dtype())) + ".");
    }
    if (a.ndim() != 2 || a.shape(1) != cols) {
        throw py::value_error(std::string(name) + " must have shape (N, " + std::to_string(cols) + "); got " +
                              shape_of(a) + ".");
    }
    return a;
}

}  // namespace

MatX3d double_points(const py::handle& obj, const char* name, Index rows) {
    const std::string want = std::string(name) + " must be a real array of shape (" +
                             (rows >= 0 ? std::to_string(rows) : std::string("N")) + ", 3)";
    if (!py::isinstance<py::array>(obj)) throw py::value_error(want + ".");
    const py::array a = py::reinterpret_borrow<py::array>(obj);
    const char kind = a.dtype().kind();
    if ((kind != 'f' && kind != 'i' && kind != 'u') || a.ndim() != 2 || (rows >= 0 && a.shape(0) != rows) ||
        a.shape(1) != 3) {
        throw py::value_error(want + "; got dtype " + std::string(py::str(a.dtype())) + ", shape " + shape_of(a) + ".");
    }
    const auto d = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(a);
    return Eigen::Map<const MatX3d>(d.data(), a.shape(0), 3);
}

FloatArray float_matrix(const py::handle& obj, const char* name, py::ssize_t cols) {
    return FloatArray::ensure(checked(obj, name, cols, "fiu", "real numbers"));
}

IndexArray index_matrix(const py::handle& obj, const char* name, py::ssize_t cols) {
    return IndexArray::ensure(checked(obj, name, cols, "iu", "integers"));
}

Eigen::Map<const MatX3> as_points(const FloatArray& a) { return {a.data(), a.shape(0), 3}; }
Eigen::Map<const MatX3i> as_triangles(const IndexArray& a) { return {a.data(), a.shape(0), 3}; }

VertexContacts contacts_of(const py::dict& d, Index n) {
    VertexContacts c;
    const FloatArray point = float_matrix(d["point"], "contact point", 3);
    const FloatArray normal = float_matrix(d["normal"], "contact normal", 3);
    const auto active = py::array_t<bool, py::array::c_style | py::array::forcecast>::ensure(d["active"]);
    if (point.shape(0) != n || normal.shape(0) != n || !active || active.ndim() != 1 || active.shape(0) != n) {
        throw py::value_error("contacts need point (V, 3), normal (V, 3) and active (V,) for all " + std::to_string(n) +
                              " vertices.");
    }
    c.point = as_points(point);
    c.normal = as_points(normal);
    c.active.assign(active.data(), active.data() + n);
    if (d.contains("body_motion") && !d["body_motion"].is_none()) {
        const FloatArray motion = float_matrix(d["body_motion"], "contact body_motion", 3);
        if (motion.shape(0) != n) throw py::value_error("contact body_motion must have one row per vertex.");
        c.body_motion = as_points(motion);
    } else {
        c.body_motion = MatX3::Zero(n, 3);
    }
    return c;
}

PinInputs pins_of(const py::object& pinned, const py::object& pin_targets, Index n) {
    PinInputs p;
    if (pinned.is_none()) return p;
    const auto flags = py::array_t<bool, py::array::c_style | py::array::forcecast>::ensure(pinned);
    if (!flags || flags.ndim() != 1 || flags.shape(0) != n) {
        throw py::value_error("pinned must be a boolean array of shape (" + std::to_string(n) + ",).");
    }
    p.mask.assign(flags.data(), flags.data() + n);
    if (pin_targets.is_none()) throw py::value_error("pinned needs pin_targets (V, 3).");
    p.targets = as_points(float_matrix(pin_targets, "pin_targets", 3)).cast<double>();
    if (p.targets.rows() != n) throw py::value_error("pin_targets must have one row per vertex.");
    return p;
}

EnergyConfig energy_config(double collision_weight, double collision_epsilon, double friction) {
    EnergyConfig config;
    config.collision_weight = collision_weight;
    config.collision_epsilon = collision_epsilon;
    config.friction = friction;
    return config;
}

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

}  // namespace pb4u::py_bind
