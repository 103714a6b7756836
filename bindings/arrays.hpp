#pragma once
// numpy <-> Eigen conversion with argument checks that raise ValueError naming the argument.
#include <cstdint>
#include <string>
#include <vector>

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include "pb4u/energy.hpp"
#include "pb4u/types.hpp"

namespace pb4u::py_bind {

namespace py = pybind11;

/// float32 C-contiguous (N×cols) array: returned without a copy when the input already is one.
using FloatArray = py::array_t<Scalar, py::array::c_style | py::array::forcecast>;
using IndexArray = py::array_t<Index, py::array::c_style | py::array::forcecast>;

/// Checks that `obj` is a real-valued (N×cols) array and returns it as float32.
FloatArray float_matrix(const py::handle& obj, const char* name, py::ssize_t cols);
/// Checks that `obj` is an integer (N×cols) array and returns it as int32.
IndexArray index_matrix(const py::handle& obj, const char* name, py::ssize_t cols);

/// A real (rows×3) array of any numeric type as double positions (rows < 0: any number of rows);
/// ValueError naming it and its shape otherwise.
MatX3d double_points(const py::handle& obj, const char* name, Index rows = -1);

/// Read-only Eigen views of checked arrays.
Eigen::Map<const MatX3> as_points(const FloatArray& a);
Eigen::Map<const MatX3i> as_triangles(const IndexArray& a);

/// A mesh given as two arrays, (V×3) vertices and (F×3) faces: checked (ValueError naming the bad
/// one), converted to float32 / int32 where needed, and viewed without copies.
struct MeshArgs {
    FloatArray vertices;
    IndexArray faces;
    MeshArgs(const py::handle& v, const py::handle& f, const char* v_name = "vertices", const char* f_name = "faces")
        : vertices(float_matrix(v, v_name, 3)), faces(index_matrix(f, f_name, 3)) {}
    Eigen::Map<const MatX3> points() const { return as_points(vertices); }
    Eigen::Map<const MatX3i> triangles() const { return as_triangles(faces); }
};

/// Body contacts from a dict of point (V, 3), normal (V, 3), active (V,) and optional body_motion
/// (V, 3; zero when absent), as Energy.terms, Newton and BlockDescent take them.
VertexContacts contacts_of(const py::dict& d, Index n);

/// A pin mask (V,) and its targets (V, 3) from Python (None: no pins; empty mask).
struct PinInputs {
    std::vector<std::uint8_t> mask;
    MatX3d targets;
    const MatX3d* targets_or_null() const { return mask.empty() ? nullptr : &targets; }
};
PinInputs pins_of(const py::object& pinned, const py::object& pin_targets, Index n);

/// The energy's collision and friction settings from the keyword arguments.
EnergyConfig energy_config(double collision_weight, double collision_epsilon, double friction);

/// Frames (F×V×3) from a numpy array, and back (ValueError naming it for another shape).
std::vector<MatX3> frames_from(const py::object& obj, const char* name);
py::array_t<Scalar> frames_to(const std::vector<MatX3>& frames);

void bind_mesh(py::module_& m);
void bind_topology(py::module_& m);
void bind_body(py::module_& m);
void bind_motion(py::module_& m);
void bind_scene(py::module_& m);
void bind_run(py::module_& m);
void bind_weights(py::module_& m);
void bind_energy(py::module_& m);
void bind_newton(py::module_& m);
void bind_simulator(py::module_& m);
void bind_block_descent(py::module_& m);

}  // namespace pb4u::py_bind
