#include "pb4u/network.hpp"

#include <cmath>

#include "pb4u/error.hpp"

namespace pb4u {
namespace {

Dense dense_from(const Weights& w, const std::string& name) {
    const Tensor& weight = w.tensor(name + ".weight");
    const Tensor& bias = w.tensor(name + ".bias");
    PB4U_CHECK(weight.shape.size() == 2 && bias.shape.size() == 1 && bias.shape[0] == weight.shape[0],
               "The layer '", name, "' has inconsistent weight and bias shapes.");
    const Index out = weight.shape[0], in = weight.shape[1];
    Dense d;
    // torch stores (out × in) row-major; keep W^T (in × out) so rows of activations multiply it directly.
    d.weight_t = Eigen::Map<const MatR>(weight.values.data(), out, in).transpose();
    d.bias = Eigen::Map<const RowVec>(bias.values.data(), out);
    return d;
}

RowVec vector_from(const Weights& w, const std::string& name) {
    const Tensor& t = w.tensor(name);
    return Eigen::Map<const RowVec>(t.values.data(), t.size());
}

/// The MLP `name` with `hidden` hidden layers; `parts` are the widths of its concatenated inputs.
Mlp mlp_from(const Weights& w, const std::string& name, int hidden, bool layer_norm, const std::vector<Index>& parts) {
    Mlp m;
    for (int k = 0; k <= hidden; ++k) m.layers.push_back(dense_from(w, name + "." + std::to_string(2 * k)));
    m.layer_norm = layer_norm;
    if (layer_norm) {
        m.norm_weight = vector_from(w, name + "." + std::to_string(2 * hidden + 1) + ".weight");
        m.norm_bias = vector_from(w, name + "." + std::to_string(2 * hidden + 1) + ".bias");
    }
    Index offset = 0;
    for (const Index width : parts) {
        PB4U_CHECK(offset + width <= m.layers[0].inputs(), "The layer '", name, "' has fewer inputs than the model needs.");
        m.first_parts.emplace_back(m.layers[0].weight_t.middleRows(offset, width));
        offset += width;
    }
    PB4U_CHECK(parts.empty() || offset == m.layers[0].inputs(), "The layer '", name, "' has ",
               m.layers[0].inputs(), " inputs; the model needs ", offset, ".");
    return m;
}

Index count(const Mlp& m) {
    Index n = 0;
    for (const Dense& d : m.layers) n += static_cast<Index>(d.weight_t.size() + d.bias.size());
    return n + static_cast<Index>(m.norm_weight.size() + m.norm_bias.size());
}

}  // namespace

Network Network::from_weights(const Weights& weights) {
    Network n;
    n.config = weights.config;
    const ModelConfig& c = n.config;
    const int h = c.hidden_layers;
    const Index C = c.latent;
    n.node_norm = weights.node;
    n.edge_norm = weights.edge;
    n.world_norm = weights.world;
    n.node_encoder = mlp_from(weights, "node_encoder", h, true, {});
    n.edge_encoder = mlp_from(weights, "edge_encoder", h, true, {});
    n.world_encoder = mlp_from(weights, "world_encoder", h, true, {});
    if (c.propagation == "gated") {
        n.gate = dense_from(weights, "gate");
    } else if (c.propagation == "edge_mlp") {
        n.message = mlp_from(weights, "message", h, false, {C, C, C});
    }
    if (n.propagates()) {
        n.propagation_norm_weight = vector_from(weights, "propagation_norm.weight");
        n.propagation_norm_bias = vector_from(weights, "propagation_norm.bias");
        n.update = mlp_from(weights, "update", h, true, {C, C});
    }
    for (int i = 0; i < c.mgn_layers; ++i) {
        const std::string p = "layers." + std::to_string(i) + ".";
        n.layers.push_back({mlp_from(weights, p + "edge", h, true, {C, C, C}),
                            mlp_from(weights, p + "world", h, true, {C, C}),
                            mlp_from(weights, p + "node", h, true, {C, C, C})});
    }
    n.decoder = mlp_from(weights, "decoder", h, false, {});
    return n;
}

Index Network::parameter_count() const {
    Index total = count(node_encoder) + count(edge_encoder) + count(world_encoder) + count(message) + count(update) +
                  count(decoder) + static_cast<Index>(gate.weight_t.size() + gate.bias.size()) +
                  static_cast<Index>(propagation_norm_weight.size() + propagation_norm_bias.size());
    for (const Layer& l : layers) total += count(l.edge) + count(l.world) + count(l.node);
    return total;
}

namespace kernels {

void dense(const Dense& layer, Eigen::Ref<const MatR> in, Eigen::Ref<MatR> out) {
    // bias first, then one accumulating GEMM (no zero-fill pass, no separate bias pass)
    out.rowwise() = layer.bias;
    out.noalias() += in * layer.weight_t;
}

void layer_norm(Eigen::Ref<MatR> rows, const RowVec& weight, const RowVec& bias) {
    // per row: mean and biased variance accumulated in double (closest to the exact statistics,
    // which torch's cascaded float sums approximate too), then (x − mean) · (w / sqrt(var + eps)) + b
    const Eigen::Index n = rows.cols();
    const auto w = weight.array();
    const auto b = bias.array();
    for (Eigen::Index i = 0; i < rows.rows(); ++i) {
        auto r = rows.row(i).array();
        const double mean = r.template cast<double>().sum() / static_cast<double>(n);
        const double var = (r.template cast<double>() - mean).square().sum() / static_cast<double>(n);
        const Scalar inv = static_cast<Scalar>(1.0 / std::sqrt(var + static_cast<double>(kLayerNormEpsilon)));
        r = (r - static_cast<Scalar>(mean)) * inv * w + b;
    }
}

void mlp_tail(const Mlp& mlp, Eigen::Ref<MatR> z, Eigen::Ref<MatR> scratch, Eigen::Ref<MatR> out) {
    const size_t last = mlp.layers.size() - 1;
    if (last == 0) {
        out = z;
    } else {
        // ping-pong between z and scratch through the hidden layers, the last one into out
        Eigen::Ref<MatR>* src = &z;
        Eigen::Ref<MatR>* dst = &scratch;
        for (size_t l = 1; l < last; ++l) {
            src->array() = src->array().max(Scalar(0));
            dst->rowwise() = mlp.layers[l].bias;
            dst->noalias() += *src * mlp.layers[l].weight_t;
            std::swap(src, dst);
        }
        src->array() = src->array().max(Scalar(0));
        out.rowwise() = mlp.layers[last].bias;
        out.noalias() += *src * mlp.layers[last].weight_t;
    }
    if (mlp.layer_norm) layer_norm(out, mlp.norm_weight, mlp.norm_bias);
}

}  // namespace kernels
}  // namespace pb4u
