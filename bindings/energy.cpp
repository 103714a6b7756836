// pb4u_cpp.Energy: the six terms of the incremental potential, numpy in and out.
#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include "arrays.hpp"
#include "pb4u/defaults.hpp"
#include "pb4u/energy.hpp"

namespace pb4u::py_bind {

void bind_energy(py::module_& m) {
    py::class_<Energy>(m, "Energy", "The six terms of the incremental potential of a garment: Energy(rest, faces).")
        .def(py::init([](const py::object& rest, const py::object& faces) {
                 const MeshArgs mesh(rest, faces, "rest");
                 return Energy(mesh.points(), mesh.triangles());
             }),
             py::arg("rest"), py::arg("faces"))
        .def("terms",
             [](const Energy& e, const py::object& x, const py::object& x_t, const py::object& v_t,
                const Material& material, double dt, const std::array<double, 3>& acceleration, double collision_weight,
                double collision_epsilon, double friction, const py::object& contact_next, const py::object& contact_t) {
                 const FloatArray xa = float_matrix(x, "x", 3), xt = float_matrix(x_t, "x_t", 3),
                                  vt = float_matrix(v_t, "v_t", 3);
                 const EnergyConfig config = energy_config(collision_weight, collision_epsilon, friction);
                 VertexContacts next, now;
                 const bool has_next = !contact_next.is_none(), has_now = !contact_t.is_none();
                 if (has_next) next = contacts_of(contact_next.cast<py::dict>(), e.num_vertices());
                 if (has_now) now = contacts_of(contact_t.cast<py::dict>(), e.num_vertices());
                 const EnergyTerms t = e.terms(as_points(xa), as_points(xt), as_points(vt), material, dt,
                                               Vec3d(acceleration[0], acceleration[1], acceleration[2]), config,
                                               has_next ? &next : nullptr, has_now ? &now : nullptr);
                 py::dict out;
                 for (size_t i = 0; i < kEnergyTerms.size(); ++i) out[kEnergyTerms[i]] = t.value[i];
                 return out;
             },
             py::arg("x"), py::arg("x_t"), py::arg("v_t"), py::kw_only(), py::arg("material") = Material(),
             py::arg("dt") = 1.0 / 30.0, py::arg("acceleration") = std::array<double, 3>{0.0, -9.81, 0.0},
             py::arg("collision_weight") = defaults::kTrainingCollisionWeight,
             py::arg("collision_epsilon") = defaults::kCollisionEpsilon, py::arg("friction") = defaults::kFriction,
             py::arg("contact_next") = py::none(), py::arg("contact_t") = py::none(),
             "Each term (joules) at candidate positions x of a step from x_t with per-frame velocity v_t.\n"
             "contact_next / contact_t: dicts of point, normal, active (and body_motion) per vertex.");

}

}  // namespace pb4u::py_bind
