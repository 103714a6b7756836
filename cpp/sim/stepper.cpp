#include "stepper.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstddef>
#include <type_traits>

#include "../core/clock.hpp"
#include "pb4u/error.hpp"
#include "pb4u/swept_body.hpp"

namespace pb4u::detail {
namespace {

using detail::Clock;
using detail::ms_since;

/// The training's incremental potential, which Newton and block descent minimise.
EnergyConfig physics_config(bool friction, double coefficient) {
    EnergyConfig c = EnergyConfig::solver();
    c.friction = friction ? coefficient : 0.0;
    return c;
}

/// One solve of a physics stepper: a whole frame or one of its substeps.
struct PhysicsStep {
    const MatX3d* x_t = nullptr;          ///< (V×3) positions at the step's start
    const MatX3d* v_t = nullptr;          ///< (V×3) displacement over the previous step
    double dt = 0.0;
    Vec3d acceleration = Vec3d::Zero();
    const BodyQuery* body_end = nullptr;  ///< the body at the step's end (null: no body)
    const VertexContacts* now = nullptr;  ///< friction contacts at the step's start (null: none)
    const MatX3d* targets = nullptr;      ///< (V×3) pin targets at the step's end (null: no pins)
    /// (V×3) where the solve starts: the inertial prediction x_t + v_t or the network's step, with
    /// the step filter applied (no vertex's path from x_t to it enters the body)
    const MatX3d* start = nullptr;
    /// (V×3) with a guess: the inertial prediction, filtered as the start is (null without a guess)
    const MatX3d* inertial = nullptr;
};

/// What Newton and block descent share: the frame in double precision, divided into substeps with
/// the body moved linearly between its frames (a fixed count, or as many as the body's motion near
/// the garment needs: RunSettings::substep_motion); the pins; the friction contacts at each step's
/// start; the step filter (continuous collision against the body's moving triangles) after each
/// solve; and a divergence guard on the frame's result (the network guards its own steps).
class PhysicsFrame {
public:
    /// `friction`: the friction term is on; `own_friction_alone`: the solver's own friction contacts
    /// only on frames divided into substeps (the refinement's single step uses the network's).
    PhysicsFrame(const RunSettings& s, const Topology& topology, const std::vector<std::uint8_t>& pinned, bool friction,
                 bool own_friction_alone, double contact_radius)
        : pinned_(pinned), friction_(friction), substep_friction_only_(own_friction_alone),
          radius_(static_cast<Scalar>(contact_radius)), substeps_(s.substeps),
          max_substeps_(std::max(s.max_substeps, s.substeps)),
          substep_motion_(s.substep_motion), filter_(s.step_filter && s.body.has_value()), graze_(s.step_filter_graze),
          config_(physics_config(friction, s.friction)), edges_(GuardEdges::of(s.garment.vertices, topology)),
          guard_(s.options.divergence) {
        PB4U_CHECK(substeps_ >= 1, "The number of substeps must be at least 1, not ", substeps_, ".");
        if (filter_) swept_ = std::make_unique<SweptBody>(s.body->faces, s.body->num_vertices());
    }

    /// The substeps of this frame: the fixed count, or with automatic substeps as many as keep the
    /// motion near the contact within substep_motion per substep: that of every body vertex near the
    /// garment (inside the garment's bounding box at t grown by the contact radius, at the frame's
    /// start or end) and, since the last frame's motion carries on, that of every garment vertex near
    /// the body (inside the body's box, at t and t+1, grown by the contact radius) over the last frame.
    /// A garment falling freely clear of the body, or resting on a still one, takes one.
    int frame_substeps(const FrameInput& in) const {
        if (substep_motion_ <= 0.0 || in.body_now == nullptr || in.x->rows() == 0) return substeps_;
        const MatX3& x = *in.x;
        const MatX3& prev = *in.prev;
        const MatX3& a = *in.body_now;
        const MatX3& b = in.body_next != nullptr ? *in.body_next : a;
        const Vec3 grow = Vec3::Constant(radius_);
        const Vec3 g_lo = x.colwise().minCoeff().transpose() - grow;
        const Vec3 g_hi = x.colwise().maxCoeff().transpose() + grow;
        const Vec3 b_lo = a.colwise().minCoeff().transpose().cwiseMin(b.colwise().minCoeff().transpose()) - grow;
        const Vec3 b_hi = a.colwise().maxCoeff().transpose().cwiseMax(b.colwise().maxCoeff().transpose()) + grow;
        const auto in_box = [](const auto& p, const Vec3& lo, const Vec3& hi) {
            return p(0) >= lo(0) && p(0) <= hi(0) && p(1) >= lo(1) && p(1) <= hi(1) && p(2) >= lo(2) && p(2) <= hi(2);
        };
        Scalar far = 0;
        if (&a != &b) {
            for (Index j = 0; j < a.rows(); ++j) {
                const auto pa = a.row(j);
                const auto pb = b.row(j);
                if (in_box(pa, g_lo, g_hi) || in_box(pb, g_lo, g_hi)) far = std::max(far, (pb - pa).squaredNorm());
            }
        }
        if (prev.rows() == x.rows()) {
            for (Index i = 0; i < x.rows(); ++i) {
                if (in_box(x.row(i), b_lo, b_hi)) far = std::max(far, (x.row(i) - prev.row(i)).squaredNorm());
            }
        }
        const double motion = std::sqrt(static_cast<double>(far));
        // 0.1% of slack: single-precision positions do not turn 4 substeps' worth of motion into 5
        const double need = std::ceil(motion / substep_motion_ * (1.0 - 1e-3));
        if (!(need > substeps_)) return substeps_;
        return need >= max_substeps_ ? max_substeps_ : static_cast<int>(need);
    }

    /// Runs the frame: `solve(step, out)` writes each step's result (V×3) into out, from step.start;
    /// `guess` (V×3, x_{t+1}) replaces the inertial prediction as the start (with substeps, each
    /// substep's start moves by its share of the guess's displacement); with_inertial also
    /// prepares the inertial prediction (PhysicsStep::inertial) for a start search. The step filter
    /// runs on the start (so that the solve sees vertices the body swept over on its surface, and
    /// pulls their neighbours along) and on the result. Throws DivergenceError when the frame's
    /// result fails the guard.
    /// `polish(step, out)`, when given, runs after the step filter on its result and returns whether
    /// it moved it; if so the filter runs again.
    template <class Solve, class Polish = std::nullptr_t>
    void advance(const FrameInput& in, MatX3& next, Solve&& solve, const MatX3d* guess = nullptr,
                 bool with_inertial = false, Polish&& polish = nullptr) {
        const int n = frame_substeps(in);
        frame_n_ = n;
        const bool has_body = in.query_now != nullptr;
        const bool moving = has_body && in.body_next != in.body_now;
        x_ = in.x->cast<double>();
        // with substeps, the velocity is the last substep's, over this frame's substep (when this
        // frame starts where the last ended)
        if ((n > 1 || last_n_ > 1) && has_last_ && last_out_.rows() == in.x->rows() && last_out_ == *in.x) {
            v_ = last_v_ * (static_cast<double>(last_n_) / n);
        } else {
            v_ = (*in.x - *in.prev).cast<double>() / static_cast<double>(n);
        }
        if (!pinned_.empty()) {
            pin_start_ = x_;
            frame_targets_ = in.pin_targets->cast<double>();
            targets_ = frame_targets_;
        }
        corrections_ = 0;
        filter_ms_ = 0.0;
        if (guess != nullptr && n > 1) guess_step_ = (*guess - x_) / static_cast<double>(n);
        for (int k = 0; k < n; ++k) {
            // the body at this step's ends: the frame's own indexes, or interpolated ones for substeps
            const BodyQuery* q_start = in.query_now;
            const BodyQuery* q_end = in.query_next;
            const MatX3* b_start = in.body_now;
            const MatX3* b_end = in.body_next;
            if (moving && n > 1) {
                body_substep(in, k, n, q_start, q_end, b_start, b_end);
            }
            PhysicsStep step;
            step.x_t = &x_;
            step.v_t = &v_;
            step.dt = in.params.dt / n;
            step.acceleration = in.params.acceleration;
            step.body_end = q_end;
            has_now_ = friction_ && has_body && (n > 1 || !substep_friction_only_);
            if (has_now_) {
                xf_ = x_.cast<Scalar>();
                q_start->closest(xf_, radius_, points_);
                now_ = vertex_contacts(points_, static_cast<Index>(x_.rows()), *q_start, *b_start, *b_end);
                step.now = &now_;
            }
            if (!pinned_.empty()) {
                if (n > 1) {
                    const double share = static_cast<double>(k + 1) / n;
                    targets_ = pin_start_ + share * (frame_targets_ - pin_start_);
                }
                step.targets = &targets_;
            }
            const bool guessed = guess != nullptr;
            if (filter_) swept_->set_motion(*b_start, *b_end);
            if (guessed && n == 1) {
                start_ = *guess;
            } else if (guessed) {
                start_ = x_ + guess_step_;
            } else {
                start_ = x_ + v_;
            }
            prepare_start(start_);
            if (guessed && with_inertial) {   // the start search's other end, filtered as the start is
                inertial_ = x_ + v_;
                prepare_start(inertial_);
                step.inertial = &inertial_;
            }
            step.start = &start_;
            solve(step, out_);
            if (filter_) {
                const auto t0 = Clock::now();
                corrections_ += swept_->filter(x_, out_, kFilterMargin, 4, pinned_, graze_).corrected;
                filter_ms_ += ms_since(t0);
                if constexpr (!std::is_same_v<std::decay_t<Polish>, std::nullptr_t>) {
                    if (polish(step, out_)) {
                        const auto t1 = Clock::now();
                        corrections_ += swept_->filter(x_, out_, kFilterMargin, 4, pinned_, graze_).corrected;
                        filter_ms_ += ms_since(t1);
                    }
                }
            }
            v_ = out_ - x_;
            x_.swap(out_);
        }
        next = x_.cast<Scalar>();
        if (n > 1 || substep_motion_ > 0.0) {
            last_out_ = next;
            last_v_ = v_;
            last_n_ = n;
            has_last_ = true;
        }
        health_ = measure_step(edges_, next, *in.x, in.params.dt);
        guard_.check(health_);
    }

    const std::vector<std::uint8_t>& pinned() const { return pinned_; }
    DivergenceGuard& guard() { return guard_; }
    const DivergenceGuard& guard() const { return guard_; }
    /// The friction contacts at the start of the frame's last step (null without friction).
    const VertexContacts* now() const { return has_now_ ? &now_ : nullptr; }
    const EnergyConfig& config() const { return config_; }
    const StepHealth& health() const { return health_; }
    /// The largest edge length over rest length of x (the guard's edges).
    double largest_stretch(const MatX3d& x) const {
        double largest = 0.0;
        for (Index e = 0; e < edges_.edges.rows(); ++e) {
            const double length = (x.row(edges_.edges(e, 1)) - x.row(edges_.edges(e, 0))).norm();
            largest = std::max(largest, length / static_cast<double>(edges_.rest_length[e]));
        }
        return largest;
    }
    int substeps() const { return frame_n_; }
    /// Reports the step filter's milliseconds of the last frame (as its own stage, inside the solver's).
    void time_filter(const StageTime& time) const {
        if (filter_) time("step_filter", filter_ms_);
    }
    void record(RunResult& r) const {
        r.substeps = std::max(r.substeps, frame_n_);
        if (substep_motion_ > 0.0) r.frame_substeps.push_back(frame_n_);
        r.step_filter = filter_;
        if (filter_) r.filter_corrections.push_back(static_cast<int>(corrections_));
    }

private:
    /// A vertex the step filter puts back sits this far outside the body surface (m).
    static constexpr double kFilterMargin = 1e-3;

    /// A solve's start: the pinned vertices at their targets, and the step filter from x_.
    void prepare_start(MatX3d& start) {
        if (!pinned_.empty()) {
            for (Index i = 0; i < static_cast<Index>(pinned_.size()); ++i) {
                if (pinned_[static_cast<size_t>(i)]) start.row(i) = targets_.row(i);
            }
        }
        if (filter_) {
            const auto t0 = Clock::now();
            corrections_ += swept_->filter(x_, start, kFilterMargin, 4, pinned_, graze_).corrected;
            filter_ms_ += ms_since(t0);
        }
    }

    /// The body at substep k's start and end, interpolated linearly between the frame's poses.
    void body_substep(const FrameInput& in, int k, int n, const BodyQuery*& q_start, const BodyQuery*& q_end,
                      const MatX3*& b_start, const MatX3*& b_end) {
        auto pose = [&](int j, MatX3& into) {
            const float share = static_cast<float>(j) / static_cast<float>(n);
            into = *in.body_now + share * (*in.body_next - *in.body_now);
        };
        if (!sub_start_q_) {
            sub_start_q_ = std::make_unique<BodyQuery>(*in.body_now, in.query_now->faces());
            sub_end_q_ = std::make_unique<BodyQuery>(*in.body_now, in.query_now->faces());
        }
        if (k > 0) {
            sub_start_.swap(sub_end_);   // the last substep's end
            std::swap(sub_start_q_, sub_end_q_);
            q_start = sub_start_q_.get();
            b_start = &sub_start_;
        }
        if (k + 1 < n) {
            pose(k + 1, sub_end_);
            sub_end_q_->update(sub_end_);
            q_end = sub_end_q_.get();
            b_end = &sub_end_;
        }
    }

    const std::vector<std::uint8_t>& pinned_;
    bool friction_;
    bool substep_friction_only_;
    Scalar radius_;
    int substeps_;         ///< the fixed count, or the least with automatic substeps
    int max_substeps_;
    double substep_motion_;   ///< m, 0: a fixed count
    int frame_n_ = 1;         ///< the last frame's substeps
    int last_n_ = 1;          ///< the substeps of the frame that last_v_ ends
    bool filter_;
    double graze_;   ///< RunSettings::step_filter_graze
    EnergyConfig config_;
    GuardEdges edges_;
    DivergenceGuard guard_;
    std::unique_ptr<SweptBody> swept_;
    Index corrections_ = 0;
    double filter_ms_ = 0.0;   ///< the step filter's share of the last frame
    MatX3d x_, v_, start_, inertial_, out_, pin_start_, frame_targets_, targets_;
    MatX3d guess_step_;   ///< with a guess and substeps: each substep's share of its displacement
    MatX3 xf_;
    std::vector<SurfacePoint> points_;
    VertexContacts now_;
    bool has_now_ = false;
    StepHealth health_;
    // substeps: the interpolated body at a substep's ends, and the last frame's end state
    MatX3 sub_start_, sub_end_;
    std::unique_ptr<BodyQuery> sub_start_q_, sub_end_q_;
    MatX3 last_out_;
    MatX3d last_v_;
    bool has_last_ = false;
};

BlockDescentOptions vbd_options(int iterations, double contact_radius, bool rigid_shift) {
    BlockDescentOptions o;
    o.iterations = iterations;
    o.contact_radius = contact_radius;
    o.rigid_shift = rigid_shift;
    return o;
}

/// RunSettings::extra_sweeps_above: more sweeps for a solve whose result is stretched past it.
class ExtraSweeps {
public:
    ExtraSweeps(const RunSettings& s, const BlockDescentOptions& own) : options_(own) {
        options_.iterations = s.extra_sweeps >= 0 ? s.extra_sweeps : own.iterations;
        options_.start_search = false;   // they go on from the solve's result
        above_ = options_.iterations > 0 ? s.extra_sweeps_above : 0.0;   // 0: off
        after_filter_ = above_ > 0.0 && s.extra_sweeps_after_filter;
    }
    /// A frame starts: its counts of solves with extra sweeps are cleared.
    void begin_frame() { solves_ = filtered_ = 0; }
    /// Runs `sweep(options)` once when the solve's result x is stretched past the limit.
    template <class Sweep>
    void apply(const PhysicsFrame& frame, const MatX3d& x, Sweep&& sweep) {
        if (above_ <= 0.0 || !(frame.largest_stretch(x) > above_)) return;
        sweep(options_);
        ++solves_;
    }
    /// The same check on the step filter's result (RunSettings::extra_sweeps_after_filter), which
    /// catches the stretch that the filter's corrections make; returns whether it swept.
    template <class Sweep>
    bool apply_filtered(const PhysicsFrame& frame, const MatX3d& x, Sweep&& sweep) {
        if (!after_filter_ || !(frame.largest_stretch(x) > above_)) return false;
        sweep(options_);
        ++filtered_;
        return true;
    }
    /// The frame's solves that got extra sweeps, before and after the step filter.
    int solves() const { return solves_ + filtered_; }
    void record(RunResult& r) const {
        r.extra_sweeps = above_ > 0.0;
        r.extra_sweep_solves += solves_;
        r.extra_sweep_filtered += filtered_;
    }

private:
    BlockDescentOptions options_;
    double above_ = 0.0;
    bool after_filter_ = false;
    int solves_ = 0;
    int filtered_ = 0;
};

/// The network; with refinement, block descent sweeps from each of its steps.
class NetworkStepper final : public Stepper {
public:
    NetworkStepper(const RunSettings& s, Simulator& sim, const std::vector<std::uint8_t>& pinned, bool friction,
                   double contact_radius)
        : sim_(sim), friction_(friction), refine_(s.refine) {
        if (refine_ > 0) {
            // one step: the network's own friction contacts at t; substeps: each substep's own
            physics_ = std::make_unique<PhysicsFrame>(s, sim.topology(), pinned, friction, true, contact_radius);
            vbd_ = std::make_unique<BlockDescent>(s.garment.vertices, s.garment.faces);
            options_ = vbd_options(refine_, contact_radius, s.rigid_shift);
            options_.start_search = s.start_search;
            options_.start_sweeps = s.start_sweeps;
            extra_ = std::make_unique<ExtraSweeps>(s, options_);
        }
    }

    void step(const FrameInput& in, MatX3& next, const StageTime& time) override {
        sim_.step(*in.x, *in.prev, in.params, in.body, next);
        const StageTimes& st = sim_.last_timings();
        for (int k = 0; k < kStageCount; ++k) {
            if (st.ms[static_cast<size_t>(k)] >= 0) time(stage_name(static_cast<Stage>(k)), st.ms[static_cast<size_t>(k)]);
        }
        has_now_ = friction_ && in.query_now != nullptr;
        if (has_now_) {   // the network's own contacts at t
            now_ = vertex_contacts(sim_.last_contacts(), sim_.num_vertices(), *in.query_now, *in.body_now, *in.body_next);
        }
        if (refine_ == 0) return;
        const auto t0 = Clock::now();
        extra_->begin_frame();
        guess_ = next.cast<double>();
        // the frame's own material and friction (a run's are its settings'; pb4u_cpp.Simulator's each step's)
        const EnergyConfig config = physics_config(friction_, in.params.friction);
        // block descent on the step p from out (in place); a start search when `inertial` is given
        auto sweeps = [&](const PhysicsStep& p, MatX3d& out, const BlockDescentOptions& o, const MatX3d* inertial) {
            const VertexContacts* now = p.now != nullptr ? p.now : contacts_now();
            return vbd_->refine(*p.x_t, *p.v_t, in.params.material, p.dt, p.acceleration, config, p.body_end, now,
                                physics_->pinned(), p.targets, o, out, inertial);
        };
        physics_->advance(
            in, next,
            [&](const PhysicsStep& p, MatX3d& out) {
                out = *p.start;
                start_ = sweeps(p, out, options_, p.inertial).start;
                extra_->apply(*physics_, out, [&](const BlockDescentOptions& more) { sweeps(p, out, more, nullptr); });
            },
            &guess_, options_.start_search, [&](const PhysicsStep& p, MatX3d& out) {
                return extra_->apply_filtered(*physics_, out,
                                              [&](const BlockDescentOptions& more) { sweeps(p, out, more, nullptr); });
            });
        time("vbd", ms_since(t0));
        physics_->time_filter(time);
    }

    const VertexContacts* contacts_now() const override { return has_now_ ? &now_ : nullptr; }
    const StepHealth& health() const override { return refine_ > 0 ? physics_->health() : sim_.last_health(); }
    void record(RunResult& r) const override {
        if (!physics_) return;
        physics_->record(r);
        extra_->record(r);
        if (options_.start_search) r.starts.push_back(start_);
    }
    BlockDescentStart start() const override { return start_; }
    int substeps() const override { return physics_ ? physics_->substeps() : 1; }
    int extra_sweep_solves() const override { return extra_ ? extra_->solves() : 0; }
    int drift_streak() const override { return physics_ ? physics_->guard().streak() : sim_.drift_streak(); }
    void reset_guard() override {
        if (physics_) physics_->guard().reset();
        sim_.reset_guard();
    }

private:
    Simulator& sim_;
    bool friction_;
    int refine_;
    VertexContacts now_;
    bool has_now_ = false;
    std::unique_ptr<PhysicsFrame> physics_;
    std::unique_ptr<BlockDescent> vbd_;
    BlockDescentOptions options_;
    std::unique_ptr<ExtraSweeps> extra_;
    MatX3d guess_;
    BlockDescentStart start_ = BlockDescentStart::Guess;
};

/// Vertex block descent from the inertial prediction.
class BlockDescentStepper final : public Stepper {
public:
    BlockDescentStepper(const RunSettings& s, const Topology& topology, const std::vector<std::uint8_t>& pinned,
                        bool friction, double contact_radius)
        : physics_(s, topology, pinned, friction, false, contact_radius), vbd_(s.garment.vertices, s.garment.faces),
          options_(vbd_options(s.vbd_iterations, contact_radius, s.rigid_shift)), extra_(s, options_),
          material_(s.material) {}

    void step(const FrameInput& in, MatX3& next, const StageTime& time) override {
        const auto t0 = Clock::now();
        extra_.begin_frame();
        auto sweeps = [&](const PhysicsStep& p, MatX3d& out, const BlockDescentOptions& o) {
            vbd_.refine(*p.x_t, *p.v_t, material_, p.dt, p.acceleration, physics_.config(), p.body_end, p.now,
                        physics_.pinned(), p.targets, o, out);
        };
        physics_.advance(
            in, next,
            [&](const PhysicsStep& p, MatX3d& out) {
                out = *p.start;
                sweeps(p, out, options_);
                extra_.apply(physics_, out, [&](const BlockDescentOptions& more) { sweeps(p, out, more); });
            },
            nullptr, false, [&](const PhysicsStep& p, MatX3d& out) {
                return extra_.apply_filtered(physics_, out, [&](const BlockDescentOptions& more) { sweeps(p, out, more); });
            });
        time("vbd", ms_since(t0));
        physics_.time_filter(time);
    }

    const VertexContacts* contacts_now() const override { return physics_.now(); }
    const StepHealth& health() const override { return physics_.health(); }
    void record(RunResult& r) const override {
        physics_.record(r);
        extra_.record(r);
    }
    int substeps() const override { return physics_.substeps(); }
    int extra_sweep_solves() const override { return extra_.solves(); }

private:
    PhysicsFrame physics_;
    BlockDescent vbd_;
    BlockDescentOptions options_;
    ExtraSweeps extra_;
    Material material_;
};

/// Each frame's (or substep's) optimum by Newton's method.
class NewtonStepper final : public Stepper {
public:
    NewtonStepper(const RunSettings& s, const Topology& topology, const std::vector<std::uint8_t>& pinned,
                  bool friction, double contact_radius)
        : physics_(s, topology, pinned, friction, false, contact_radius), newton_(s.garment.vertices, s.garment.faces),
          material_(s.material) {
        options_.max_iterations = s.newton_iterations;
        options_.contact_radius = contact_radius;
    }

    void step(const FrameInput& in, MatX3& next, const StageTime& time) override {
        const auto t0 = Clock::now();
        iterations_ = 0;
        converged_ = true;
        physics_.advance(in, next, [&](const PhysicsStep& p, MatX3d& out) {
            const NewtonReport report = newton_.step(*p.x_t, *p.v_t, material_, p.dt, p.acceleration, physics_.config(),
                                                     p.body_end, p.now, physics_.pinned(), p.targets, options_, out,
                                                     p.start);
            iterations_ += report.iterations;
            converged_ = converged_ && report.converged;
        });
        time("newton", ms_since(t0));
        physics_.time_filter(time);
    }

    const VertexContacts* contacts_now() const override { return physics_.now(); }
    const StepHealth& health() const override { return physics_.health(); }
    int substeps() const override { return physics_.substeps(); }
    void record(RunResult& r) const override {
        r.newton_iterations.push_back(iterations_);
        if (!converged_) ++r.newton_unconverged;
        physics_.record(r);
    }

private:
    PhysicsFrame physics_;
    NewtonSolver newton_;
    NewtonOptions options_;
    Material material_;
    int iterations_ = 0;
    bool converged_ = true;
};

}  // namespace

std::unique_ptr<Stepper> make_stepper(const RunSettings& s, Simulator& network, const std::vector<std::uint8_t>& pinned,
                                      bool friction, double contact_radius) {
    PB4U_CHECK(s.refine >= 0, "The number of refinement iterations must not be negative, not ", s.refine, ".");
    PB4U_CHECK(s.substeps >= 1, "The number of substeps must be at least 1, not ", s.substeps, ".");
    PB4U_CHECK(s.substeps == 1 || s.solver != SolverKind::Network || s.refine > 0,
               "Substeps divide the frames of the Newton and block descent solvers and of the network's refinement; "
               "the network alone (refine 0) steps whole frames.");
    PB4U_CHECK(s.refine == 0 || s.solver == SolverKind::Network,
               "Refinement (--refine) refines the network's steps; it cannot be combined with the ",
               solver_name(s.solver), " solver.");
    switch (s.solver) {
        case SolverKind::Network:
            return std::make_unique<NetworkStepper>(s, network, pinned, friction, contact_radius);
        case SolverKind::BlockDescent:
            PB4U_CHECK(s.vbd_iterations >= 1, "Block descent needs at least one iteration per frame.");
            return std::make_unique<BlockDescentStepper>(s, network.topology(), pinned, friction, contact_radius);
        case SolverKind::Newton:
            PB4U_CHECK(s.newton_iterations >= 1, "Newton needs at least one iteration per frame.");
            return std::make_unique<NewtonStepper>(s, network.topology(), pinned, friction, contact_radius);
    }
    fail("Unknown solver.");
}

}  // namespace pb4u::detail
