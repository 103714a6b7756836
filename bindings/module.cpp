// pb4u_cpp: Python bindings of libpb4u.
#include <pybind11/pybind11.h>

#include "arrays.hpp"
#include "pb4u/defaults.hpp"
#include "pb4u/error.hpp"
#include "pb4u/simulator.hpp"
#include "pb4u/threads.hpp"
#include "pb4u/version.hpp"

namespace py = pybind11;

PYBIND11_MODULE(pb4u_cpp, m) {
    m.doc() = "pb4u's C++ engine: meshes, topology, bodies, weights and the simulator, with numpy arrays.";
    m.attr("__version__") = pb4u::version();
    // the defaults shared with C++ and the CLI (include/pb4u/defaults.hpp), read by pb4u.defaults
    py::module_ d = m.def_submodule("defaults", "Defaults defined once in C++ (include/pb4u/defaults.hpp).");
    d.attr("friction") = pb4u::defaults::kFriction;
    d.attr("solver_collision_weight") = pb4u::defaults::kSolverCollisionWeight;
    d.attr("training_collision_weight") = pb4u::defaults::kTrainingCollisionWeight;
    d.attr("collision_epsilon") = pb4u::defaults::kCollisionEpsilon;
    d.attr("gravity") = pb4u::defaults::kGravity;
    d.attr("fps") = pb4u::defaults::kFps;
    // pb4u::Error becomes pb4u_cpp.Error, a RuntimeError carrying the library's sentence;
    // pb4u::DivergenceError becomes pb4u_cpp.DivergenceError (a pb4u_cpp.Error) with its measures.
    const py::exception<pb4u::Error> error(m, "Error", PyExc_RuntimeError);
    const py::exception<pb4u::DivergenceError> divergence(m, "DivergenceError", error.ptr());
    py::register_exception_translator([](std::exception_ptr thrown) {
        try {
            if (thrown) std::rethrow_exception(thrown);
        } catch (const pb4u::DivergenceError& e) {
            const py::object type = py::module_::import("pb4u_cpp").attr("DivergenceError");
            py::object instance = type(e.what());
            static const char* const reasons[] = {"nonfinite", "stretch", "speed", "drift"};
            instance.attr("reason") = reasons[static_cast<int>(e.reason)];
            instance.attr("value") = e.value;
            instance.attr("limit") = e.limit;
            instance.attr("vertex") = e.vertex;
            instance.attr("frame") = e.frame;
            instance.attr("steps") = e.steps;
            PyErr_SetObject(type.ptr(), instance.ptr());
        } catch (const pb4u::Error& e) {
            PyErr_SetString(py::module_::import("pb4u_cpp").attr("Error").ptr(), e.what());
        }
    });

    m.def("set_num_threads", &pb4u::set_num_threads, py::arg("n"),
          "Sets the number of threads of every parallel region of libpb4u.");
    m.def("num_threads", &pb4u::num_threads, "Returns the number of threads libpb4u uses.");
    m.def("has_openmp", &pb4u::has_openmp, "Returns True when libpb4u was built with OpenMP.");

    pb4u::py_bind::bind_mesh(m);
    pb4u::py_bind::bind_topology(m);
    pb4u::py_bind::bind_body(m);
    pb4u::py_bind::bind_motion(m);
    pb4u::py_bind::bind_scene(m);
    pb4u::py_bind::bind_run(m);
    pb4u::py_bind::bind_weights(m);
    pb4u::py_bind::bind_energy(m);
    pb4u::py_bind::bind_newton(m);
    pb4u::py_bind::bind_simulator(m);
    pb4u::py_bind::bind_block_descent(m);
}
