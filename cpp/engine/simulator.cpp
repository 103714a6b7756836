#include "simulator_impl.hpp"

#include "pb4u/mesh.hpp"

namespace pb4u {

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
    s.scaling = options.scaling.value_or(s.net.config.scaling);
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
        if (s.scaling == UpdateScaling::Vertex || s.scaling == UpdateScaling::Observed) {
            factor = static_cast<double>(s.geo.vertex_edge_lengths[i]) / cfg.l_base;
        } else if (s.scaling == UpdateScaling::Global) {
            factor = s.geo.mean_edge_length / cfg.l_base;
        }
        s.scale[i] = static_cast<Scalar>(s.scaling == UpdateScaling::Observed ? 1.0 : factor);   // observed: a feature only
        s.log_scale[i] = static_cast<Scalar>(std::log(std::max(factor, 1e-30)));
        // rest_geometry with density 1 gives each vertex its area (mass = density · area)
        s.log_area[i] = static_cast<Scalar>(std::log(std::max(static_cast<double>(s.geo.vertex_masses[i]), 1e-30)));
    }
    if (cfg.supported_base) {
        Index pieces = 0;
        s.piece = connected_pieces(s.V, s.topo.edges, pieces);
        s.vertex_area.resize(static_cast<size_t>(s.V));
        s.piece_area.assign(static_cast<size_t>(pieces), 0.0);
        s.piece_touching.assign(static_cast<size_t>(pieces), 0.0);
        for (Index i = 0; i < s.V; ++i) {
            s.vertex_area[static_cast<size_t>(i)] = static_cast<double>(s.geo.vertex_masses[i]);   // density 1: the area
            s.piece_area[static_cast<size_t>(s.piece[i])] += s.vertex_area[static_cast<size_t>(i)];
        }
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
    if (cfg.propagation == Propagation::Gated) s.gates.resize(s.E2, C);
    if (cfg.propagation == Propagation::EdgeMlp) s.msg_fixed.resize(s.E2, C);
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
UpdateScaling Simulator::scaling() const { return impl_->scaling; }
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

}  // namespace pb4u
