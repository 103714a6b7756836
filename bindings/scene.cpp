#include <pybind11/eigen.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include "arrays.hpp"
#include "pb4u/material.hpp"
#include "pb4u/pins.hpp"
#include "pb4u/run_settings.hpp"

namespace pb4u::py_bind {

void bind_scene(py::module_& m) {
    py::class_<Material>(m, "Material", "Cloth material: mu, lambda (Pa), bending (N·m), density (kg/m²).")
        .def(py::init<>())
        .def_readwrite("mu", &Material::mu)
        .def_readwrite("lambda_", &Material::lambda)
        .def_readwrite("bending", &Material::bending)
        .def_readwrite("density", &Material::density)
        .def("__repr__", [](const Material& x) {
            return "Material(mu=" + std::to_string(x.mu) + ", lambda_=" + std::to_string(x.lambda) +
                   ", bending=" + std::to_string(x.bending) + ", density=" + std::to_string(x.density) + ")";
        });
    m.def("material_presets", &material_presets);
    m.def("parse_material", &parse_material, py::arg("text"),
          "A preset name or explicit values 'mu=...,lambda=...,bending=...,density=...'.");

    py::enum_<PinFollow>(m, "PinFollow").value("SPACE", PinFollow::Space).value("BODY", PinFollow::Body);
    py::class_<PinSpec>(m, "PinSpec", "Pinned vertices: exactly one of indices, box (min, max) or loop.")
        .def(py::init<>())
        .def_readwrite("indices", &PinSpec::indices)
        .def_readwrite("box", &PinSpec::box)
        .def_readwrite("loop", &PinSpec::loop, "highest, lowest or a loop index")
        .def_readwrite("follow", &PinSpec::follow);
    m.def("pins_in_box", [](const py::object& positions, const Vec3& lo, const Vec3& hi) {
        const FloatArray p = float_matrix(positions, "positions", 3);
        return pins_in_box(as_points(p), lo, hi);
    }, py::arg("positions"), py::arg("lo"), py::arg("hi"));
    m.def("pins_on_loop", [](const Topology& topology, const py::object& positions, const std::string& which) {
        const FloatArray p = float_matrix(positions, "positions", 3);
        return pins_on_loop(topology, as_points(p), which);
    }, py::arg("topology"), py::arg("positions"), py::arg("which"));
}

}  // namespace pb4u::py_bind
