// The one description of a run (pb4u::RunSettings), scene files, and the run itself as pb4u_sim
// runs it.
#include <pybind11/eigen.h>
#include <pybind11/functional.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include "arrays.hpp"
#include "pb4u/runner.hpp"
#include "pb4u/scene.hpp"

namespace pb4u::py_bind {
namespace fs = std::filesystem;

void bind_run(py::module_& m) {
    py::class_<MeshFile>(m, "MeshFile", "A mesh file and how to read it (unit scale, up axis).")
        .def(py::init([](const fs::path& path, double scale, const std::string& up) {
                 MeshFile f;
                 f.path = path;
                 f.load.scale = scale;
                 PB4U_CHECK(up == "y" || up == "z", "The up axis must be \"y\" or \"z\", not \"", up, "\".");
                 f.load.up = up == "z" ? UpAxis::Z : UpAxis::Y;
                 return f;
             }),
             py::arg("path"), py::arg("scale") = 1.0, py::arg("up") = "y")
        .def_readwrite("path", &MeshFile::path)
        .def_property("scale", [](const MeshFile& f) { return f.load.scale; },
                      [](MeshFile& f, double scale) { f.load.scale = scale; })
        .def_property_readonly("up", [](const MeshFile& f) { return f.load.up == UpAxis::Z ? "z" : "y"; });

    py::class_<BodyFile>(m, "BodyFile", "The body as files: its mesh and what moves it.")
        .def(py::init<>())
        .def_readwrite("mesh", &BodyFile::mesh)
        .def_readwrite("motion", &BodyFile::motion,
                       "static, skeleton, a procedural motion (walk, arm_raise, ...) or file (with motion_file)")
        .def_readwrite("motion_file", &BodyFile::motion_file)
        .def_readwrite("motion_fps", &BodyFile::motion_fps)
        .def_readwrite("motion_seed", &BodyFile::motion_seed)
        .def_readwrite("loop", &BodyFile::loop);

    py::class_<RunSettings>(m, "RunSettings",
                            "One run: the garment, body and weights by file, the physics, the solver and the "
                            "outputs, as a scene file or pb4u_sim's flags give them (include/pb4u/run_settings.hpp).")
        .def(py::init<>())
        .def_readwrite("garment_file", &RunSettings::garment_file)
        .def_readwrite("material", &RunSettings::material)
        .def_readwrite("pins", &RunSettings::pins)
        .def_readwrite("body_file", &RunSettings::body_file)
        .def_readwrite("weights_file", &RunSettings::weights_file)
        .def_readwrite("gravity", &RunSettings::gravity)
        .def_readwrite("wind", &RunSettings::wind)
        .def_readwrite("friction", &RunSettings::friction)
        .def_readwrite("frames", &RunSettings::frames)
        .def_readwrite("fps", &RunSettings::fps)
        .def_property("solver", [](const RunSettings& s) { return std::string(solver_name(s.solver)); },
                      [](RunSettings& s, const std::string& name) { s.solver = parse_solver(name); },
                      "gnn, newton or vbd")
        .def_property("k", [](const RunSettings& s) { return s.options.k; },
                      [](RunSettings& s, int k) { s.options.k = k; }, "> 0 forces K (0: from the mesh)")
        .def_readwrite("newton_iterations", &RunSettings::newton_iterations)
        .def_readwrite("vbd_iterations", &RunSettings::vbd_iterations)
        .def_readwrite("refine", &RunSettings::refine, "-1: the weights' own")
        .def_readwrite("substeps", &RunSettings::substeps)
        .def_readwrite("substep_motion", &RunSettings::substep_motion,
                       "m of body motion near the garment per substep (automatic substeps; 0: off)")
        .def_readwrite("max_substeps", &RunSettings::max_substeps)
        .def_readwrite("step_filter", &RunSettings::step_filter)
        .def_readwrite("step_filter_graze", &RunSettings::step_filter_graze)
        .def_readwrite("start_search", &RunSettings::start_search)
        .def_readwrite("start_sweeps", &RunSettings::start_sweeps,
                       "with start_search: judge the starts by the potential after this many sweeps from each (0: by their own)")
        .def_readwrite("rigid_shift", &RunSettings::rigid_shift)
        .def_readwrite("extra_sweeps_above", &RunSettings::extra_sweeps_above,
                       "a solve stretched past this gets extra_sweeps more sweeps (0: off)")
        .def_readwrite("extra_sweeps", &RunSettings::extra_sweeps, "-1: as many as the solve's own")
        .def_readwrite("extra_sweeps_after_filter", &RunSettings::extra_sweeps_after_filter,
                       "the same check once more on the step filter's result")
        .def_readwrite("outputs", &RunSettings::outputs)
        .def_readwrite("stats_json", &RunSettings::stats_json)
        .def_readwrite("measure", &RunSettings::measure)
        .def_readonly("source", &RunSettings::source);

    m.def("load_scene", &load_scene, py::arg("path"),
          "Reads a TOML scene file into RunSettings; errors name the key, the file and the line.");
    m.def("load_scene_text", &load_scene_text, py::arg("text"), py::arg("path"),
          "Reads TOML scene text; `path` names it in errors, and relative paths are relative to its folder.");

    m.def(
        "run_simulation",
        [](const RunSettings& settings, const fs::path& default_weights, const py::object& progress) {
            // the run holds no Python object: the GIL is released but for the progress call, which
            // also notices Ctrl-C (the run stops after the frame, its files are kept, and the
            // KeyboardInterrupt is raised)
            bool interrupted = false;
            auto on_frame = [&](const FrameReport& f) {
                py::gil_scoped_acquire gil;
                if (PyErr_CheckSignals() != 0) {
                    interrupted = true;
                    return false;
                }
                if (progress.is_none()) return true;
                const py::object keep = progress(f.frame, f.frames, f.ms, f.stretch);
                return keep.is_none() || keep.cast<bool>();
            };
            RunResult result;
            {
                py::gil_scoped_release release;
                result = run(settings, default_weights, on_frame);
            }
            if (interrupted) throw py::error_already_set();
            return py::module_::import("json").attr("loads")(stats_json(result));
        },
        py::arg("settings"), py::arg("default_weights") = fs::path(), py::arg("progress") = py::none(),
        "Runs the settings exactly as pb4u_sim does (their outputs and stats_json written whole or not at all) "
        "and returns the run's summary (the --stats-json keys). `default_weights` is used where the settings "
        "name no weights; `progress(frame, frames, ms, stretch)` is called after each frame, and returning "
        "False stops the run after it.");
}

}  // namespace pb4u::py_bind
