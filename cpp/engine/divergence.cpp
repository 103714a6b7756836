#include "pb4u/divergence.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace pb4u {

namespace {
std::string divergence_message(DivergenceError::Reason reason, double value, double limit, Index vertex, int steps) {
    switch (reason) {
        case DivergenceError::Reason::NonFinite:
            return detail::concat("The simulation diverged: vertex ", vertex, " became infinite or NaN.");
        case DivergenceError::Reason::Stretch:
            return detail::concat("The simulation diverged: an edge at vertex ", vertex, " stretched to ", value,
                                  " times its rest length (limit ", limit, ").");
        case DivergenceError::Reason::Drift:
            return detail::concat("The simulation diverged: the garment has stayed stretched past ", limit,
                                  " times its rest length for ", steps, " frames in a row (now ", value, " at vertex ",
                                  vertex, ").");
        case DivergenceError::Reason::Speed:
            break;
    }
    return detail::concat("The simulation diverged: vertex ", vertex, " moved at ", value, " m/s (limit ", limit, " m/s).");
}
}  // namespace

DivergenceError::DivergenceError(Reason why, double measured, double bound, Index where, int in_a_row)
    : Error(divergence_message(why, measured, bound, where, in_a_row)),
      reason(why),
      value(measured),
      limit(bound),
      vertex(where),
      steps(in_a_row) {}

GuardEdges GuardEdges::of(ConstRef<MatX3> rest, const Topology& topology) {
    const MatX2i& all = topology.edges;
    double mean = 0;
    std::vector<double> len(static_cast<size_t>(all.rows()));
    for (Index e = 0; e < all.rows(); ++e) {
        len[static_cast<size_t>(e)] = (rest.row(all(e, 1)) - rest.row(all(e, 0))).cast<double>().norm();
        mean += len[static_cast<size_t>(e)];
    }
    mean /= static_cast<double>(std::max<Eigen::Index>(1, all.rows()));
    std::vector<Index> keep;
    for (Index e = 0; e < all.rows(); ++e) {
        if (len[static_cast<size_t>(e)] >= 0.01 * mean && len[static_cast<size_t>(e)] > 0) keep.push_back(e);
    }
    GuardEdges g;
    g.edges.resize(static_cast<Index>(keep.size()), 2);
    g.rest_length.resize(static_cast<Index>(keep.size()));
    for (size_t k = 0; k < keep.size(); ++k) {
        g.edges.row(static_cast<Index>(k)) = all.row(keep[k]);
        g.rest_length[static_cast<Index>(k)] = static_cast<Scalar>(len[static_cast<size_t>(keep[k])]);
    }
    return g;
}

StepHealth measure_step(const GuardEdges& guard, ConstRef<MatX3> x_next, ConstRef<MatX3> x_t, double dt) {
    StepHealth h;
    const Index V = static_cast<Index>(x_next.rows());
    double speed2 = 0;
    for (Index i = 0; i < V; ++i) {
        const Scalar x = x_next(i, 0), y = x_next(i, 1), z = x_next(i, 2);
        if (!(std::isfinite(x) && std::isfinite(y) && std::isfinite(z))) {
            h.nonfinite_vertex = i;
            return h;
        }
        const double d2 = (x_next.row(i) - x_t.row(i)).cast<double>().squaredNorm();
        if (d2 > speed2) {
            speed2 = d2;
            h.speed_vertex = i;
        }
    }
    h.max_speed = std::sqrt(speed2) / dt;
    for (Index e = 0; e < guard.edges.rows(); ++e) {
        const Index a = guard.edges(e, 0), b = guard.edges(e, 1);
        const double ratio = static_cast<double>((x_next.row(b) - x_next.row(a)).norm() / guard.rest_length[e]);
        if (ratio > h.max_stretch) {
            h.max_stretch = ratio;
            h.stretch_vertex = a;
        }
    }
    return h;
}

void check_step(const StepHealth& h, const DivergenceLimits& limits) {
    using R = DivergenceError::Reason;
    if (h.nonfinite_vertex >= 0) throw DivergenceError(R::NonFinite, std::nan(""), std::nan(""), h.nonfinite_vertex);
    if (limits.max_stretch > 0 && h.max_stretch > limits.max_stretch) {
        throw DivergenceError(R::Stretch, h.max_stretch, limits.max_stretch, h.stretch_vertex);
    }
    if (limits.max_speed > 0 && h.max_speed > limits.max_speed) {
        throw DivergenceError(R::Speed, h.max_speed, limits.max_speed, h.speed_vertex);
    }
}

DivergenceGuard::DivergenceGuard(const DivergenceLimits& limits) : limits_(limits) {
    PB4U_CHECK(limits.max_stretch >= 0 && limits.max_speed >= 0 && limits.drift_stretch >= 0 && limits.drift_frames >= 0,
               "The divergence limits must not be negative (0 turns one off).");
    PB4U_CHECK(limits.drift_stretch == 0 || limits.drift_stretch >= 1,
               "The drift stretch is a ratio of lengths and must be at least 1 (0 turns it off), not ",
               limits.drift_stretch, ".");
}

void DivergenceGuard::check(const StepHealth& h) {
    check_step(h, limits_);
    const bool drifting = limits_.drift_stretch > 0 && limits_.drift_frames > 0;
    streak_ = drifting && h.max_stretch > limits_.drift_stretch ? streak_ + 1 : 0;
    if (drifting && streak_ >= limits_.drift_frames) {
        throw DivergenceError(DivergenceError::Reason::Drift, h.max_stretch, limits_.drift_stretch, h.stretch_vertex,
                              streak_);
    }
}

}  // namespace pb4u
