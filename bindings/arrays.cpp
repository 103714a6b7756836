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

FloatArray float_matrix(const py::handle& obj, const char* name, py::ssize_t cols) {
    return FloatArray::ensure(checked(obj, name, cols, "fiu", "real numbers"));
}

IndexArray index_matrix(const py::handle& obj, const char* name, py::ssize_t cols) {
    return IndexArray::ensure(checked(obj, name, cols, "iu", "integers"));
}

Eigen::Map<const MatX3> as_points(const FloatArray& a) { return {a.data(), a.shape(0), 3}; }
Eigen::Map<const MatX3i> as_triangles(const IndexArray& a) { return {a.data(), a.shape(0), 3}; }

}  // namespace pb4u::py_bind
