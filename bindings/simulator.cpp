// pb4u_cpp.Simulator, the inference engine: numpy float32 arrays in and out, without copies; the GIL is released while stepping.
#include <pybind11/eigen.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <sstream>

#include "arrays.hpp"
#include "pb4u/energy.hpp"
#include "pb4u/block_descent.hpp"
#include "pb4u/divergence.hpp"
#include "pb4u/newton.hpp"
#include "pb4u/run_settings.hpp"
#include "pb4u/simulator.hpp"
// the runner's steppers (cpp/sim, internal): the refined step is pb4u_sim's own
#include "stepper.hpp"

namespace pb4u::py_bind {
namespace {

using StrictFloats = py::array_t<Scalar>;

std::string describe(const py::array& a) {
    std::ostringstream out;
    out << "dtype " << std::string(py::str(a.dtype())) << ", shape (";
    for (py::ssize_t d = 0; d < a.ndim(); ++d) out << (d ? ", " : "") << a.shape(d);
    out << (a.ndim() == 1 ? ",)" : ")");
    return out.str();
}

/// A float32 C-contiguous (rows×3) array, checked and viewed without a copy.
py::array strict_points(const py::handle& obj, const char* name, py::ssize_t rows) {
    if (!py::isinstance<py::array>(obj)) {
        throw py::value_error(std::string(name) + " must be a numpy array of float32, shape (" + std::to_string(rows) +
                              ", 3).");
    }
    py::array a = py::reinterpret_borrow<py::array>(obj);
    const bool ok_type = a.dtype().is(py::dtype::of<Scalar>());
    const bool ok_shape = a.ndim() == 2 && a.shape(1) == 3 && (rows < 0 || a.shape(0) == rows);
    const bool ok_layout = (a.flags() & py::array::c_style) != 0;
    if (!ok_type || !ok_shape || !ok_layout) {
        std::string want = "float32, C-contiguous, shape (" + (rows < 0 ? std::string("N") : std::to_string(rows)) + ", 3)";
        throw py::value_error(std::string(name) + " must be " + want + "; got " + describe(a) +
                              (ok_layout ? "" : ", not C-contiguous") + ". Use np.ascontiguousarray(x, np.float32).");
    }
    return a;
}

Eigen::Map<const MatX3> view(const py::array& a) {
    return {static_cast<const Scalar*>(a.data()), static_cast<Eigen::Index>(a.shape(0)), 3};
}

FrameParams frame_params(double dt, const std::array<double, 3>& acceleration, const Material& material,
                         double friction) {
    FrameParams p;
    p.dt = dt;
    p.acceleration = Vec3d(acceleration[0], acceleration[1], acceleration[2]);
    p.material = material;
    p.friction = friction;
    return p;
}

Weights weights_of(const py::object& w) {
    if (py::isinstance<Weights>(w)) return w.cast<Weights>();
    return load_weights(py::cast<std::filesystem::path>(w));
}

py::dict timings_dict(const StageTimes& t) {
    py::dict d;
    for (int s = 0; s < kStageCount; ++s) {
        if (t.ms[static_cast<size_t>(s)] >= 0) d[stage_name(static_cast<Stage>(s))] = t.ms[static_cast<size_t>(s)];
    }
    d["total"] = t.total_ms;
    return d;
}


/// The network's options when its steps are refined: the guard checks the refined result, so the
/// network's own step is only required to be finite.
SimulatorOptions network_options(SimulatorOptions o, int refine) {
    if (refine > 0) o.divergence = DivergenceLimits{0.0, 0.0, 0.0, 0};
    return o;
}

/// The Python Simulator: the engine, and with refine > 0 the refined step of pb4u_sim --refine N
/// itself (the runner's stepper: block descent sweeps on the solvers' potential from the network's
/// step, the start search, the step filter and the guard on the refined result).
class PySimulator : public Simulator {
public:
    PySimulator(const Weights& weights, ConstRef<MatX3> rest, ConstRef<MatX3i> faces, const SimulatorOptions& options,
                int refine, bool start_search, bool rigid_shift, bool step_filter, double step_filter_graze,
                double substep_motion, int max_substeps, double extra_sweeps_above, int extra_sweeps,
                bool extra_sweeps_after_filter)
        : Simulator(weights, rest, faces, network_options(options, refine)), refine_(refine),
          radius_(weights.config.contact_radius) {
        if (refine < 0) throw py::value_error("refine must not be negative, not " + std::to_string(refine) + ".");
        // the limits are checked now, though with refinement the guard is built at the first step
        (void)DivergenceGuard(options.divergence);
        settings_.garment.vertices = rest;
        settings_.garment.faces = faces;
        settings_.refine = refine;
        settings_.start_search = start_search;
        settings_.rigid_shift = rigid_shift;
        settings_.step_filter = step_filter;
        if (!(step_filter_graze >= 0.0 && step_filter_graze <= 0.1)) {
            throw py::value_error("step_filter_graze must be between 0 and 0.1 metres.");
        }
        settings_.step_filter_graze = step_filter_graze;
        if (!(substep_motion >= 0.0 && std::isfinite(substep_motion))) {
            throw py::value_error("substep_motion must be 0 (no automatic substeps) or a distance in metres.");
        }
        if (max_substeps < 1) throw py::value_error("max_substeps must be at least 1.");
        settings_.substep_motion = substep_motion;
        settings_.max_substeps = max_substeps;
        if (!(extra_sweeps_above == 0.0 || (extra_sweeps_above > 1.0 && std::isfinite(extra_sweeps_above)))) {
            throw py::value_error("extra_sweeps_above must be 0 (off) or a stretch above 1.");
        }
        if (extra_sweeps < -1) throw py::value_error("extra_sweeps must be -1 (as many as refine) or 0 or more.");
        settings_.extra_sweeps_above = extra_sweeps_above;
        settings_.extra_sweeps = extra_sweeps;
        settings_.extra_sweeps_after_filter = extra_sweeps_after_filter;
        settings_.options = options;
        next_.resize(rest.rows(), 3);
    }

    int refine() const { return refine_; }

    void pin(const std::vector<std::uint8_t>& mask, ConstRef<MatX3> targets) {
        set_pins(mask, targets);
        const bool any = std::any_of(mask.begin(), mask.end(), [](std::uint8_t m) { return m != 0; });
        mask_ = any ? mask : std::vector<std::uint8_t>{};
        targets_ = targets;
        stepper_.reset();   // the stepper holds the mask
    }

    void move_pins(ConstRef<MatX3> targets) {
        set_pin_targets(targets);
        targets_ = targets;
    }

    /// One step of the network, then with refinement the sweeps (`frame`: the body at t and t+1).
    void advance(ConstRef<MatX3> x_t, ConstRef<MatX3> x_prev, const FrameParams& p, const BodyFrame& frame,
                 Eigen::Ref<MatX3> out) {
        if (refine_ == 0) {
            step(x_t, x_prev, p, frame, out);
            return;
        }
        x_ = x_t;
        prev_ = x_prev;
        detail::FrameInput in;
        in.x = &x_;
        in.prev = &prev_;
        in.params = p;
        in.body = frame;
        if (frame.now != nullptr) {
            body_next_ = frame.next_positions();
            if (!query_next_ || query_next_->num_vertices() != body_next_.rows()) {
                query_next_ = std::make_unique<BodyQuery>(body_next_, frame.now->faces());
            } else {
                query_next_->update(body_next_);
            }
            in.query_now = frame.now;
            in.query_next = query_next_.get();
            in.body_now = &frame.now->vertices();
            in.body_next = &body_next_;
        }
        if (!mask_.empty()) in.pin_targets = &targets_;
        prepare(frame, p);
        stepper_->step(in, next_, [](const std::string&, double) {});
        out = next_;
    }

    /// Where the last refined step's sweeps started.
    const char* start() const {
        const BlockDescentStart s = stepper_ ? stepper_->start() : BlockDescentStart::Guess;
        return s == BlockDescentStart::Guess ? "network" : start_name(s);
    }
    /// The substeps the last refined step took (1 without refinement).
    int substeps() const { return stepper_ ? stepper_->substeps() : 1; }
    /// The last refined step's solves that got extra sweeps.
    int extra_sweep_solves() const { return stepper_ ? stepper_->extra_sweep_solves() : 0; }
    void reset_refined_guard() {
        if (stepper_) stepper_->reset_guard();
    }
    /// What the guard measured on the last result: the refined one with refinement.
    const StepHealth& last_health() const {
        return refine_ > 0 && stepper_ ? stepper_->health() : Simulator::last_health();
    }
    /// The drift guard's streak: the refined result's with refinement.
    int streak() const { return refine_ > 0 && stepper_ ? stepper_->drift_streak() : drift_streak(); }

private:
    /// The runner's stepper for this step's scene, built again only when the body (its size and
    /// triangles), friction or the pins change.
    void prepare(const BodyFrame& frame, const FrameParams& p) {
        std::size_t key = frame.now == nullptr ? 0 : 1 + static_cast<std::size_t>(frame.now->num_vertices()) * 31u;
        if (frame.now != nullptr) {
            const MatX3i& f = frame.now->faces();
            key ^= static_cast<std::size_t>(f.sum()) * 1000003u + static_cast<std::size_t>(f.rows());
        }
        const bool friction = frame.now != nullptr && p.friction > 0;
        key = key * 2 + (friction ? 1 : 0);
        if (stepper_ && key == key_) return;
        if (frame.now != nullptr) {
            Mesh body;
            body.vertices = frame.now->vertices();
            body.faces = frame.now->faces();
            settings_.body = std::move(body);
        } else {
            settings_.body.reset();
        }
        settings_.friction = p.friction;
        stepper_ = detail::make_stepper(settings_, *this, mask_, friction, radius_);
        key_ = key;
    }

    int refine_;
    double radius_;
    RunSettings settings_;
    std::vector<std::uint8_t> mask_;
    MatX3 targets_, x_, prev_, next_, body_next_;
    std::unique_ptr<BodyQuery> query_next_;   ///< the body at t+1, refitted each step
    std::unique_ptr<detail::Stepper> stepper_;
    std::size_t key_ = 0;
};

}  // namespace

using SimulatorClass = py::class_<PySimulator>;

/// What a simulator reports: its pins, trace, health, timings and sizes.
void bind_simulator_state(SimulatorClass& cls) {
    cls.def_property_readonly("has_pins", &Simulator::has_pins)
        .def("set_trace", &Simulator::set_trace, py::arg("on"),
             "Records each stage's intermediate result of the following steps (see trace).")
        .def_property_readonly("trace",
                               [](const PySimulator& s) {
                                   py::dict d;
                                   for (const auto& [name, mat] : s.trace()) d[py::str(name)] = MatR(mat);
                                   return d;
                               },
                               "The last step's intermediate results by stage name (copies).")
        .def_property_readonly("health",
                               [](const PySimulator& s) {
                                   py::dict d;
                                   d["max_stretch"] = s.last_health().max_stretch;
                                   d["max_speed"] = s.last_health().max_speed;
                                   return d;
                               },
                               "The largest edge stretch and vertex speed (m/s) of the last step's result.")
        .def("reset_guard",
             [](PySimulator& s) {
                 s.reset_guard();
                 s.reset_refined_guard();
             },
             "Clears the drift guard's count of stretched steps in a row (a new sequence starts; rollout does it).")
        .def_property_readonly("drift_streak", &PySimulator::streak,
                               "Steps in a row so far whose largest stretch is above drift_stretch.")
        .def_property_readonly("timings", [](const PySimulator& s) { return timings_dict(s.last_timings()); },
                               "Milliseconds of each stage of the last step that ran, and the total.")
        .def_property_readonly("last_update", [](const PySimulator& s) { return s.last_update(); })
        .def_property_readonly("k", &Simulator::steps, "Propagation steps K of this garment.")
        .def_property_readonly("scaling", [](const PySimulator& s) { return std::string(scaling_name(s.scaling())); })
        .def_property_readonly("num_vertices", &Simulator::num_vertices)
        .def_property_readonly("world_edges", &Simulator::last_world_edges, "World edges of the last step.")
        .def_property_readonly("parameter_count", [](const PySimulator& s) { return s.network().parameter_count(); })
        .def_property_readonly("mean_edge_length", [](const PySimulator& s) { return s.rest_geometry().mean_edge_length; })
        .def("dense_flops", &Simulator::dense_flops, py::arg("world_edges") = 0,
             "Floating-point operations of one step's dense layers.");
}

/// Simulator.rollout: many frames in one call, the body given per frame.
void bind_simulator_rollout(SimulatorClass& cls) {
    cls.def("rollout",
             [](PySimulator& s, const py::object& start, int frames, double dt, const std::array<double, 3>& acceleration,
                const Material& material, double friction, const py::object& body_frames, const py::object& body_faces) {
                 const py::array x0 = strict_points(start, "start", s.num_vertices());
                 std::vector<MatX3> body;
                 IndexArray faces_arr;
                 MatX3i faces_mat(0, 3);
                 if (!body_frames.is_none()) {
                     const FloatArray b = FloatArray::ensure(body_frames);
                     if (!b || b.ndim() != 3 || b.shape(2) != 3 || b.shape(0) < 1) {
                         throw py::value_error("body_frames must have shape (T, Vb, 3).");
                     }
                     if (body_faces.is_none()) throw py::value_error("body_faces is needed with body_frames.");
                     faces_arr = index_matrix(body_faces, "body_faces", 3);
                     faces_mat = as_triangles(faces_arr);
                     for (py::ssize_t t = 0; t < b.shape(0); ++t) {
                         body.emplace_back(Eigen::Map<const MatX3>(b.data(t, 0, 0), b.shape(1), 3));
                     }
                 }
                 const FrameParams p = frame_params(dt, acceleration, material, friction);
                 // refined: each frame is the network and its sweeps, as step runs them; the pins
                 // (held at the pushed-out start, as simulate holds them) and the guard start afresh
                 FrameStep refined;
                 int stepped = 0;
                 if (s.refine() > 0) {
                     s.reset_refined_guard();
                     refined = [&s, &stepped](ConstRef<MatX3> x_t, ConstRef<MatX3> x_prev, const FrameParams& params,
                                              const BodyFrame& frame, Eigen::Ref<MatX3> out) {
                         if (stepped++ == 0 && s.has_pins()) s.move_pins(x_t);
                         s.advance(x_t, x_prev, params, frame, out);
                     };
                 }
                 Rollout r;
                 {
                     py::gil_scoped_release release;
                     r = simulate(s, view(x0), frames, p, body, faces_mat, refined);
                 }
                 py::array_t<Scalar> positions({static_cast<py::ssize_t>(r.positions.size()), static_cast<py::ssize_t>(s.num_vertices()),
                                                py::ssize_t(3)});
                 for (size_t t = 0; t < r.positions.size(); ++t) {
                     std::copy(r.positions[t].data(), r.positions[t].data() + r.positions[t].size(),
                               positions.mutable_data(static_cast<py::ssize_t>(t), 0, 0));
                 }
                 py::dict timings;
                 for (int st = 0; st < kStageCount; ++st) {
                     std::vector<double> v;
                     for (const StageTimes& t : r.timings) v.push_back(t.ms[static_cast<size_t>(st)]);
                     if (!v.empty() && v.front() >= 0) timings[stage_name(static_cast<Stage>(st))] = v;
                 }
                 std::vector<double> total;
                 for (const StageTimes& t : r.timings) total.push_back(t.total_ms);
                 timings["total"] = total;
                 py::dict out;
                 out["positions"] = positions;
                 out["timings"] = timings;
                 out["world_edges"] = r.world_edges;
                 out["push_out"] = py::dict(py::arg("count") = r.push_out.count, py::arg("max_depth") = r.push_out.max_depth,
                                           py::arg("max_stretch") = r.push_out.max_stretch,
                                           py::arg("converged") = r.push_out.converged);
                 return out;
             },
             py::arg("start"), py::arg("frames"), py::kw_only(), py::arg("dt") = 1.0 / 30.0,
             py::arg("acceleration") = std::array<double, 3>{0.0, -9.81, 0.0}, py::arg("material") = Material(),
             py::arg("friction") = defaults::kFriction, py::arg("body_frames") = py::none(), py::arg("body_faces") = py::none(),
             "Simulates frames from start (pushed out of the body first). Returns positions (frames+1, V, 3),\n"
             "per-stage timings per frame, world edges per frame and the push-out report. With refine, each\n"
             "frame is the network refined by its sweeps, as step runs it, and the timings hold only each\n"
             "frame's total.");
}

void bind_simulator(py::module_& m) {
    SimulatorClass cls(m, "Simulator",
                          "The inference engine on one garment: Simulator(weights, rest, faces, k=0, scaling='',\n"
                          "max_stretch=4, max_speed=50, drift_stretch=1.5, drift_frames=10, refine=None). weights is a\n"
                          "pb4u_cpp.Weights or a path; k > 0 forces K; scaling overrides the weights'. A step whose\n"
                          "result is not finite, stretches an edge past max_stretch times its rest length, moves a\n"
                          "vertex faster than max_speed m/s, or ends the drift_frames-th step in a row with an edge\n"
                          "past drift_stretch raises pb4u_cpp.DivergenceError (0 turns a limit off). refine > 0: each\n"
                          "step's result is refined by that many block descent sweeps on the potential pb4u_sim's\n"
                          "solvers minimise (pb4u_cpp.defaults.solver_collision_weight), as pb4u_sim --refine does: the sweeps\n"
                          "start from the lowest potential of the network's step and the inertial prediction (with the\n"
                          "external acceleration too, on a garment clear of the body)\n"
                          "(start_search=False: from the network's step), each sweep after a rigid shift of the whole garment\n"
                          "(rigid_shift=False: none; BlockDescent.step), no vertex crosses the body within the step\n"
                          "(step_filter=False: off; a path that comes out of the body after cutting at most\n"
                          "step_filter_graze metres into it is a slide over a bump and is left as it is, 0: every entry\n"
                          "is corrected), each step takes one substep per substep_motion metres that the body\n"
                          "moves near the garment (at most max_substeps; 0: one solve a step), a solve whose result has\n"
                          "an edge past extra_sweeps_above times its rest length gets extra_sweeps more sweeps (-1: refine;\n"
                          "extra_sweeps_above=0: never; extra_sweeps_after_filter: the same check once more on the step\n"
                          "filter's result), and the guard checks the\n"
                          "refined result: the step is pb4u_sim's own.\n"
                          "refine=None: the weights' own (the sweeps the network was trained with, Weights.config.refine);\n"
                          "0: the network alone.");
    cls.def(py::init([](const py::object& weights, const py::object& rest, const py::object& faces, int k,
                         const std::string& scaling, double max_stretch, double max_speed, double drift_stretch,
                         int drift_frames, std::optional<int> refine, bool start_search, bool rigid_shift, bool step_filter,
                         double step_filter_graze, double substep_motion, int max_substeps, double extra_sweeps_above,
                         int extra_sweeps, bool extra_sweeps_after_filter) {
                 const MeshArgs mesh(rest, faces, "rest");
                 SimulatorOptions o;
                 o.k = k;
                 if (!scaling.empty()) o.scaling = parse_scaling(scaling);
                 o.divergence.max_stretch = max_stretch;
                 o.divergence.max_speed = max_speed;
                 o.divergence.drift_stretch = drift_stretch;
                 o.divergence.drift_frames = drift_frames;
                 Weights w = weights_of(weights);
                 const int sweeps = refine ? *refine : w.config.refine;
                 return std::make_unique<PySimulator>(w, mesh.points(), mesh.triangles(), o, sweeps, start_search, rigid_shift,
                                                      step_filter, step_filter_graze, substep_motion, max_substeps,
                                                      extra_sweeps_above, extra_sweeps, extra_sweeps_after_filter);
             }),
             py::arg("weights"), py::arg("rest"), py::arg("faces"), py::arg("k") = 0, py::arg("scaling") = "",
             py::arg("max_stretch") = DivergenceLimits{}.max_stretch, py::arg("max_speed") = DivergenceLimits{}.max_speed,
             py::arg("drift_stretch") = DivergenceLimits{}.drift_stretch,
             py::arg("drift_frames") = DivergenceLimits{}.drift_frames, py::arg("refine") = py::none(),
             py::arg("start_search") = true,
             py::arg("rigid_shift") = RunSettings{}.rigid_shift, py::arg("step_filter") = true,
             py::arg("step_filter_graze") = RunSettings{}.step_filter_graze,
             py::arg("substep_motion") = RunSettings{}.substep_motion, py::arg("max_substeps") = RunSettings{}.max_substeps,
             py::arg("extra_sweeps_above") = RunSettings{}.extra_sweeps_above,
             py::arg("extra_sweeps") = RunSettings{}.extra_sweeps,
             py::arg("extra_sweeps_after_filter") = RunSettings{}.extra_sweeps_after_filter)
        .def_property_readonly("refine", &PySimulator::refine, "Block descent sweeps after each step (0: the network alone).")
        .def_property_readonly("substeps", &PySimulator::substeps,
                               "With refine: the substeps the last step took (automatic substeps: substep_motion).")
        .def_property_readonly("extra_sweep_solves", &PySimulator::extra_sweep_solves,
                               "With refine: the last step's solves that got extra sweeps (extra_sweeps_above).")
        .def_property_readonly("start", &PySimulator::start,
                               "With refine: where the last step's sweeps started: 'network', 'inertial' or 'accelerated' "
                               "(the inertial prediction moved by the external acceleration).")
        .def("step",
             [](PySimulator& s, const py::object& x_t, const py::object& x_prev, double dt,
                const std::array<double, 3>& acceleration, const Material& material, double friction,
                const BodyQuery* body, const py::object& body_next, py::object out) {
                 const py::ssize_t n = s.num_vertices();
                 const py::array xt = strict_points(x_t, "x_t", n), xp = strict_points(x_prev, "x_prev", n);
                 if (out.is_none()) out = StrictFloats({n, py::ssize_t(3)});
                 py::array o = strict_points(out, "out", n);
                 if (!o.writeable()) throw py::value_error("out must be writeable.");
                 py::array next_body;
                 BodyFrame frame;
                 if (body != nullptr) {
                     if (body_next.is_none()) throw py::value_error("body_next (the body's positions at t+1) is needed with body.");
                     next_body = strict_points(body_next, "body_next", body->num_vertices());
                     frame = BodyFrame(body, static_cast<const Scalar*>(next_body.data()), body->num_vertices());
                 } else if (!body_next.is_none()) {
                     throw py::value_error("body_next was given without body.");
                 }
                 const FrameParams p = frame_params(dt, acceleration, material, friction);
                 Eigen::Map<MatX3> target(static_cast<Scalar*>(o.mutable_data()), n, 3);
                 {
                     py::gil_scoped_release release;
                     s.advance(view(xt), view(xp), p, frame, target);
                 }
                 return o;
             },
             py::arg("x_t"), py::arg("x_prev"), py::kw_only(), py::arg("dt") = 1.0 / 30.0,
             py::arg("acceleration") = std::array<double, 3>{0.0, -9.81, 0.0}, py::arg("material") = Material(),
             py::arg("friction") = defaults::kFriction, py::arg("body") = nullptr, py::arg("body_next") = py::none(),
             py::arg("out") = py::none(),
             "One frame: positions at t+1 (V×3 float32) from those at t and t−1. With body (a BodyQuery at t)\n"
             "and body_next (its positions at t+1), vertices near the body get world edges.")
        .def("set_pins",
             [](PySimulator& s, const py::object& mask, const py::object& targets) {
                 const py::array_t<bool, py::array::c_style | py::array::forcecast> flags =
                     py::array_t<bool, py::array::c_style | py::array::forcecast>::ensure(mask);
                 if (!flags || flags.ndim() != 1 || flags.shape(0) != s.num_vertices()) {
                     throw py::value_error("mask must be a boolean array of shape (" + std::to_string(s.num_vertices()) + ",).");
                 }
                 std::vector<std::uint8_t> v(flags.data(), flags.data() + flags.shape(0));
                 s.pin(v, view(strict_points(targets, "targets", s.num_vertices())));
             },
             py::arg("mask"), py::arg("targets"), "Pins the vertices where mask is true to targets (V×3).")
        .def("set_pin_targets",
             [](PySimulator& s, const py::object& targets) {
                 s.move_pins(view(strict_points(targets, "targets", s.num_vertices())));
             },
             py::arg("targets"));
    bind_simulator_state(cls);
    bind_simulator_rollout(cls);
}

}  // namespace pb4u::py_bind
