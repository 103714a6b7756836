#pragma once
/// The network's layers laid out for inference: every Linear stored transposed (in × out) so that
/// a batch of rows is one row-major GEMM, and the first layer of each MLP split into row blocks,
/// one per concatenated input, so concatenations never need to be built.
#include <string>
#include <vector>

#include "pb4u/types.hpp"
#include "pb4u/weights.hpp"

namespace pb4u {

/// Row-major dynamic matrix: row i is the latent vector of node / edge i, as in torch.
using MatR = Eigen::Matrix<Scalar, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using RowVec = Eigen::Matrix<Scalar, 1, Eigen::Dynamic>;

/// y = x · W^T + b, with W^T stored.
struct Dense {
    MatR weight_t;   ///< (in × out)
    RowVec bias;     ///< (out)
    Index inputs() const { return static_cast<Index>(weight_t.rows()); }
    Index outputs() const { return static_cast<Index>(weight_t.cols()); }
};

/// Linear → ReLU → … → Linear (→ LayerNorm). `first_parts` splits the first layer's rows by
/// input block: part p multiplies columns [offset_p, offset_p + width_p) of the concatenated input.
struct Mlp {
    std::vector<Dense> layers;
    std::vector<MatR> first_parts;   ///< row blocks of layers[0].weight_t
    bool layer_norm = false;
    RowVec norm_weight, norm_bias;

    Index outputs() const { return layers.back().outputs(); }
    Index hidden() const { return layers.front().outputs(); }
};

/// LayerNorm's epsilon (torch's default).
inline constexpr Scalar kLayerNormEpsilon = 1e-5f;

/// All layers of a Pb4U-GNet, built from a validated weight file.
struct Network {
    ModelConfig config;
    NormalizerStats node_norm, edge_norm, world_norm;
    Mlp node_encoder, edge_encoder, world_encoder;
    Dense gate;                      ///< gated propagation: per-channel gates from edge latents
    Mlp message;                     ///< edge_mlp propagation: f_m([a_s, e, a_r]), parts (a_s, e, a_r)
    RowVec propagation_norm_weight, propagation_norm_bias;
    Mlp update;                      ///< parts (h0, a)
    struct Layer {
        Mlp edge;                    ///< parts (h_r, h_s, e)
        Mlp world;                   ///< parts (h_i, w)
        Mlp node;                    ///< parts (h, Σe, Σw)
    };
    std::vector<Layer> layers;
    Mlp decoder;

    Index latent() const { return config.latent; }
    bool propagates() const { return config.propagation != Propagation::None; }
    Index parameter_count() const;

    /// Builds the layers. Throws pb4u::Error when a tensor is missing (load_weights checks shapes).
    static Network from_weights(const Weights& weights);
};

namespace kernels {

/// out += in · w for a block of rows (in: n × k, w: k × m, out: n × m). Narrow layers (k and m
/// of 16, 32 or 64) use a register-blocked kernel; wider ones Eigen's GEMM.
void gemm_acc(Eigen::Ref<const MatR> in, const MatR& w, Eigen::Ref<MatR> out);
/// out = in · w (the same without accumulating).
void gemm_set(Eigen::Ref<const MatR> in, const MatR& w, Eigen::Ref<MatR> out);
/// out = in · W^T + b for a block of rows (no allocation for blocks up to a few hundred rows).
void dense(const Dense& layer, Eigen::Ref<const MatR> in, Eigen::Ref<MatR> out);
/// In-place LayerNorm of each row.
void layer_norm(Eigen::Ref<MatR> rows, const RowVec& weight, const RowVec& bias);
/// Runs layers 1.. of `mlp` on first-layer pre-activations `z` (rows × hidden), writing the MLP's
/// output (rows × outputs) into `out`; `scratch` holds rows × hidden values.
void mlp_tail(const Mlp& mlp, Eigen::Ref<MatR> z, Eigen::Ref<MatR> scratch, Eigen::Ref<MatR> out);

}  // namespace kernels
}  // namespace pb4u
