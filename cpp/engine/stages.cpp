#include "simulator_impl.hpp"

// Every operation below mirrors python/pb4u/model.py and python/pb4u/features.py in float32 and in
// the same order of summation where the order is defined (sums over a receiver's edges, over a
// vertex's faces), so that the engine and the reference agree to rounding.

namespace pb4u {

void Simulator::Impl::compute_contact(ConstRef<MatX3> x, const BodyFrame& body) {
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

void Simulator::Impl::compute_features(ConstRef<MatX3> x, ConstRef<MatX3> x_prev, const FrameParams& p) {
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

void Simulator::Impl::encode() {
    run_mlp(net.node_encoder, node_raw, V, h0);
    run_mlp(net.edge_encoder, edge_raw, E2, e);
    if (W > 0) run_mlp(net.world_encoder, world_raw, W, w);
    if (tracing) {
        record("node_latent", h0);
        record("edge_latent", e);
        trace["world_latent"] = w.topRows(W);
    }
}

void Simulator::Impl::finish_propagation_rows(Index v0, Index v1, const MatR& sums_rows, Index sum_row0) {
    const Scalar gamma = static_cast<Scalar>(net.config.gamma);
    for (Index i = v0; i < v1; ++i) {
        const Scalar* ai = a.row(i).data();
        const Scalar* si = sums_rows.row(sum_row0 + i - v0).data();
        Scalar* o = a_next.row(i).data();
        for (Index c = 0; c < C; ++c) o[c] = gamma * ai[c] + si[c];
    }
    kernels::layer_norm(a_next.middleRows(v0, v1 - v0), net.propagation_norm_weight, net.propagation_norm_bias);
}

template <int CW>
void Simulator::Impl::gated_rows(Index v0, Index v1, Scalar gamma) {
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

void Simulator::Impl::propagate() {
    if (!net.propagates()) {
        h = h0;
        return;
    }
    a = h0;
    const Index chunks = static_cast<Index>(edge_chunks.size()) - 1;
    if (net.config.propagation == Propagation::Gated) {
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

void Simulator::Impl::mgn_layer(const Network::Layer& layer, int index) {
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

void Simulator::Impl::decode(const FrameParams& p) {
    run_mlp(net.decoder, h, V, decoded);
    if (parametrisation == 2) {
        // the residual to the external acceleration, in metres per frame
        const Scalar out_scale = static_cast<Scalar>(net.config.output_scale);
        const Scalar dt2 = static_cast<Scalar>(p.dt * p.dt);
        const Vec3 external = p.acceleration.cast<Scalar>() * dt2;
        // with the supported base the external acceleration times 1 − g, g = min(1, the share of the
        // vertex's piece near the body / 0.5) (model.py's support_gate and piece_mean: area-weighted,
        // in double); without it the factor is 1, which changes no bit
        const bool supported = net.config.supported_base;
        if (supported) {
            std::fill(piece_touching.begin(), piece_touching.end(), 0.0);
            for (Index q = 0; q < W; ++q) {
                const Index i = world_vertex[q];
                piece_touching[static_cast<size_t>(piece[i])] += vertex_area[static_cast<size_t>(i)];
            }
        }
        for (Index i = 0; i < V; ++i) {
            Scalar held = Scalar(1);
            if (supported) {
                const size_t pk = static_cast<size_t>(piece[i]);
                const Scalar share = piece_area[pk] > 0.0 ? static_cast<Scalar>(piece_touching[pk] / piece_area[pk]) : Scalar(0);
                held = Scalar(1) - std::min(share / Scalar(0.5), Scalar(1));
            }
            for (int c = 0; c < 3; ++c) update(i, c) = held * external[c] + (decoded(i, c) * out_scale) * scale[i];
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

}  // namespace pb4u
