#pragma once
// The simulator's working state and its stages (internal): shared by the constructor and the step
// (simulator.cpp) and the network stages (stages.cpp).
#include <algorithm>
#include <chrono>
#include <cmath>

#include "../core/clock.hpp"
#include "pb4u/error.hpp"
#include "pb4u/simulator.hpp"
#include "pb4u/threads.hpp"
#include "../core/parallel.hpp"

namespace pb4u {
namespace engine_detail {

using detail::Clock;
using detail::ms_since;

/// Rows per block of a dense layer: the blocks' GEMM buffers stay on the stack (no allocation).
constexpr Index kBlockRows = 256;

using detail::parallel_for;

inline int max_threads() { return has_openmp() ? num_threads() : 1; }

/// Material values mapped to [0, 1] in the training ranges (features.py material_values).
inline std::array<double, 4> material_values(const Material& m) {
    const MaterialRanges r;
    auto log_unit = [](double v, double lo, double hi) { return (std::log(v) - std::log(lo)) / (std::log(hi) - std::log(lo)); };
    return {log_unit(m.mu, r.mu_min, r.mu_max), (m.lambda - r.lambda_min) / (r.lambda_max - r.lambda_min),
            log_unit(m.bending, r.bending_min, r.bending_max), (m.density - r.density_min) / (r.density_max - r.density_min)};
}

inline double mlp_flops(const Mlp& m, double rows) {
    double f = 0;
    for (const Dense& d : m.layers) f += 2.0 * rows * d.inputs() * d.outputs();
    return f;
}

/// Per-thread working memory of the blocked layers.
struct Scratch {
    MatR z, t, y, g;
};

inline void normalize_columns(Eigen::Ref<MatR> rows, const NormalizerStats& stats) {
    for (Index i = 0; i < rows.rows(); ++i) {
        for (Index k = 0; k < rows.cols(); ++k) rows(i, k) = (rows(i, k) - stats.mean[k]) / stats.std[k];
    }
}

}  // namespace engine_detail

using namespace engine_detail;   // NOLINT: internal header of the engine only

struct Simulator::Impl {
    Network net;
    Topology topo;
    RestGeometry geo;
    MatX3 rest;
    SimulatorOptions options;
    UpdateScaling scaling = UpdateScaling::Vertex;
    int k = 0;
    Index V = 0, E2 = 0, F = 0, C = 0;
    VecX scale;                              // (V) update scale S_i
    int parametrisation = 1;                 // of the weights (ModelConfig::parametrisation)
    VecX log_scale, log_area;                // (V) log S_i and log of the vertex area (parametrisation 2)
    // ModelConfig::supported_base: each vertex's connected piece, each vertex's rest area, each
    // piece's area and, per step, the area of it near the body (world edges)
    VecXi piece;
    std::vector<double> vertex_area, piece_area, piece_touching;
    VecXi vertex_face_offsets, vertex_faces; // faces of each vertex, increasing
    MatX3 rest_direction;                    // (2E×3) X_sr / |X_sr|
    VecX rest_length;                        // (2E) max(|X_sr|, 1e-12)
    std::vector<Index> edge_chunks;          // vertex boundaries: chunks of ≤ kBlockRows directed edges
    Index max_chunk_edges = 0;

    MatR node_raw, edge_raw, world_raw;
    MatR h0, h, a, a_next, e, gates, w, proj, agg_e, wproj, msg_fixed, decoded;
    MatX3 face_normals, normals, update;
    std::vector<SurfacePoint> contacts;
    VecXi world_vertex, world_of_vertex;
    MatX3 world_point, world_next, world_normal;
    Index W = 0;
    std::vector<std::uint8_t> pinned;
    MatX3 pin_targets;
    bool any_pin = false;
    std::vector<Scratch> scratch;
    bool tracing = false;
    std::map<std::string, MatR> trace;
    StageTimes times;
    GuardEdges guard;
    DivergenceGuard divergence;
    StepHealth health;

    void record(const std::string& name, const MatR& m) {
        if (tracing) trace[name] = m;
    }
    template <class M>
    void record_any(const std::string& name, const M& m) {
        if (tracing) trace[name] = m.template cast<Scalar>();
    }

    void ensure_scratch() {
        const int n = max_threads();
        const Index rows = std::max(kBlockRows, max_chunk_edges);
        const Index cols = std::max<Index>(C, 3);
        if (static_cast<int>(scratch.size()) >= n) return;
        scratch.resize(static_cast<size_t>(n));
        for (Scratch& s : scratch) {
            if (s.z.rows() == rows) continue;
            s.z.resize(rows, cols);
            s.t.resize(rows, cols);
            s.y.resize(rows, cols);
            s.g.resize(rows, cols);
        }
    }

    Index row_blocks(Index rows) const { return (rows + kBlockRows - 1) / kBlockRows; }

    /// out = mlp(in) for all rows, in blocks, in parallel (an MLP whose input is one matrix).
    void run_mlp(const Mlp& mlp, const MatR& in, Index rows, MatR& out) {
        parallel_for(row_blocks(rows), [&](Index b, int tid) {
            Scratch& s = scratch[static_cast<size_t>(tid)];
            const Index r0 = b * kBlockRows, n = std::min(kBlockRows, rows - r0);
            auto z = s.z.topLeftCorner(n, mlp.hidden());
            kernels::dense(mlp.layers[0], in.middleRows(r0, n), z);
            kernels::mlp_tail(mlp, z, s.t.topLeftCorner(n, mlp.hidden()), out.middleRows(r0, n));
        });
    }

    /// out = h · [P0 | P1] for the split first layer of an edge-like MLP (V×2C).
    void project_pair(const MatR& p0, const MatR& p1, const MatR& x) {
        parallel_for(row_blocks(V), [&](Index b, int) {
            const Index r0 = b * kBlockRows, n = std::min(kBlockRows, V - r0);
            kernels::gemm_set(x.middleRows(r0, n), p0, proj.block(r0, 0, n, C));
            kernels::gemm_set(x.middleRows(r0, n), p1, proj.block(r0, C, n, C));
        });
    }

    void compute_contact(ConstRef<MatX3> x, const BodyFrame& body);
    void compute_features(ConstRef<MatX3> x, ConstRef<MatX3> x_prev, const FrameParams& p);
    void encode();
    /// a_next_i = LN(γ a_i + s_i) for the receivers of one chunk, s already in `sums` (chunk rows).
    void finish_propagation_rows(Index v0, Index v1, const MatR& sums_rows, Index sum_row0);
    /// One gated propagation step for receivers [v0, v1): a'_i = LN(γ a_i + Σ_j g_ij ⊙ a_j), the sum
    /// over the receiver's edges in edge order from zero, as torch's index_add. CW is the latent
    /// width when known at compile time (Eigen then keeps the sums in SIMD registers), or Dynamic.
    template <int CW>
    void gated_rows(Index v0, Index v1, Scalar gamma);
    void propagate();
    void mgn_layer(const Network::Layer& layer, int index);
    void decode(const FrameParams& p);
};

}  // namespace pb4u
