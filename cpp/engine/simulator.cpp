#include "pb4u/simulator.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>

#include "pb4u/error.hpp"
#include "pb4u/mesh.hpp"
#include "pb4u/threads.hpp"
#include "../core/parallel.hpp"

// Every operation below mirrors python/pb4u/model.py and python/pb4u/features.py in float32 and in
// the same order of summation where the order is defined (sums over a receiver's edges, over a
// vertex's faces), so that the engine and the reference agree to rounding.

namespace pb4u {
namespace {

using Clock = std::chrono::steady_clock;

/// Rows per block of a dense layer: the blocks' GEMM buffers stay on the stack (no allocation).
constexpr Index kBlockRows = 256;

double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

using detail::parallel_for;

int max_threads() { return has_openmp() ? num_threads() : 1; }

/// Material values mapped to [0, 1] in the training ranges (features.py material_values).
std::array<double, 4> material_values(const Material& m) {
    const MaterialRanges r;
    auto log_unit = [](double v, double lo, double hi) { return (std::log(v) - std::log(lo)) / (std::log(hi) - std::log(lo)); };
    return {log_unit(m.mu, r.mu_min, r.mu_max), (m.lambda - r.lambda_min) / (r.lambda_max - r.lambda_min),
            log_unit(m.bending, r.bending_min, r.bending_max), (m.density - r.density_min) / (r.density_max - r.density_min)};
}

double mlp_flops(const Mlp& m, double rows) {
    double f = 0;
    for (const Dense& d : m.layers) f += 2.0 * rows * d.inputs() * d.outputs();
    return f;
}

/// Per-thread working memory of the blocked layers.
struct Scratch {
    MatR z, t, y, g;
};

void normalize_columns(Eigen::Ref<MatR> rows, const NormalizerStats& stats) {
    for (Index i = 0; i < rows.rows(); ++i) {
        for (Index k = 0; k < rows.cols(); ++k) rows(i, k) = (rows(i, k) - stats.mean[k]) / stats.std[k];
    }
}

}  // namespace

const char* stage_name(Stage stage) {
    switch (stage) {
        case Stage::Features: return "features";
        case Stage::Contact: return "contact";
        case Stage::Encoders: return "encoders";
        case Stage::Propagation: return "propagation";
        case Stage::Mgn: return "mgn";
        case Stage::Decoder: return "decoder";
        case Stage::Integrate: return "integrate";
        default: return "unknown";
    }
}

struct Simulator::Impl {
    Network net;
    Topology topo;
    RestGeometry geo;
    MatX3 rest;
    SimulatorOptions options;
    std::string scaling;
    int k = 0;
    Index V = 0, E2 = 0, F = 0, C = 0;
    VecX scale;                              // (V) update scale S_i
    int parametrisation = 1;                 // of the weights (ModelConfig::parametrisation)
    VecX log_scale, log_area;                // (V) log S_i and log of the vertex area (parametrisation 2)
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

    void compute_contact(ConstRef<MatX3> x, const BodyFrame& body) {
        W = 0;
        if (body.now == nullptr) {
            contacts.clear();
            return;
        }
        body.now->closest(x, static_cast<Scalar>(net.config.contact_radius), contacts);
        const auto bnext = body.next_positions();
        for (Index i = 0; i < V; ++i) {
            const SurfacePoint& c = contacts[static_cast<size_t>(i)];
            if (!c.found()) {
                world_of_vertex[i] = -1;
                continue;
            }
            world_of_vertex[i] = W;
            world_vertex[W] = i;
            world_point.row(W) = c.point.transpose();
            world_next.row(W) = body.now->interpolate(bnext, c).transpose();
            world_normal.row(W) = c.normal.transpose();
            ++W;
        }
    }

    void compute_features(ConstRef<MatX3> x, ConstRef<MatX3> x_prev, const FrameParams& p) {
        const auto mat = material_values(p.material);
        const Scalar dt = static_cast<Scalar>(p.dt);
        // face normals, then per vertex over its faces in increasing order (torch's index_add order)
        parallel_for(row_blocks(F), [&](Index b, int) {
            const Index f1 = std::min(F, (b + 1) * kBlockRows);
            for (Index f = b * kBlockRows; f < f1; ++f) {
                const Vec3 x0 = x.row(topo.faces(f, 0)).transpose();
                const Vec3 u = x.row(topo.faces(f, 1)).transpose() - x0;
                const Vec3 v = x.row(topo.faces(f, 2)).transpose() - x0;
                face_normals.row(f) << u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0];
            }
        });
        const std::array<Scalar, 6> constants = {dt,
                                                 static_cast<Scalar>(mat[0]),
                                                 static_cast<Scalar>(mat[1]),
                                                 static_cast<Scalar>(mat[2]),
                                                 static_cast<Scalar>(mat[3]),
                                                 static_cast<Scalar>(p.friction)};
        const Vec3 acc = p.acceleration.cast<Scalar>();
        const bool invariant = parametrisation == 2;
        // parametrisation 2: velocities relative to the garment's mean velocity (summed in double,
        // as the reference does), so that a uniform motion changes no input
        Vec3 mean_velocity = Vec3::Zero();
        if (invariant) {
            Vec3d sum = Vec3d::Zero();
            for (Index i = 0; i < V; ++i) {
                for (int c = 0; c < 3; ++c) sum[c] += static_cast<double>(x(i, c) - x_prev(i, c));
            }
            mean_velocity = (sum / static_cast<double>(V)).cast<Scalar>();
        }
        const double log_density = invariant ? std::log(p.material.density) : 0.0;
        parallel_for(row_blocks(V), [&](Index b, int) {
            const Index v1 = std::min(V, (b + 1) * kBlockRows);
            for (Index i = b * kBlockRows; i < v1; ++i) {
                Vec3 n = Vec3::Zero();
                for (Index q = vertex_face_offsets[i]; q < vertex_face_offsets[i + 1]; ++q) {
                    n += face_normals.row(vertex_faces[q]).transpose();
                }
                const Scalar len = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
                n = len > 0 ? Vec3(n / std::max(len, Scalar(1e-30f))) : Vec3::Zero();
                normals.row(i) = n.transpose();
                Scalar* r = node_raw.row(i).data();
                for (int c = 0; c < 3; ++c) r[c] = (x(i, c) - x_prev(i, c)) - mean_velocity[c];
                for (int c = 0; c < 3; ++c) r[3 + c] = n[c];
                for (int c = 0; c < 3; ++c) r[6 + c] = acc[c];
                for (int c = 0; c < 6; ++c) r[9 + c] = constants[static_cast<size_t>(c)];
                r[15] = pinned[static_cast<size_t>(i)] ? Scalar(1) : Scalar(0);
                if (invariant) {
                    r[16] = log_scale[i];
                    r[17] = static_cast<Scalar>(log_density + static_cast<double>(log_area[i]));
                }
            }
        });
        parallel_for(row_blocks(E2), [&](Index b, int) {
            const Index j1 = std::min(E2, (b + 1) * kBlockRows);
            for (Index j = b * kBlockRows; j < j1; ++j) {
                const Index s = topo.senders[j], r = topo.receivers[j];
                const Vec3 d = x.row(s).transpose() - x.row(r).transpose();
                const Scalar len = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
                Scalar* o = edge_raw.row(j).data();
                const Scalar safe = std::max(len, Scalar(1e-12f));
                for (int c = 0; c < 3; ++c) o[c] = d[c] / safe;
                for (int c = 0; c < 3; ++c) o[3 + c] = rest_direction(j, c);
                o[6] = len / rest_length[j];
                for (int c = 0; c < 4; ++c) o[7 + c] = constants[static_cast<size_t>(c)];
                if (invariant) {
                    for (int c = 0; c < 3; ++c) {
                        o[11 + c] = ((x(s, c) - x_prev(s, c)) - (x(r, c) - x_prev(r, c))) / rest_length[j];
                    }
                }
            }
        });
        for (Index q = 0; q < W; ++q) {
            const Index i = world_vertex[q];
            Scalar* o = world_raw.row(q).data();
            const Vec3 xi = x.row(i).transpose();
            const Vec3 now = xi - world_point.row(q).transpose();
            // parametrisation 2: where coasting would take the vertex, against the body point at t+1
            const Vec3 ahead = invariant ? Vec3(xi + (xi - x_prev.row(i).transpose())) : xi;
            const Vec3 nxt = ahead - world_next.row(q).transpose();
            for (int c = 0; c < 3; ++c) o[c] = now[c];
            o[3] = std::sqrt(now[0] * now[0] + now[1] * now[1] + now[2] * now[2]);
            for (int c = 0; c < 3; ++c) o[4 + c] = nxt[c];
            o[7] = std::sqrt(nxt[0] * nxt[0] + nxt[1] * nxt[1] + nxt[2] * nxt[2]);
            o[8] = dt;
            for (int c = 0; c < 3; ++c) o[9 + c] = world_normal(q, c);
        }
        if (tracing) {
            record("node_features", node_raw);
            record("edge_features", edge_raw);
            trace["world_features"] = world_raw.topRows(W);
            MatR wv(W, 1);
            for (Index q = 0; q < W; ++q) wv(q, 0) = static_cast<Scalar>(world_vertex[q]);
            trace["world_vertex"] = wv;
        }
        normalize_columns(node_raw, net.node_norm);
        normalize_columns(edge_raw, net.edge_norm);
        normalize_columns(world_raw.topRows(W), net.world_norm);
    }

    void encode() {
        run_mlp(net.node_encoder, node_raw, V, h0);
        run_mlp(net.edge_encoder, edge_raw, E2, e);
        if (W > 0) run_mlp(net.world_encoder, world_raw, W, w);
        if (tracing) {
            record("node_latent", h0);
            record("edge_latent", e);
            trace["world_latent"] = w.topRows(W);
        }
    }

    /// a_next_i = LN(γ a_i + s_i) for the receivers of one chunk, s already in `sums` (chunk rows).
    void finish_propagation_rows(Index v0, Index v1, const MatR& sums_rows, Index sum_row0) {
        const Scalar gamma = static_cast<Scalar>(net.config.gamma);
        for (Index i = v0; i < v1; ++i) {
            const Scalar* ai = a.row(i).data();
            const Scalar* si = sums_rows.row(sum_row0 + i - v0).data();
            Scalar* o = a_next.row(i).data();
            for (Index c = 0; c < C; ++c) o[c] = gamma * ai[c] + si[c];
        }
        kernels::layer_norm(a_next.middleRows(v0, v1 - v0), net.propagation_norm_weight, net.propagation_norm_bias);
    }

    /// One gated propagation step for receivers [v0, v1): a'_i = LN(γ a_i + Σ_j g_ij ⊙ a_j), the sum
    /// over the receiver's edges in edge order from zero, as torch's index_add. CW is the latent
    /// width when known at compile time (Eigen then keeps the sums in SIMD registers), or Dynamic.
    template <int CW>
    void gated_rows(Index v0, Index v1, Scalar gamma) {
        using Row = Eigen::Array<Scalar, 1, CW>;
        using ConstMap = Eigen::Map<const Row>;
        const Index width = C;
        const ConstMap ln_w(net.propagation_norm_weight.data(), width), ln_b(net.propagation_norm_bias.data(), width);
        const Scalar inv_n = Scalar(1) / static_cast<Scalar>(width);
        Row acc(width);
        for (Index i = v0; i < v1; ++i) {
            acc.setZero();
            for (Index j = topo.receiver_offsets[i]; j < topo.receiver_offsets[i + 1]; ++j) {
                acc += ConstMap(gates.row(j).data(), width) * ConstMap(a.row(topo.senders[j]).data(), width);
            }
            acc = gamma * ConstMap(a.row(i).data(), width) + acc;
            // LayerNorm: vectorised tree sums (as torch's cascaded sums), centred variance
            const Scalar mean = acc.sum() * inv_n;
            acc -= mean;
            const Scalar inv = Scalar(1) / std::sqrt(acc.square().sum() * inv_n + kLayerNormEpsilon);
            Eigen::Map<Row>(a_next.row(i).data(), width) = acc * inv * ln_w + ln_b;
        }
    }

    void propagate() {
        if (!net.propagates()) {
            h = h0;
            return;
        }
        a = h0;
        const Index chunks = static_cast<Index>(edge_chunks.size()) - 1;
        if (net.config.propagation == "gated") {
            // gates once per frame: the edge latents do not change during propagation
            parallel_for(row_blocks(E2), [&](Index b, int) {
                const Index r0 = b * kBlockRows, n = std::min(kBlockRows, E2 - r0);
                auto g = gates.middleRows(r0, n);
                kernels::dense(net.gate, e.middleRows(r0, n), g);
                g.array() = Scalar(1) / (Scalar(1) + (-g.array()).exp());
            });
            if (tracing) record("gates", gates);
            for (int step = 0; step < k; ++step) {
                const Scalar gamma = static_cast<Scalar>(net.config.gamma);
                parallel_for(chunks, [&](Index c, int) {
                    const Index v0 = edge_chunks[static_cast<size_t>(c)], v1 = edge_chunks[static_cast<size_t>(c) + 1];
                    switch (C) {
                        case 16: gated_rows<16>(v0, v1, gamma); break;
                        case 32: gated_rows<32>(v0, v1, gamma); break;
                        case 64: gated_rows<64>(v0, v1, gamma); break;
                        case 128: gated_rows<128>(v0, v1, gamma); break;
                        default: gated_rows<Eigen::Dynamic>(v0, v1, gamma); break;
                    }
                });
                a.swap(a_next);
            }
        } else {
            // edge_mlp: the e part of f_m's first layer is fixed during propagation
            const Mlp& m = net.message;
            parallel_for(row_blocks(E2), [&](Index b, int) {
                const Index r0 = b * kBlockRows, n = std::min(kBlockRows, E2 - r0);
                auto out = msg_fixed.middleRows(r0, n);
                out.rowwise() = m.layers[0].bias;
                kernels::gemm_acc(e.middleRows(r0, n), m.first_parts[1], out);
            });
            for (int step = 0; step < k; ++step) {
                project_pair(m.first_parts[0], m.first_parts[2], a);  // (a_s part | a_r part)
                parallel_for(chunks, [&](Index c, int tid) {
                    Scratch& s = scratch[static_cast<size_t>(tid)];
                    const Index v0 = edge_chunks[static_cast<size_t>(c)], v1 = edge_chunks[static_cast<size_t>(c) + 1];
                    const Index j0 = topo.receiver_offsets[v0], n = topo.receiver_offsets[v1] - j0;
                    auto z = s.z.topLeftCorner(n, m.hidden());
                    for (Index j = 0; j < n; ++j) {
                        z.row(j) = msg_fixed.row(j0 + j) + proj.block(topo.senders[j0 + j], 0, 1, C) +
                                   proj.block(topo.receivers[j0 + j], C, 1, C);
                    }
                    auto msg = s.y.topLeftCorner(n, C);
                    kernels::mlp_tail(m, z, s.t.topLeftCorner(n, m.hidden()), msg);
                    // sum each receiver's messages (in edge order) into rows of s.g
                    for (Index i = v0; i < v1; ++i) {
                        Scalar* acc = s.g.row(i - v0).data();
                        std::fill(acc, acc + C, Scalar(0));
                        for (Index j = topo.receiver_offsets[i]; j < topo.receiver_offsets[i + 1]; ++j) {
                            const Scalar* mj = msg.row(j - j0).data();
                            for (Index q = 0; q < C; ++q) acc[q] += mj[q];
                        }
                    }
                    finish_propagation_rows(v0, v1, s.g, 0);
                });
                a.swap(a_next);
            }
        }
        if (tracing) record("propagated", a);
        // one update from [h0, a]
        const Mlp& u = net.update;
        parallel_for(row_blocks(V), [&](Index b, int tid) {
            Scratch& s = scratch[static_cast<size_t>(tid)];
            const Index r0 = b * kBlockRows, n = std::min(kBlockRows, V - r0);
            auto z = s.z.topLeftCorner(n, u.hidden());
            z.rowwise() = u.layers[0].bias;
            kernels::gemm_acc(h0.middleRows(r0, n), u.first_parts[0], z);
            kernels::gemm_acc(a.middleRows(r0, n), u.first_parts[1], z);
            kernels::mlp_tail(u, z, s.t.topLeftCorner(n, u.hidden()), h.middleRows(r0, n));
        });
        if (tracing) record("updated", h);
    }

    void mgn_layer(const Network::Layer& layer, int index) {
        const Index chunks = static_cast<Index>(edge_chunks.size()) - 1;
        // edges: e += f_e([h_r, h_s, e]); then Σ_j e_ij per receiver (edges are grouped by receiver)
        project_pair(layer.edge.first_parts[0], layer.edge.first_parts[1], h);
        parallel_for(chunks, [&](Index c, int tid) {
            Scratch& s = scratch[static_cast<size_t>(tid)];
            const Index v0 = edge_chunks[static_cast<size_t>(c)], v1 = edge_chunks[static_cast<size_t>(c) + 1];
            const Index j0 = topo.receiver_offsets[v0], n = topo.receiver_offsets[v1] - j0;
            const Mlp& m = layer.edge;
            auto ec = e.middleRows(j0, n);
            auto z = s.z.topLeftCorner(n, m.hidden());
            for (Index j = 0; j < n; ++j) {
                z.row(j) = m.layers[0].bias + proj.block(topo.receivers[j0 + j], 0, 1, C) +
                           proj.block(topo.senders[j0 + j], C, 1, C);
            }
            kernels::gemm_acc(ec, m.first_parts[2], z);
            auto y = s.y.topLeftCorner(n, C);
            kernels::mlp_tail(m, z, s.t.topLeftCorner(n, m.hidden()), y);
            ec += y;
            for (Index i = v0; i < v1; ++i) {
                Scalar* acc = agg_e.row(i).data();
                std::fill(acc, acc + C, Scalar(0));
                for (Index j = topo.receiver_offsets[i]; j < topo.receiver_offsets[i + 1]; ++j) {
                    const Scalar* ej = e.row(j).data();
                    for (Index q = 0; q < C; ++q) acc[q] += ej[q];
                }
            }
        });
        // world edges: w += f_w([h_i, w]); their node-MLP contribution w · P2
        const Mlp& nm = layer.node;
        if (W > 0) {
            const Mlp& m = layer.world;
            parallel_for(row_blocks(W), [&](Index b, int tid) {
                Scratch& s = scratch[static_cast<size_t>(tid)];
                const Index r0 = b * kBlockRows, n = std::min(kBlockRows, W - r0);
                auto g = s.g.topLeftCorner(n, C);
                for (Index q = 0; q < n; ++q) g.row(q) = h.row(world_vertex[r0 + q]);
                auto z = s.z.topLeftCorner(n, m.hidden());
                auto wc = w.middleRows(r0, n);
                z.rowwise() = m.layers[0].bias;
                kernels::gemm_acc(g, m.first_parts[0], z);
                kernels::gemm_acc(wc, m.first_parts[1], z);
                auto y = s.y.topLeftCorner(n, C);
                kernels::mlp_tail(m, z, s.t.topLeftCorner(n, m.hidden()), y);
                wc += y;
                kernels::gemm_set(wc, nm.first_parts[2], wproj.middleRows(r0, n));
            });
        }
        // nodes: h += f_v([h, Σe, Σw])
        parallel_for(row_blocks(V), [&](Index b, int tid) {
            Scratch& s = scratch[static_cast<size_t>(tid)];
            const Index r0 = b * kBlockRows, n = std::min(kBlockRows, V - r0);
            auto hc = h.middleRows(r0, n);
            auto z = s.z.topLeftCorner(n, nm.hidden());
            z.rowwise() = nm.layers[0].bias;
            if (W > 0) {
                for (Index q = 0; q < n; ++q) {
                    const Index widx = world_of_vertex[r0 + q];
                    if (widx >= 0) z.row(q) += wproj.row(widx);
                }
            }
            kernels::gemm_acc(hc, nm.first_parts[0], z);
            kernels::gemm_acc(agg_e.middleRows(r0, n), nm.first_parts[1], z);
            auto y = s.y.topLeftCorner(n, C);
            kernels::mlp_tail(nm, z, s.t.topLeftCorner(n, nm.hidden()), y);
            hc += y;
        });
        if (tracing) {
            const std::string p = "mgn." + std::to_string(index) + ".";
            record(p + "node", h);
            record(p + "edge", e);
            trace[p + "world"] = w.topRows(W);
        }
    }

    void decode(const FrameParams& p) {
        const Mlp& d = net.decoder;
        parallel_for(row_blocks(V), [&](Index b, int tid) {
            Scratch& s = scratch[static_cast<size_t>(tid)];
            const Index r0 = b * kBlockRows, n = std::min(kBlockRows, V - r0);
            auto z = s.z.topLeftCorner(n, d.hidden());
            kernels::dense(d.layers[0], h.middleRows(r0, n), z);
            kernels::mlp_tail(d, z, s.t.topLeftCorner(n, d.hidden()), decoded.middleRows(r0, n));
        });
        if (parametrisation == 2) {
            // the residual to the external acceleration, in metres per frame
            const Scalar out_scale = static_cast<Scalar>(net.config.output_scale);
            const Scalar dt2 = static_cast<Scalar>(p.dt * p.dt);
            const Vec3 external = p.acceleration.cast<Scalar>() * dt2;
            for (Index i = 0; i < V; ++i) {
                for (int c = 0; c < 3; ++c) update(i, c) = external[c] + (decoded(i, c) * out_scale) * scale[i];
            }
        } else {
            const Scalar factor = static_cast<Scalar>(net.config.output_scale * p.dt * p.dt);
            for (Index i = 0; i < V; ++i) {
                for (int c = 0; c < 3; ++c) update(i, c) = decoded(i, c) * factor * scale[i];
            }
        }
        if (tracing) {
            record("decoded", decoded);
            record_any("update", update);
        }
    }
};

Simulator::Simulator(const Weights& weights, ConstRef<MatX3> rest, ConstRef<MatX3i> faces, SimulatorOptions options)
    : impl_(std::make_unique<Impl>()) {
    Impl& s = *impl_;
    PB4U_CHECK(rest.rows() > 0 && faces.rows() > 0, "The garment has no ", rest.rows() == 0 ? "vertices" : "triangles",
               "; there is nothing to simulate.");
    validate_mesh(rest, faces, "garment");
    s.net = Network::from_weights(weights);
    s.options = options;
    s.rest = rest;
    s.topo = build_topology(static_cast<Index>(rest.rows()), faces);
    s.geo = pb4u::rest_geometry(rest, s.topo, 1.0);
    s.V = static_cast<Index>(rest.rows());
    s.F = s.topo.num_faces();
    s.E2 = static_cast<Index>(s.topo.senders.size());
    s.C = s.net.latent();
    PB4U_CHECK(s.geo.mean_edge_length > 0.0, "The garment's edges all have zero length.");
    PB4U_CHECK(options.k >= 0, "The number of propagation steps K must be positive, not ", options.k, ".");
    s.scaling = options.scaling.empty() ? s.net.config.scaling : options.scaling;
    PB4U_CHECK(s.scaling == "vertex" || s.scaling == "global" || s.scaling == "off", "Unknown update scaling '",
               s.scaling, "'; choose vertex, global or off.");
    const ModelConfig& cfg = s.net.config;
    if (!s.net.propagates()) {
        s.k = 0;
    } else if (options.k > 0) {
        s.k = options.k;
    } else if (cfg.fixed_k > 0) {
        s.k = cfg.fixed_k;
    } else {
        s.k = std::max(1, static_cast<int>(std::floor(cfg.k_base * cfg.l_base / s.geo.mean_edge_length + 1e-9)));
    }
    s.parametrisation = cfg.parametrisation;
    s.scale.resize(s.V);
    s.log_scale.resize(s.V);
    s.log_area.resize(s.V);
    for (Index i = 0; i < s.V; ++i) {
        double factor = 1.0;
        if (s.scaling == "vertex") {
            factor = static_cast<double>(s.geo.vertex_edge_lengths[i]) / cfg.l_base;
        } else if (s.scaling == "global") {
            factor = s.geo.mean_edge_length / cfg.l_base;
        }
        s.scale[i] = static_cast<Scalar>(factor);
        s.log_scale[i] = static_cast<Scalar>(std::log(std::max(factor, 1e-30)));
        // rest_geometry with density 1 gives each vertex its area (mass = density · area)
        s.log_area[i] = static_cast<Scalar>(std::log(std::max(static_cast<double>(s.geo.vertex_masses[i]), 1e-30)));
    }
    // faces of each vertex in increasing order
    s.vertex_face_offsets = VecXi::Zero(s.V + 1);
    for (Index f = 0; f < s.F; ++f) {
        for (int c = 0; c < 3; ++c) ++s.vertex_face_offsets[s.topo.faces(f, c) + 1];
    }
    for (Index i = 0; i < s.V; ++i) s.vertex_face_offsets[i + 1] += s.vertex_face_offsets[i];
    s.vertex_faces.resize(3 * s.F);
    {
        VecXi fill = s.vertex_face_offsets.head(s.V);
        for (Index f = 0; f < s.F; ++f) {
            for (int c = 0; c < 3; ++c) s.vertex_faces[fill[s.topo.faces(f, c)]++] = f;
        }
    }
    s.rest_direction.resize(s.E2, 3);
    s.rest_length.resize(s.E2);
    for (Index j = 0; j < s.E2; ++j) {
        const Vec3 d = rest.row(s.topo.senders[j]).transpose() - rest.row(s.topo.receivers[j]).transpose();
        const Scalar len = std::max(std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]), Scalar(1e-12f));
        s.rest_direction.row(j) = (d / len).transpose();
        s.rest_length[j] = len;
    }
    // chunks of receivers holding at most kBlockRows directed edges (more only for one huge vertex)
    s.edge_chunks.push_back(0);
    Index in_chunk = 0;
    for (Index i = 0; i < s.V; ++i) {
        const Index deg = s.topo.receiver_offsets[i + 1] - s.topo.receiver_offsets[i];
        if (in_chunk > 0 && (in_chunk + deg > kBlockRows || i - s.edge_chunks.back() >= kBlockRows)) {
            s.edge_chunks.push_back(i);
            in_chunk = 0;
        }
        in_chunk += deg;
        s.max_chunk_edges = std::max(s.max_chunk_edges, in_chunk);
    }
    s.edge_chunks.push_back(s.V);

    const Index C = s.C;
    const FeatureWidths widths = feature_widths(cfg);
    s.node_raw.resize(s.V, widths.node);
    s.edge_raw.resize(s.E2, widths.edge);
    s.world_raw.resize(s.V, widths.world);
    for (MatR* m : {&s.h0, &s.h, &s.a, &s.a_next, &s.w, &s.agg_e, &s.wproj}) m->resize(s.V, C);
    s.e.resize(s.E2, C);
    if (cfg.propagation == "gated") s.gates.resize(s.E2, C);
    if (cfg.propagation == "edge_mlp") s.msg_fixed.resize(s.E2, C);
    s.proj.resize(s.V, 2 * C);
    s.decoded.resize(s.V, 3);
    s.face_normals.resize(s.F, 3);
    s.normals.resize(s.V, 3);
    s.update.resize(s.V, 3);
    s.contacts.reserve(static_cast<size_t>(s.V));
    s.world_vertex.resize(s.V);
    s.world_of_vertex = VecXi::Constant(s.V, -1);
    s.world_point.resize(s.V, 3);
    s.world_next.resize(s.V, 3);
    s.world_normal.resize(s.V, 3);
    s.pinned.assign(static_cast<size_t>(s.V), 0);
    s.pin_targets = rest;
    for (double& t : s.times.ms) t = -1;
    s.guard = GuardEdges::of(rest, s.topo);
    s.divergence = DivergenceGuard(options.divergence);
}

Simulator::~Simulator() = default;
Simulator::Simulator(Simulator&&) noexcept = default;
Simulator& Simulator::operator=(Simulator&&) noexcept = default;

void Simulator::set_pins(const std::vector<std::uint8_t>& mask, ConstRef<MatX3> targets) {
    Impl& s = *impl_;
    PB4U_CHECK(static_cast<Index>(mask.size()) == s.V, "The pin mask has ", mask.size(), " entries; the garment has ",
               s.V, " vertices.");
    set_pin_targets(targets);
    s.pinned.assign(mask.begin(), mask.end());
    s.any_pin = std::any_of(mask.begin(), mask.end(), [](std::uint8_t m) { return m != 0; });
}

void Simulator::set_pin_targets(ConstRef<MatX3> targets) {
    Impl& s = *impl_;
    PB4U_CHECK(targets.rows() == s.V, "The pin targets have ", targets.rows(), " rows; the garment has ", s.V,
               " vertices.");
    PB4U_CHECK(targets.allFinite(), "The pin targets contain NaN or infinite values.");
    s.pin_targets = targets;
}

bool Simulator::has_pins() const { return impl_->any_pin; }

void Simulator::step(ConstRef<MatX3> x_t, ConstRef<MatX3> x_prev, const FrameParams& params, const BodyFrame& body,
                     Eigen::Ref<MatX3> x_next) {
    Impl& s = *impl_;
    PB4U_CHECK(x_t.rows() == s.V && x_prev.rows() == s.V && x_next.rows() == s.V, "The positions have ", x_t.rows(),
               ", ", x_prev.rows(), " and ", x_next.rows(), " rows; the garment has ", s.V, " vertices.");
    PB4U_CHECK(params.dt > 0 && std::isfinite(params.dt), "The time step must be positive, not ", params.dt, ".");
    PB4U_CHECK((body.now == nullptr) == (body.next == nullptr),
               "A body needs both its surface at t and its positions at t+1.");
    if (body.now != nullptr) {
        PB4U_CHECK(body.next_rows == body.now->num_vertices(), "The body at t+1 has ", body.next_rows,
                   " vertices; at t it has ", body.now->num_vertices(), ".");
    }
    s.ensure_scratch();
    if (s.tracing) s.trace.clear();
    for (double& t : s.times.ms) t = -1;
    const auto t_all = Clock::now();

    auto t0 = Clock::now();
    if (body.now != nullptr) {
        s.compute_contact(x_t, body);
        s.times.ms[static_cast<int>(Stage::Contact)] = ms_since(t0);
    } else {
        s.W = 0;
        s.contacts.clear();
    }
    t0 = Clock::now();
    s.compute_features(x_t, x_prev, params);
    s.times.ms[static_cast<int>(Stage::Features)] = ms_since(t0);
    t0 = Clock::now();
    s.encode();
    s.times.ms[static_cast<int>(Stage::Encoders)] = ms_since(t0);
    t0 = Clock::now();
    s.propagate();
    if (s.net.propagates()) s.times.ms[static_cast<int>(Stage::Propagation)] = ms_since(t0);
    t0 = Clock::now();
    for (size_t l = 0; l < s.net.layers.size(); ++l) s.mgn_layer(s.net.layers[l], static_cast<int>(l));
    if (!s.net.layers.empty()) s.times.ms[static_cast<int>(Stage::Mgn)] = ms_since(t0);
    t0 = Clock::now();
    s.decode(params);
    s.times.ms[static_cast<int>(Stage::Decoder)] = ms_since(t0);
    t0 = Clock::now();
    for (Index i = 0; i < s.V; ++i) {
        if (s.any_pin && s.pinned[static_cast<size_t>(i)]) {
            x_next.row(i) = s.pin_targets.row(i);
            continue;
        }
        for (int c = 0; c < 3; ++c) x_next(i, c) = (x_t(i, c) + (x_t(i, c) - x_prev(i, c))) + s.update(i, c);
    }
    s.health = measure_step(s.guard, x_next, x_t, params.dt);
    s.times.ms[static_cast<int>(Stage::Integrate)] = ms_since(t0);
    s.times.total_ms = ms_since(t_all);
    if (s.tracing) s.record_any("positions", x_next);
    s.divergence.check(s.health);
}

const MatX3& Simulator::last_update() const { return impl_->update; }
void Simulator::set_trace(bool on) {
    impl_->tracing = on;
    if (!on) impl_->trace.clear();
}
const std::map<std::string, MatR>& Simulator::trace() const { return impl_->trace; }
const StageTimes& Simulator::last_timings() const { return impl_->times; }
const StepHealth& Simulator::last_health() const { return impl_->health; }
void Simulator::reset_guard() { impl_->divergence.reset(); }
int Simulator::drift_streak() const { return impl_->divergence.streak(); }
int Simulator::steps() const { return impl_->k; }
const std::string& Simulator::scaling() const { return impl_->scaling; }
Index Simulator::last_world_edges() const { return impl_->W; }
const std::vector<SurfacePoint>& Simulator::last_contacts() const { return impl_->contacts; }
const Network& Simulator::network() const { return impl_->net; }
const Topology& Simulator::topology() const { return impl_->topo; }
const RestGeometry& Simulator::rest_geometry() const { return impl_->geo; }
Index Simulator::num_vertices() const { return impl_->V; }

double Simulator::dense_flops(Index world_edges) const {
    const Impl& s = *impl_;
    const Network& n = s.net;
    const double V = s.V, E2 = s.E2, Wd = world_edges;
    double f = mlp_flops(n.node_encoder, V) + mlp_flops(n.edge_encoder, E2) + mlp_flops(n.world_encoder, Wd);
    for (const Network::Layer& l : n.layers) {
        f += mlp_flops(l.edge, E2) + mlp_flops(l.world, Wd) + mlp_flops(l.node, V);
    }
    f += mlp_flops(n.decoder, V);
    return f;
}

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

Rollout simulate(Simulator& sim, ConstRef<MatX3> start, int frames, const FrameParams& params,
                 const std::vector<MatX3>& body_frames, ConstRef<MatX3i> body_faces) {
    PB4U_CHECK(frames >= 0, "The number of frames must not be negative.");
    PB4U_CHECK(start.rows() == sim.num_vertices(), "The start positions have ", start.rows(),
               " rows; the garment has ", sim.num_vertices(), " vertices.");
    Rollout out;
    MatX3 x = start;
    std::unique_ptr<BodyQuery> query;
    if (!body_frames.empty()) {
        query = std::make_unique<BodyQuery>(body_frames.front(), body_faces);
        out.push_out = push_out(*query, x, 2e-3f);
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
        try {
            sim.step(x, prev, params, body, next);
        } catch (DivergenceError& e) {
            e.frame = t + 1;
            throw;
        }
        prev.swap(x);
        x.swap(next);
        out.positions.push_back(x);
        out.timings.push_back(sim.last_timings());
        out.world_edges.push_back(sim.last_world_edges());
    }
    return out;
}

}  // namespace pb4u
