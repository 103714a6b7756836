#include "pb4u/runner.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <optional>
#include <sstream>

#include "../core/clock.hpp"
#include "stepper.hpp"
#include "pb4u/atomic_file.hpp"
#include "pb4u/error.hpp"
#include "pb4u/skeleton.hpp"
#include "pb4u/topology.hpp"

namespace pb4u {
namespace fs = std::filesystem;
namespace {

using detail::Clock;
using detail::ms_since;

std::vector<Index> pin_vertices(const PinSpec& spec, const Topology& topo, const MatX3& x) {
    if (!spec.indices.empty()) {
        for (const Index i : spec.indices) {
            PB4U_CHECK(i >= 0 && i < x.rows(), "Pin index ", i, " is not a vertex of the garment (it has ", x.rows(),
                       " vertices).");
        }
        return spec.indices;
    }
    if (spec.box) return pins_in_box(x, spec.box->first, spec.box->second);
    return pins_on_loop(topo, x, spec.loop);
}

/// The solver of a run and what to try when it diverges, for the divergence error.
std::string solver_advice(const RunSettings& s) {
    const std::string limits = " (the limits are --max-stretch, --max-speed, --drift-stretch and --drift-frames)";
    std::ostringstream motion;
    motion << s.substep_motion * 100.0;
    const std::string sub = s.substep_motion > 0.0
                                ? ", up to " + std::to_string(s.max_substeps) + " substeps a frame (one per " +
                                      motion.str() + " cm of body motion)"
                                : s.substeps > 1 ? ", " + std::to_string(s.substeps) + " substeps a frame" : "";
    const std::string filter = s.step_filter ? "" : "; turn the step filter back on (--step-filter on)";
    switch (s.solver) {
        case SolverKind::Network:
            if (s.refine > 0) {
                return "The network refined by " + std::to_string(s.refine) + " block descent sweeps a frame could "
                       "not hold this scene; try more sweeps (--refine), --solver vbd or newton with --substeps for fast "
                       "contact, or a higher --fps" + filter + limits + ".";
            }
            return "The network cannot handle this scene as given; try refining its steps (--refine 10), a higher "
                   "--fps, a coarser garment, or a start further from the body" + limits + ".";
        case SolverKind::BlockDescent:
            return "Block descent (" + std::to_string(s.vbd_iterations) + " sweeps a frame" + sub +
                   ") did not get near enough to each frame's optimum; try more sweeps (--vbd-iters), more substeps "
                   "(--substeps) for fast motion or contact, or --solver newton" + filter + limits + ".";
        case SolverKind::Newton:
            return "Newton's method (at most " + std::to_string(s.newton_iterations) + " iterations a frame" + sub +
                   ") diverged; try more substeps (--substeps) for fast motion or contact, a higher --fps, or more "
                   "iterations (--newton-iters)" + filter + limits + ".";
    }
    return limits;
}

/// A run that diverged stops here with the frame, what the guard saw, and what to try.
[[noreturn]] void diverged(int frame, const DivergenceError& e, const RunSettings& s) {
    std::string what = e.what();
    const std::string lead = "The simulation diverged: ";
    if (what.rfind(lead, 0) == 0) what = what.substr(lead.size());
    if (!what.empty() && what.back() == '.') what.pop_back();
    fail("The simulation diverged at frame ", frame, ": ", what, ". Nothing was written. ", solver_advice(s));
}

}  // namespace

namespace {

/// The body at t and t+1: one index for a still body, two refitted ones for a moving body.
class BodyTrack {
public:
    explicit BodyTrack(const RunSettings& s) : s_(s), present_(s.body.has_value()) {
        if (!present_) return;
        moving_ = s.motion && !s.motion->is_static();
        now_ = s.body->vertices;
        if (s.motion) s.motion->positions(0.0, now_);
        next_ = now_;
        query_now_ = std::make_unique<BodyQuery>(now_, s.body->faces);
        if (moving_) query_next_ = std::make_unique<BodyQuery>(now_, s.body->faces);
    }

    bool present() const { return present_; }
    bool moving() const { return moving_; }
    /// Moves the body to frames t and t+1 (a moving body only).
    void advance(int t) {
        if (!moving_) return;
        if (t > 0) {
            std::swap(now_, next_);
            query_now_->update(now_);
        }
        s_.motion->positions(static_cast<double>(t + 1) / s_.fps, next_);
        query_next_->update(next_);
    }
    const BodyQuery* query_now() const { return query_now_.get(); }
    const BodyQuery* query_next() const { return moving_ ? query_next_.get() : query_now_.get(); }
    const MatX3& now() const { return now_; }
    const MatX3& next() const { return moving_ ? next_ : now_; }
    /// The body as the stepper sees it, for one frame.
    void describe(detail::FrameInput& in) const {
        if (!present_) return;
        in.body = BodyFrame(query_now(), next().data(), static_cast<Index>(next().rows()));
        in.query_now = query_now();
        in.query_next = query_next();
        in.body_now = &now_;
        in.body_next = &next();
    }

private:
    const RunSettings& s_;
    bool present_ = false, moving_ = false;
    MatX3 now_, next_;
    std::unique_ptr<BodyQuery> query_now_, query_next_;
};

/// The run's pins, bound at the start: those fixed in space and those that follow the body, the
/// mask of pinned vertices and each frame's targets.
struct RunPins {
    PinSet fixed, body;
    std::vector<std::uint8_t> mask;   ///< (V) empty without pins
    MatX3 targets;

    RunPins(const RunSettings& s, const Topology& topo, const MatX3& x, const BodyQuery* body_now) : targets(x) {
        std::vector<Index> space_pins, body_pins;
        for (const PinSpec& p : s.pins) {
            std::vector<Index>& into = p.follow == PinFollow::Body ? body_pins : space_pins;
            const std::vector<Index> v = pin_vertices(p, topo, x);
            PB4U_CHECK(!v.empty(), "A pin selects no vertex of the garment.");
            into.insert(into.end(), v.begin(), v.end());
        }
        for (std::vector<Index>* v : {&space_pins, &body_pins}) {
            std::sort(v->begin(), v->end());
            v->erase(std::unique(v->begin(), v->end()), v->end());
        }
        if (!space_pins.empty()) fixed = PinSet(space_pins, x, PinFollow::Space);
        if (!body_pins.empty()) {
            PB4U_CHECK(body_now != nullptr, "Pins that follow the body need a body.");
            body = PinSet(body_pins, x, PinFollow::Body, body_now);
        }
        if (any()) {
            mask.assign(static_cast<size_t>(x.rows()), 0);
            for (const Index i : space_pins) mask[static_cast<size_t>(i)] = 1;
            for (const Index i : body_pins) mask[static_cast<size_t>(i)] = 1;
        }
    }

    bool any() const { return !fixed.empty() || !body.empty(); }
    /// This frame's targets, with the body at t+1.
    void apply(const MatX3& body_next, const MatX3i* body_faces) {
        if (!fixed.empty()) fixed.apply(targets);
        if (!body.empty()) body.apply(targets, &body_next, body_faces);
    }
};

/// The statistics of each frame that asks for them: the six energies and the share of vertices
/// inside the body (a second body query of every vertex).
class FrameMeasure {
public:
    FrameMeasure(const RunSettings& s, const FrameParams& params, bool friction, Scalar radius)
        : s_(s), params_(params), radius_(radius), energy_(s.garment.vertices, s.garment.faces),
          config_(EnergyConfig::evaluation()), friction_(friction) {
        config_.friction = friction ? s.friction : 0.0;
        gravity_or_wind_ = s.gravity.squaredNorm() > 0 || s.wind.squaredNorm() > 0;
    }

    /// Adds the frame x → next (prev before x) to `r`.
    void add(const MatX3& prev, const MatX3& x, const MatX3& next, const BodyTrack& body, const VertexContacts* now,
             RunResult& r) {
        const Index V = static_cast<Index>(x.rows());
        double inside = 0;
        if (body.present()) {
            body.query_next()->closest(next, radius_, after_);
            next_contacts_ = vertex_contacts(after_, V);
            for (const SurfacePoint& p : after_) inside += p.found() && p.distance < 0 ? 1.0 : 0.0;
        }
        v_t_ = x - prev;   // the buffer is reused from frame to frame
        const EnergyTerms e = energy_.terms(next, x, v_t_, s_.material, params_.dt, params_.acceleration, config_,
                                            body.present() ? &next_contacts_ : nullptr, now);
        for (size_t k = 0; k < kEnergyTerms.size(); ++k) {
            const std::string term = kEnergyTerms[k];
            if (term == "gravity" && !gravity_or_wind_) continue;
            if (term == "collision" && !body.present()) continue;
            if (term == "friction" && !friction_) continue;
            r.energy[term].push_back(e.value[k]);
        }
        r.penetration.push_back(inside / static_cast<double>(V));
    }

private:
    const RunSettings& s_;
    FrameParams params_;
    Scalar radius_;
    Energy energy_;
    EnergyConfig config_;
    bool friction_, gravity_or_wind_ = false;
    std::vector<SurfacePoint> after_;
    VertexContacts next_contacts_;
    MatX3 v_t_;
};

/// The run's result before its first frame: what it is, which effects are on.
RunResult start_result(const RunSettings& s, const Simulator& sim, bool friction) {
    RunResult r;
    r.solver = solver_name(s.solver);
    r.refine = s.refine;
    r.vbd_iterations = s.solver == SolverKind::BlockDescent ? s.vbd_iterations : 0;
    r.measured = s.measure;
    r.k = sim.steps();
    r.vertices = sim.num_vertices();
    r.triangles = s.garment.num_faces();
    r.garment_faces = s.garment.faces;
    if (s.body) r.body_faces = s.body->faces;
    if (s.gravity.squaredNorm() > 0) r.effects.emplace_back("gravity");
    if (s.wind.squaredNorm() > 0) r.effects.emplace_back("wind");
    if (s.body) r.effects.emplace_back("collision");
    if (friction) r.effects.emplace_back("friction");
    if (!s.pins.empty()) r.effects.emplace_back("pins");
    return r;
}

}  // namespace

RunResult run_simulation(const RunSettings& given, const std::function<bool(const FrameReport&)>& progress,
                         const std::vector<FrameWriter*>& writers) {
    RunSettings s = given;
    s.refine = resolved_refine(given);
    check_settings(s);
    // refined, the guard checks the refined result (the stepper's); the network's own step is only
    // required to be finite, since the sweeps start from it
    SimulatorOptions network_options = s.options;
    if (s.refine > 0) network_options.divergence = DivergenceLimits{0.0, 0.0, 0.0, 0};
    Simulator sim(s.weights, s.garment.vertices, s.garment.faces, network_options);
    const Index V = sim.num_vertices();
    const bool friction = s.body.has_value() && s.friction > 0;
    RunResult r = start_result(s, sim, friction);

    FrameParams params;
    params.dt = 1.0 / s.fps;
    params.acceleration = (s.gravity + s.wind).cast<double>();
    params.material = s.material;
    params.friction = s.body ? s.friction : 0.0;   // no body: nothing to rub against
    const Scalar radius = static_cast<Scalar>(s.weights.config.contact_radius);

    BodyTrack body(s);
    MatX3 x = s.garment.vertices;
    if (body.present()) push_out(*body.query_now(), x, sim.topology().edges, sim.rest_geometry().edge_lengths);
    RunPins pins(s, sim.topology(), x, body.query_now());
    if (pins.any()) sim.set_pins(pins.mask, pins.targets);
    const std::unique_ptr<detail::Stepper> stepper = detail::make_stepper(s, sim, pins.mask, friction, radius);
    std::optional<FrameMeasure> measure;
    if (s.measure) measure.emplace(s, params, friction, radius);

    const auto emit = [&](const MatX3& garment) {
        if (s.keep_frames) {
            r.garment.push_back(garment);
            if (body.present()) r.body.push_back(body.next());
        }
        for (FrameWriter* w : writers) w->frame(garment, body.present() ? &body.next() : nullptr);
    };
    emit(x);
    MatX3 prev = x, next(V, 3);
    auto add_time = [&](const std::string& stage, double ms) { r.timing[stage].push_back(ms); };
    for (int t = 0; t < s.frames; ++t) {
        const auto t_frame = Clock::now();
        if (body.moving()) {
            const auto t0 = Clock::now();
            body.advance(t);
            add_time("body", ms_since(t0));
        }
        if (pins.any()) {
            const auto t0 = Clock::now();
            pins.apply(body.next(), s.body ? &s.body->faces : nullptr);
            sim.set_pin_targets(pins.targets);
            add_time("pins", ms_since(t0));
        }
        detail::FrameInput in;
        in.x = &x;
        in.prev = &prev;
        in.params = params;
        body.describe(in);
        if (pins.any()) in.pin_targets = &pins.targets;
        try {
            stepper->step(in, next, add_time);
        } catch (const DivergenceError& e) {
            diverged(t + 1, e, s);
        }
        stepper->record(r);
        if (measure) {
            const auto t0 = Clock::now();
            measure->add(prev, x, next, body, stepper->contacts_now(), r);
            add_time("energy", ms_since(t0));
        }
        prev.swap(x);
        x.swap(next);
        ++r.frames;
        emit(x);
        const double frame_ms = ms_since(t_frame);
        r.frame_ms.push_back(frame_ms);
        r.stretch.push_back(stepper->health().max_stretch);
        const double penetration = r.penetration.empty() ? std::nan("") : r.penetration.back();
        FrameReport report{t + 1, s.frames, frame_ms, penetration, r.stretch.back()};
        if (progress && !progress(report)) {
            r.interrupted = t + 1 < s.frames;
            break;
        }
    }
    for (FrameWriter* w : writers) w->finish(r);
    return r;
}

RunResult run(RunSettings s, const fs::path& default_weights, const std::function<bool(const FrameReport&)>& progress) {
    for (const fs::path& out : s.outputs) check_output_path(out);
    load_inputs(s, default_weights);
    // the frames stream into the outputs; energies and penetration only where an output wants them
    s.keep_frames = false;
    s.measure = s.measure || !s.stats_json.empty() ||
                std::any_of(s.outputs.begin(), s.outputs.end(),
                            [](const fs::path& p) { return output_kind(p) == OutputKind::H5; });
    const std::string weights_name = s.weights.source.filename().string();
    std::vector<std::unique_ptr<FrameWriter>> writers;
    std::vector<FrameWriter*> sinks;
    for (const fs::path& out : s.outputs) {
        writers.push_back(open_output(out, s, weights_name));
        sinks.push_back(writers.back().get());
    }
    RunResult result = run_simulation(s, progress, sinks);
    if (!s.stats_json.empty()) {
        AtomicFile file(s.stats_json);
        file.stream() << stats_json(result);
        file.commit();
    }
    return result;
}

}  // namespace pb4u
