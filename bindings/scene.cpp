#include <pybind11/eigen.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include "arrays.hpp"
#include "pb4u/material.hpp"
#include "pb4u/pins.hpp"
#include "pb4u/scene.hpp"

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
    py::class_<PinSpec>(m, "PinSpec")
        .def_readonly("indices", &PinSpec::indices)
        .def_readonly("box", &PinSpec::box)
        .def_readonly("loop", &PinSpec::loop)
        .def_readonly("follow", &PinSpec::follow);
    py::class_<GarmentSpecification>(m, "GarmentSpecification")
        .def_readonly("mesh", &GarmentSpecification::mesh)
        .def_property_readonly("scale", [](const GarmentSpecification& g) { return g.load.scale; })
        .def_readonly("material", &GarmentSpecification::material)
        .def_readonly("pins", &GarmentSpecification::pins);
    py::class_<BodySpecification>(m, "BodySpecification")
        .def_readonly("mesh", &BodySpecification::mesh)
        .def_readonly("motion", &BodySpecification::motion)
        .def_readonly("motion_file", &BodySpecification::motion_file)
        .def_readonly("motion_fps", &BodySpecification::motion_fps)
        .def_readonly("motion_seed", &BodySpecification::motion_seed)
        .def_readonly("loop", &BodySpecification::loop);
    py::class_<SceneSpecification>(m, "SceneSpecification")
        .def_readonly("garments", &SceneSpecification::garments)
        .def_readonly("body", &SceneSpecification::body)
        .def_readonly("gravity", &SceneSpecification::gravity)
        .def_readonly("wind", &SceneSpecification::wind)
        .def_readonly("friction", &SceneSpecification::friction)
        .def_readonly("frames", &SceneSpecification::frames)
        .def_readonly("fps", &SceneSpecification::fps)
        .def_readonly("weights", &SceneSpecification::weights)
        .def_readonly("output", &SceneSpecification::output)
        .def_readonly("stats_json", &SceneSpecification::stats_json);
    m.def("load_scene", &load_scene, py::arg("path"),
          "Reads a TOML scene file; errors name the key and the file.");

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
