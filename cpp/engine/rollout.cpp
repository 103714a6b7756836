#include "pb4u/simulator.hpp"

#include <chrono>

namespace pb4u {

Rollout simulate(Simulator& sim, ConstRef<MatX3> start, int frames, const FrameParams& params,
                 const std::vector<MatX3>& body_frames, ConstRef<MatX3i> body_faces, const FrameStep& step) {
    PB4U_CHECK(frames >= 0, "The number of frames must not be negative.");
    PB4U_CHECK(start.rows() == sim.num_vertices(), "The start positions have ", start.rows(),
               " rows; the garment has ", sim.num_vertices(), " vertices.");
    Rollout out;
    MatX3 x = start;
    std::unique_ptr<BodyQuery> query;
    if (!body_frames.empty()) {
        query = std::make_unique<BodyQuery>(body_frames.front(), body_faces);
        out.push_out = push_out(*query, x, sim.topology().edges, sim.rest_geometry().edge_lengths, 2e-3f);
    }
    if (sim.has_pins()) sim.set_pin_targets(x);
    sim.reset_guard();
    MatX3 prev = x, next(x.rows(), 3);
    out.positions.reserve(static_cast<size_t>(frames) + 1);
    out.positions.push_back(x);
    const auto frame = [&](int t) -> const MatX3& {
        return body_frames[static_cast<size_t>(std::min<int>(t, static_cast<int>(body_frames.size()) - 1))];
    };
    for (int t = 0; t < frames; ++t) {
        BodyFrame body;
        if (query) {
            // a still body (one frame) keeps the index built once
            if (t > 0 && t < static_cast<int>(body_frames.size())) query->update(frame(t));
            const MatX3& next_frame = frame(t + 1);
            body = BodyFrame(query.get(), next_frame.data(), static_cast<Index>(next_frame.rows()));
        }
        const auto started = std::chrono::steady_clock::now();
        try {
            if (step) {
                step(x, prev, params, body, next);
            } else {
                sim.step(x, prev, params, body, next);
            }
        } catch (DivergenceError& e) {
            e.frame = t + 1;
            throw;
        }
        prev.swap(x);
        x.swap(next);
        out.positions.push_back(x);
        if (step) {
            StageTimes wall;
            wall.ms.fill(-1.0);
            wall.total_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - started).count();
            out.timings.push_back(wall);
        } else {
            out.timings.push_back(sim.last_timings());
        }
        out.world_edges.push_back(sim.last_world_edges());
    }
    return out;
}

}  // namespace pb4u
