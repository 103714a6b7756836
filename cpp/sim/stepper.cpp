#include "stepper.hpp"

#include <chrono>

#include "pb4u/error.hpp"

namespace pb4u::detail {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

/// The training's incremental potential, which Newton and block descent minimise.
EnergyConfig physics_config(bool friction, double coefficient) {
    EnergyConfig c;
    c.collision_weight = 5e5;
    c.friction = friction ? coefficient : 0.0;
    return c;
}

/// Friction contacts from nearest body points at t, with the body's motion over the frame there.
void contacts_with_motion(const std::vector<SurfacePoint>& points, const FrameInput& in, Index vertices,
                          VertexContacts& out) {
    out = vertex_contacts(points, vertices);
    for (Index i = 0; i < vertices && i < static_cast<Index>(points.size()); ++i) {
        const SurfacePoint& p = points[static_cast<size_t>(i)];
        if (!p.found()) continue;
        out.body_motion.row(i) =
            (in.query_now->interpolate(*in.body_next, p) - in.query_now->interpolate(*in.body_now, p)).transpose();
    }
}

/// What Newton and block descent share: the frame in double precision, the pins, the friction
/// contacts at t, and a divergence guard on their results (the network guards its own steps).
class PhysicsFrame {
public:
    PhysicsFrame(const RunSettings& s, const Topology& topology, const std::vector<std::uint8_t>& pinned, bool friction,
                 double contact_radius)
        : pinned_(pinned), friction_(friction), radius_(static_cast<Scalar>(contact_radius)),
          config_(physics_config(friction, s.friction)), edges_(GuardEdges::of(s.garment.vertices, topology)),
          guard_(s.options.divergence) {}

    /// Converts the frame and finds the friction contacts at t.
    void load(const FrameInput& in) {
        x_t_ = in.x->cast<double>();
        v_t_ = (*in.x - *in.prev).cast<double>();
        if (!pinned_.empty()) targets_ = in.pin_targets->cast<double>();
        has_now_ = friction_ && in.query_now != nullptr;
        if (has_now_) {
            in.query_now->closest(*in.x, radius_, points_);
            contacts_with_motion(points_, in, static_cast<Index>(in.x->rows()), now_);
        }
    }

    /// Measures and checks the result (throws DivergenceError).
    void guard(const FrameInput& in, const MatX3& next) {
        health_ = measure_step(edges_, next, *in.x, in.params.dt);
        guard_.check(health_);
    }

    const MatX3d& x_t() const { return x_t_; }
    const MatX3d& v_t() const { return v_t_; }
    const std::vector<std::uint8_t>& pinned() const { return pinned_; }
    const MatX3d* targets() const { return pinned_.empty() ? nullptr : &targets_; }
    const VertexContacts* now() const { return has_now_ ? &now_ : nullptr; }
    const EnergyConfig& config() const { return config_; }
    const StepHealth& health() const { return health_; }

private:
    const std::vector<std::uint8_t>& pinned_;
    bool friction_;
    Scalar radius_;
    EnergyConfig config_;
    GuardEdges edges_;
    DivergenceGuard guard_;
    MatX3d x_t_, v_t_, targets_;
    std::vector<SurfacePoint> points_;
    VertexContacts now_;
    bool has_now_ = false;
    StepHealth health_;
};

BlockDescentOptions vbd_options(int iterations, double contact_radius) {
    BlockDescentOptions o;
    o.iterations = iterations;
    o.contact_radius = contact_radius;
    return o;
}

/// The network; with refinement, block descent sweeps from each of its steps.
class NetworkStepper final : public Stepper {
public:
    NetworkStepper(const RunSettings& s, Simulator& sim, const std::vector<std::uint8_t>& pinned, bool friction,
                   double contact_radius)
        : sim_(sim), friction_(friction), refine_(s.refine) {
        if (refine_ > 0) {
            physics_ = std::make_unique<PhysicsFrame>(s, sim.topology(), pinned, false, contact_radius);
            vbd_ = std::make_unique<BlockDescent>(s.garment.vertices, s.garment.faces);
            options_ = vbd_options(refine_, contact_radius);
            config_ = physics_config(friction, s.friction);
            material_ = s.material;
        }
    }

    void step(const FrameInput& in, MatX3& next, const StageTime& time) override {
        sim_.step(*in.x, *in.prev, in.params, in.body, next);
        const StageTimes& st = sim_.last_timings();
        for (int k = 0; k < kStageCount; ++k) {
            if (st.ms[static_cast<size_t>(k)] >= 0) time(stage_name(static_cast<Stage>(k)), st.ms[static_cast<size_t>(k)]);
        }
        has_now_ = friction_ && in.query_now != nullptr;
        if (has_now_) contacts_with_motion(sim_.last_contacts(), in, sim_.num_vertices(), now_);   // the network's own, at t
        if (refine_ == 0) return;
        const auto t0 = Clock::now();
        physics_->load(in);
        guess_ = next.cast<double>();
        vbd_->refine(physics_->x_t(), physics_->v_t(), material_, in.params.dt, in.params.acceleration, config_,
                     in.query_next, contacts_now(), physics_->pinned(), physics_->targets(), options_, guess_);
        next = guess_.cast<Scalar>();
        time("vbd", ms_since(t0));
        physics_->guard(in, next);
    }

    const VertexContacts* contacts_now() const override { return has_now_ ? &now_ : nullptr; }
    const StepHealth& health() const override { return refine_ > 0 ? physics_->health() : sim_.last_health(); }

private:
    Simulator& sim_;
    bool friction_;
    int refine_;
    VertexContacts now_;
    bool has_now_ = false;
    std::unique_ptr<PhysicsFrame> physics_;
    std::unique_ptr<BlockDescent> vbd_;
    BlockDescentOptions options_;
    EnergyConfig config_;
    Material material_;
    MatX3d guess_;
};

/// Vertex block descent from the inertial prediction.
class BlockDescentStepper final : public Stepper {
public:
    BlockDescentStepper(const RunSettings& s, const Topology& topology, const std::vector<std::uint8_t>& pinned,
                        bool friction, double contact_radius)
        : physics_(s, topology, pinned, friction, contact_radius), vbd_(s.garment.vertices, s.garment.faces),
          options_(vbd_options(s.vbd_iterations, contact_radius)), material_(s.material) {}

    void step(const FrameInput& in, MatX3& next, const StageTime& time) override {
        const auto t0 = Clock::now();
        physics_.load(in);
        vbd_.step(physics_.x_t(), physics_.v_t(), material_, in.params.dt, in.params.acceleration, physics_.config(),
                  in.query_next, physics_.now(), physics_.pinned(), physics_.targets(), options_, out_);
        next = out_.cast<Scalar>();
        time("vbd", ms_since(t0));
        physics_.guard(in, next);
    }

    const VertexContacts* contacts_now() const override { return physics_.now(); }
    const StepHealth& health() const override { return physics_.health(); }

private:
    PhysicsFrame physics_;
    BlockDescent vbd_;
    BlockDescentOptions options_;
    Material material_;
    MatX3d out_;
};

/// Each frame's optimum by Newton's method.
class NewtonStepper final : public Stepper {
public:
    NewtonStepper(const RunSettings& s, const Topology& topology, const std::vector<std::uint8_t>& pinned,
                  bool friction, double contact_radius)
        : physics_(s, topology, pinned, friction, contact_radius), newton_(s.garment.vertices, s.garment.faces),
          material_(s.material) {
        options_.max_iterations = s.newton_iterations;
        options_.contact_radius = contact_radius;
    }

    void step(const FrameInput& in, MatX3& next, const StageTime& time) override {
        const auto t0 = Clock::now();
        physics_.load(in);
        report_ = newton_.step(physics_.x_t(), physics_.v_t(), material_, in.params.dt, in.params.acceleration,
                               physics_.config(), in.query_next, physics_.now(), physics_.pinned(), physics_.targets(),
                               options_, out_);
        next = out_.cast<Scalar>();
        time("newton", ms_since(t0));
        physics_.guard(in, next);
    }

    const VertexContacts* contacts_now() const override { return physics_.now(); }
    const StepHealth& health() const override { return physics_.health(); }
    void record(RunResult& r) const override {
        r.newton_iterations.push_back(report_.iterations);
        if (!report_.converged) ++r.newton_unconverged;
    }

private:
    PhysicsFrame physics_;
    NewtonSolver newton_;
    NewtonOptions options_;
    Material material_;
    NewtonReport report_;
    MatX3d out_;
};

}  // namespace

std::unique_ptr<Stepper> make_stepper(const RunSettings& s, Simulator& network, const std::vector<std::uint8_t>& pinned,
                                      bool friction, double contact_radius) {
    PB4U_CHECK(s.refine >= 0, "The number of refinement iterations must not be negative, not ", s.refine, ".");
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
