#include <pybind11/eigen.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include "arrays.hpp"
#include "pb4u/weights.hpp"

namespace pb4u::py_bind {

void bind_weights(py::module_& m) {
    py::class_<ModelConfig>(m, "ModelConfig", "Hyper-parameters of a model, as read from its weight file.")
        .def_readonly("latent", &ModelConfig::latent)
        .def_readonly("hidden_layers", &ModelConfig::hidden_layers)
        .def_readonly("mgn_layers", &ModelConfig::mgn_layers)
        .def_readonly("k_base", &ModelConfig::k_base)
        .def_readonly("l_base", &ModelConfig::l_base)
        .def_readonly("gamma", &ModelConfig::gamma)
        .def_property_readonly("propagation", [](const ModelConfig& c) { return std::string(propagation_name(c.propagation)); })
        .def_property_readonly("scaling", [](const ModelConfig& c) { return std::string(scaling_name(c.scaling)); })
        .def_readonly("fixed_k", &ModelConfig::fixed_k)
        .def_readonly("k_max", &ModelConfig::k_max)
        .def_readonly("contact_radius", &ModelConfig::contact_radius)
        .def_readonly("output_scale", &ModelConfig::output_scale)
        .def_readonly("parametrisation", &ModelConfig::parametrisation)
        .def_readonly("refine", &ModelConfig::refine);
    py::class_<Weights>(m, "Weights", "A validated weight file.")
        .def_readonly("config", &Weights::config)
        .def_readonly("format_version", &Weights::format_version)
        .def_readonly("source", &Weights::source, "The file the weights were loaded from.")
        .def_readonly("training", &Weights::training)
        .def_property_readonly("tensor_names", [](const Weights& w) {
            std::vector<std::string> names;
            for (const auto& [name, t] : w.tensors) names.push_back(name);
            return names;
        })
        .def("tensor", [](const Weights& w, const std::string& name) {
            const Tensor& t = w.tensor(name);
            std::vector<py::ssize_t> shape(t.shape.begin(), t.shape.end());
            py::array_t<Scalar> out(shape);
            std::copy(t.values.begin(), t.values.end(), out.mutable_data());
            return out;
        }, py::arg("name"), "A copy of the named tensor, shaped as in torch.")
        .def("normalizer", [](const Weights& w, const std::string& name) {
            const NormalizerStats& s = name == "node" ? w.node : name == "edge" ? w.edge : w.world;
            if (name != "node" && name != "edge" && name != "world") throw py::value_error("normalizer is node, edge or world");
            return py::make_tuple(s.mean, s.std);
        }, py::arg("name"), "(mean, std) of the node, edge or world features.");
    m.def("load_weights", &load_weights, py::arg("path"),
          "Reads and validates a weight file; raises pb4u_cpp.Error with a sentence saying what is wrong.");
}

}  // namespace pb4u::py_bind
