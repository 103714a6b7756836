// pb4u_cpp.Newton: the accuracy reference, one frame's optimum by Newton's method with CHOLMOD.
#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include <chrono>
#include <string>

#include "arrays.hpp"
#include "pb4u/defaults.hpp"
#include "pb4u/newton.hpp"

namespace pb4u::py_bind {
namespace {

BendingProjection bending_projection_of(const std::string& name) {
    if (name == "eigen") return BendingProjection::Eigen;
    if (name == "gauss_newton") return BendingProjection::GaussNewton;
    throw py::value_error("bending_projection must be 'eigen' or 'gauss_newton', not '" + name + "'.");
}

}  // namespace

void bind_newton(py::module_& m) {
    py::class_<NewtonSolver>(m, "Newton",
                             "The accuracy reference: Newton(rest, faces). step() minimises one frame's incremental\n"
                             "potential (the solver's convention by default: pb4u_cpp.defaults.solver_collision_weight and\n"
                             "collision_epsilon).")
        .def(py::init([](const py::object& rest, const py::object& faces) {
                 const MeshArgs mesh(rest, faces, "rest");
                 return std::make_unique<NewtonSolver>(mesh.points(), mesh.triangles());
             }),
             py::arg("rest"), py::arg("faces"))
        .def("step",
             [](NewtonSolver& n, const py::object& x_t, const py::object& v_t, const Material& material, double dt,
                const std::array<double, 3>& acceleration, double collision_weight, double collision_epsilon,
                double friction, const BodyQuery* body_next, const py::object& contact_t, const py::object& pinned,
                const py::object& pin_targets, int max_iterations, double tolerance, double contact_radius,
                double exact_below, int requery_iterations, const py::object& start, const std::string& bending) {
                 const auto called = std::chrono::steady_clock::now();
                 const Index V = n.energy().num_vertices();
                 const FloatArray xt = float_matrix(x_t, "x_t", 3), vt = float_matrix(v_t, "v_t", 3);
                 if (xt.shape(0) != V || vt.shape(0) != V) {
                     throw py::value_error("x_t and v_t must have shape (" + std::to_string(V) + ", 3).");
                 }
                 const EnergyConfig config = energy_config(collision_weight, collision_epsilon, friction);
                 VertexContacts now;
                 const bool has_now = !contact_t.is_none();
                 if (has_now) now = contacts_of(contact_t.cast<py::dict>(), V);
                 const PinInputs pins = pins_of(pinned, pin_targets, V);
                 NewtonOptions o;
                 o.max_iterations = max_iterations;
                 o.tolerance = tolerance;
                 o.contact_radius = contact_radius;
                 o.exact_below = exact_below;
                 o.requery_iterations = requery_iterations;
                 o.bending_projection = bending_projection_of(bending);
                 const MatX3d xd = as_points(xt).cast<double>(), vd = as_points(vt).cast<double>();
                 MatX3d start_point;
                 if (!start.is_none()) start_point = double_points(start, "start", V);
                 MatX3d out;
                 NewtonReport r;
                 {
                     py::gil_scoped_release release;
                     r = n.step(xd, vd, material, dt, Vec3d(acceleration[0], acceleration[1], acceleration[2]), config,
                                body_next, has_now ? &now : nullptr, pins.mask, pins.targets_or_null(), o, out,
                                start.is_none() ? nullptr : &start_point);
                 }
                 py::dict rep;
                 rep["iterations"] = r.iterations;
                 rep["converged"] = r.converged;
                 rep["energy"] = r.energy;
                 rep["start_energy"] = r.start_energy;
                 rep["gradient_norm"] = r.gradient_norm;
                 rep["tolerance"] = r.tolerance;
                 rep["largest_shift"] = r.largest_shift;
                 rep["energy_history"] = r.energy_history;
                 rep["gradient_history"] = r.gradient_history;
                 rep["line_search_failed"] = r.line_search_failures > 0;
                 py::dict terms;
                 for (size_t i = 0; i < kEnergyTerms.size(); ++i) terms[kEnergyTerms[i]] = r.terms.value[i];
                 rep["terms"] = terms;
                 MatX3 result = out.cast<Scalar>();
                 py::dict timings;
                 timings["contacts"] = r.timings.contacts;
                 timings["gradient"] = r.timings.gradient;
                 timings["hessian"] = r.timings.hessian;
                 timings["factorize"] = r.timings.factorize;
                 timings["solve"] = r.timings.solve;
                 timings["line_search"] = r.timings.line_search;
                 timings["step"] = r.timings.total;
                 const double whole =
                     std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - called).count();
                 timings["conversion"] = std::max(0.0, whole - r.timings.total);
                 rep["timings_ms"] = timings;
                 return py::make_tuple(std::move(result), rep);
             },
             py::arg("x_t"), py::arg("v_t"), py::kw_only(), py::arg("material") = Material(), py::arg("dt") = 1.0 / 30.0,
             py::arg("acceleration") = std::array<double, 3>{0.0, -9.81, 0.0}, py::arg("collision_weight") = defaults::kSolverCollisionWeight,
             py::arg("collision_epsilon") = defaults::kCollisionEpsilon, py::arg("friction") = defaults::kFriction, py::arg("body_next") = nullptr,
             py::arg("contact_t") = py::none(), py::arg("pinned") = py::none(), py::arg("pin_targets") = py::none(),
             py::arg("max_iterations") = 50, py::arg("tolerance") = 1e-2, py::arg("contact_radius") = 0.03,
             py::arg("exact_below") = NewtonOptions{}.exact_below,
             py::arg("requery_iterations") = NewtonOptions{}.requery_iterations, py::arg("start") = py::none(),
             py::arg("bending_projection") = "eigen",
             "One frame from x_t with per-frame velocity v_t (V, 3 float32): returns (x_next, report). start (V, 3,\n"
             "float32 or float64): where the iterations begin (default the inertial prediction x_t + v_t; pinned\n"
             "vertices start at their targets). bending_projection: 'eigen' (clamp each hinge's eigenvalues) or\n"
             "'gauss_newton' (k w grad(theta) grad(theta)^T, far cheaper) while Hessians are projected. body_next is\n"
             "the body's BodyQuery at t+1 (contacts re-queried at each of the first requery_iterations iterates,\n"
             "then held); contact_t the friction contacts at t (dict as for Energy.terms); pinned / pin_targets\n"
             "hold vertices; element Hessians are projected to PSD while the residual is above exact_below\n"
             "tolerances. report: iterations, converged,\n"
             "energy, start_energy, gradient_norm, tolerance, largest_shift, energy_history, gradient_history,\n"
             "line_search_failed, terms, timings_ms (contacts, gradient, hessian, factorize, solve, line_search,\n"
             "step: the C++ step; conversion: the rest of the call).")
        .def_property_readonly("analyses", &NewtonSolver::analyses,
                               "CHOLMOD symbolic analyses done so far (1 once the first iteration ran).")
        .def_property_readonly("factor_nonzeros", &NewtonSolver::factor_nonzeros,
                               "Non-zeros of the Cholesky factor L (0 before the first iteration).")
        .def_property_readonly("factor_flops", &NewtonSolver::factor_flops,
                               "Floating-point operations of one numeric factorisation (0 before the first iteration).");

}

}  // namespace pb4u::py_bind
