// Vertex block descent: numpy float32 (V, 3) in and out, the GIL released while it runs.
#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include <string>

#include "arrays.hpp"
#include "pb4u/block_descent.hpp"

namespace pb4u::py_bind {
namespace {

/// Rows of a checked (V, 3) float array in double precision; `name` names it in the error.
MatX3d points_of(const py::object& obj, const char* name, Index rows) {
    const FloatArray a = float_matrix(obj, name, 3);
    if (a.shape(0) != rows) {
        throw py::value_error(std::string(name) + " must have shape (" + std::to_string(rows) + ", 3); got " +
                              std::to_string(a.shape(0)) + " rows.");
    }
    return as_points(a).cast<double>();
}

py::dict report_dict(const BlockDescentReport& r) {
    py::dict d;
    d["iterations"] = r.iterations;
    d["energy_history"] = r.energy_history;
    d["sweep_ms"] = r.sweep_ms;
    d["iteration_ms"] = r.iteration_ms;
    d["rejected"] = r.rejected;
    d["accelerated"] = r.accelerated;
    d["largest_move"] = r.largest_move;
    d["shift"] = r.shift;
    d["start"] = start_name(r.start);
    return d;
}

}  // namespace

void bind_block_descent(py::module_& m) {
    py::class_<BlockDescent> cls(m, "BlockDescent",
                                 "Vertex block descent on the incremental potential: BlockDescent(rest, faces). step()\n"
                                 "starts from the inertial prediction x_t + v_t, or from a guess x0 (e.g. the network's\n"
                                 "step), and runs `iterations` colour-parallel sweeps of per-vertex Newton steps.");
    cls.attr("default_chebyshev_rho") = BlockDescentOptions{}.chebyshev_rho;
    cls.def(py::init([](const py::object& rest, const py::object& faces) {
                 const MeshArgs mesh(rest, faces, "rest");
                 return std::make_unique<BlockDescent>(mesh.points(), mesh.triangles());
             }),
             py::arg("rest"), py::arg("faces"))
        .def_property_readonly("num_colours", &BlockDescent::num_colours, "Number of vertex colours.")
        .def_property_readonly("colours", &BlockDescent::colours, "The colour of each vertex (V,).")
        .def("step",
             [](BlockDescent& b, const py::object& x_t, const py::object& v_t, const py::object& x0,
                const Material& material, double dt, const std::array<double, 3>& acceleration, double collision_weight,
                double collision_epsilon, double friction, const BodyQuery* body_next, const py::object& contact_t,
                const py::object& pinned, const py::object& pin_targets, int iterations, double chebyshev_rho,
                int requery_iterations, double contact_radius, bool record_energy, bool start_search, bool rigid_shift,
                bool record_time, int start_sweeps) {
                 const Index V = b.energy().num_vertices();
                 const MatX3d xt = points_of(x_t, "x_t", V), vt = points_of(v_t, "v_t", V);
                 const EnergyConfig config = energy_config(collision_weight, collision_epsilon, friction);
                 VertexContacts now;
                 const bool has_now = !contact_t.is_none();
                 if (has_now) now = contacts_of(contact_t.cast<py::dict>(), V);
                 const PinInputs pins = pins_of(pinned, pin_targets, V);
                 BlockDescentOptions o;
                 o.iterations = iterations;
                 o.chebyshev_rho = chebyshev_rho;
                 o.requery_iterations = requery_iterations;
                 o.contact_radius = contact_radius;
                 o.record_energy = record_energy;
                 o.record_time = record_time;
                 o.start_search = start_search;
                 o.start_sweeps = start_sweeps;
                 o.rigid_shift = rigid_shift;
                 MatX3d x;
                 const bool from_guess = !x0.is_none();
                 if (from_guess) x = points_of(x0, "x0", V);
                 if (start_search && !from_guess) throw py::value_error("start_search compares a guess (x0) with the inertial prediction; pass x0.");
                 BlockDescentReport r;
                 {
                     py::gil_scoped_release release;
                     const Vec3d a(acceleration[0], acceleration[1], acceleration[2]);
                     const MatX3d* t = pins.targets_or_null();
                     const VertexContacts* c = has_now ? &now : nullptr;
                     r = from_guess ? b.refine(xt, vt, material, dt, a, config, body_next, c, pins.mask, t, o, x)
                                    : b.step(xt, vt, material, dt, a, config, body_next, c, pins.mask, t, o, x);
                 }
                 return py::make_tuple(MatX3(x.cast<Scalar>()), report_dict(r));
             },
             py::arg("x_t"), py::arg("v_t"), py::kw_only(), py::arg("x0") = py::none(), py::arg("material") = Material(),
             py::arg("dt") = 1.0 / 30.0, py::arg("acceleration") = std::array<double, 3>{0.0, -9.81, 0.0},
             py::arg("collision_weight") = defaults::kSolverCollisionWeight,
             py::arg("collision_epsilon") = defaults::kCollisionEpsilon, py::arg("friction") = defaults::kFriction,
             py::arg("body_next") = nullptr, py::arg("contact_t") = py::none(), py::arg("pinned") = py::none(),
             py::arg("pin_targets") = py::none(), py::arg("iterations") = BlockDescentOptions{}.iterations,
             py::arg("chebyshev_rho") = BlockDescentOptions{}.chebyshev_rho,
             py::arg("requery_iterations") = BlockDescentOptions{}.requery_iterations,
             py::arg("contact_radius") = BlockDescentOptions{}.contact_radius, py::arg("record_energy") = false,
             py::arg("start_search") = false, py::arg("rigid_shift") = BlockDescentOptions{}.rigid_shift,
             py::arg("record_time") = false, py::arg("start_sweeps") = 0,
             "One frame from x_t with per-frame velocity v_t (V, 3 float32): returns (x_next, report). Starts from\n"
             "x0 when given (refinement of a guess), else from x_t + v_t. body_next is the body's BodyQuery at t+1;\n"
             "contact_t the friction contacts at t (dict of point, normal, active, body_motion as for Energy.terms);\n"
             "pinned / pin_targets hold vertices; chebyshev_rho 0 turns the acceleration off. report: iterations,\n"
             "energy_history (with record_energy: the potential at the start and after each sweep), rejected,\n"
             "accelerated, largest_move, shift, start, and with record_time sweep_ms and iteration_ms (each\n"
             "iteration's sweep, and the whole iteration with its body query, shift and Chebyshev step, in ms).\n"
             "rigid_shift (without pins): before each sweep, move the whole\n"
             "garment by the translation that lowers the potential most; report['shift'] is the length of their sum.\n"
             "start_search (with x0): start from the lowest potential of x0, x_t + v_t\n"
             "and, clear of the body, x_t + v_t + dt²·acceleration; report['start'] names it ('guess', 'inertial',\n"
             "'accelerated'); with start_sweeps N > 0 each of those is judged by the potential after N iterations\n"
             "from it instead of its own (N more iterations for each).");
}

}  // namespace pb4u::py_bind
