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
    if (c.propagation == Propagation::Gated) {
        n.gate = dense_from(weights, "gate");
    } else if (c.propagation == Propagation::EdgeMlp) {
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
namespace {

/// out(n×M) += in(n×K) · w(K×M) with K and M known at compile time: four rows at a time, their
/// M-wide sums in SIMD registers, each row of w loaded once per four rows.
template <int K, int M>
void narrow_gemm(const Scalar* in, Eigen::Index ld_in, const Scalar* w, Scalar* out, Eigen::Index ld_out,
                 Eigen::Index n) {
    using Row = Eigen::Array<Scalar, 1, M>;
    using Map = Eigen::Map<Row>;
    using ConstMap = Eigen::Map<const Row>;
    Eigen::Index r = 0;
    for (; r + 4 <= n; r += 4) {
        const Scalar* x0 = in + r * ld_in;
        const Scalar* x1 = x0 + ld_in;
        const Scalar* x2 = x1 + ld_in;
        const Scalar* x3 = x2 + ld_in;
        Row a0 = ConstMap(out + r * ld_out), a1 = ConstMap(out + (r + 1) * ld_out),
            a2 = ConstMap(out + (r + 2) * ld_out), a3 = ConstMap(out + (r + 3) * ld_out);
        for (int k = 0; k < K; ++k) {
            const ConstMap wk(w + k * M);
            a0 += x0[k] * wk;
            a1 += x1[k] * wk;
            a2 += x2[k] * wk;
            a3 += x3[k] * wk;
        }
        Map(out + r * ld_out) = a0;
        Map(out + (r + 1) * ld_out) = a1;
        Map(out + (r + 2) * ld_out) = a2;
        Map(out + (r + 3) * ld_out) = a3;
    }
    for (; r < n; ++r) {
        const Scalar* x = in + r * ld_in;
        Row a = ConstMap(out + r * ld_out);
        for (int k = 0; k < K; ++k) a += x[k] * ConstMap(w + k * M);
        Map(out + r * ld_out) = a;
    }
}

template <int K>
bool narrow_m(Eigen::Ref<const MatR> in, const MatR& w, Eigen::Ref<MatR> out) {
    const Scalar* pi = in.data();
    Scalar* po = out.data();
    switch (w.cols()) {
        case 16: narrow_gemm<K, 16>(pi, in.outerStride(), w.data(), po, out.outerStride(), in.rows()); return true;
        case 32: narrow_gemm<K, 32>(pi, in.outerStride(), w.data(), po, out.outerStride(), in.rows()); return true;
        case 64: narrow_gemm<K, 64>(pi, in.outerStride(), w.data(), po, out.outerStride(), in.rows()); return true;
        default: return false;
    }
}

bool narrow(Eigen::Ref<const MatR> in, const MatR& w, Eigen::Ref<MatR> out) {
    switch (w.rows()) {
        case 16: return narrow_m<16>(in, w, out);
        case 32: return narrow_m<32>(in, w, out);
        case 64: return narrow_m<64>(in, w, out);
        default: return false;
    }
}

}  // namespace

void gemm_acc(Eigen::Ref<const MatR> in, const MatR& w, Eigen::Ref<MatR> out) {
    if (!narrow(in, w, out)) out.noalias() += in * w;
}

void gemm_set(Eigen::Ref<const MatR> in, const MatR& w, Eigen::Ref<MatR> out) {
    out.setZero();
    gemm_acc(in, w, out);
}

void dense(const Dense& layer, Eigen::Ref<const MatR> in, Eigen::Ref<MatR> out) {
    // bias first, then one accumulating GEMM (no zero-fill pass, no separate bias pass)
    out.rowwise() = layer.bias;
    gemm_acc(in, layer.weight_t, out);
}

namespace {

/// LayerNorm of each row, the width fixed at compile time when W > 0: mean and biased variance
/// accumulated in double (closest to the exact statistics, which torch's cascaded float sums
/// approximate too), then (x − mean) · (w / sqrt(var + eps)) + b in float.
template <int W>
void layer_norm_rows(Eigen::Ref<MatR> rows, const RowVec& weight, const RowVec& bias) {
    using Row = Eigen::Array<Scalar, 1, (W > 0 ? W : Eigen::Dynamic)>;
    using Map = Eigen::Map<Row>;
    using ConstMap = Eigen::Map<const Row>;
    const Eigen::Index n = rows.cols();
    const ConstMap w(weight.data(), n), b(bias.data(), n);
    const double inv_n = 1.0 / static_cast<double>(n);
    for (Eigen::Index i = 0; i < rows.rows(); ++i) {
        Map r(rows.row(i).data(), n);
        const auto rd = r.template cast<double>();
        const double mean = rd.sum() * inv_n;
        const double var = (rd - mean).square().sum() * inv_n;
        const Scalar inv = static_cast<Scalar>(1.0 / std::sqrt(var + static_cast<double>(kLayerNormEpsilon)));
        r = (r - static_cast<Scalar>(mean)) * inv * w + b;
    }
}

}  // namespace

void layer_norm(Eigen::Ref<MatR> rows, const RowVec& weight, const RowVec& bias) {
    switch (rows.cols()) {
        case 16: layer_norm_rows<16>(rows, weight, bias); break;
        case 32: layer_norm_rows<32>(rows, weight, bias); break;
        case 64: layer_norm_rows<64>(rows, weight, bias); break;
        case 128: layer_norm_rows<128>(rows, weight, bias); break;
        default: layer_norm_rows<0>(rows, weight, bias); break;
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
            gemm_acc(*src, mlp.layers[l].weight_t, *dst);
            std::swap(src, dst);
        }
        src->array() = src->array().max(Scalar(0));
        out.rowwise() = mlp.layers[last].bias;
        gemm_acc(*src, mlp.layers[last].weight_t, out);
    }
    if (mlp.layer_norm) layer_norm(out, mlp.norm_weight, mlp.norm_bias);
}

}  // namespace kernels
}  // namespace pb4u
