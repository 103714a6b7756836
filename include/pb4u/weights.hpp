#pragma once
/// The network's weight file (HDF5, docs/WEIGHTS.md): hyper-parameters, normaliser statistics and
/// every tensor, checked against the architecture when read.
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "pb4u/types.hpp"

namespace pb4u {

/// Newest weight format this library reads.
/// Version 2 holds a model of parametrisation 2; version 1 files hold parametrisation 1.
inline constexpr int kWeightFormatVersion = 2;

/// How messages travel before the update: gated sums of neighbours' latents, an edge MLP, or not at all.
enum class Propagation { Gated, EdgeMlp, None };
/// How the resolution enters each vertex's update: Vertex scales it by S_i = L_i / L_base, Global by
/// L̄ / L_base, Off not at all; Observed gives the network log S_i (parametrisation 2's feature) but
/// leaves the update unscaled, so that the network itself decides how much of it to shrink.
enum class UpdateScaling { Vertex, Global, Off, Observed };

/// The names the weight files, the CLI and Python use: "gated", "edge_mlp", "none"; "vertex",
/// "global", "off", "observed". The parsers throw pb4u::Error naming the choices for any other name.
const char* propagation_name(Propagation p);
Propagation parse_propagation(const std::string& name);
const char* scaling_name(UpdateScaling s);
UpdateScaling parse_scaling(const std::string& name);

/// The model's hyper-parameters (ModelConfig of the torch reference).
struct ModelConfig {
    int latent = 32;
    int hidden_layers = 1;
    int mgn_layers = 4;
    int k_base = 15;
    double l_base = 0.019;          ///< m
    double gamma = 0.9;
    Propagation propagation = Propagation::Gated;
    UpdateScaling scaling = UpdateScaling::Vertex;
    int fixed_k = 0;                ///< > 0: always this K
    int k_max = 96;                 ///< largest K seen in training
    double contact_radius = 0.03;   ///< m
    double output_scale = 0.01;     ///< per unit of decoder output: m per frame (parametrisation 2), m/s² (1)
    /// 2: the update is the residual to the external acceleration, the inputs are invariant to a
    /// uniform velocity and carry log S_i and log m_i; 1: the original (docs/WEIGHTS.md).
    int parametrisation = 2;
    /// Parametrisation 2: the external acceleration scaled by 1 − g_i, g_i = min(1, the share of
    /// vertex i's connected piece (by rest area) with a body point within the contact radius / 0.5),
    /// so that a zero output is x_t + v_t on a garment resting on the body and the exact free fall
    /// off it (the torch reference's supported_base).
    bool supported_base = false;
    /// Block descent sweeps that follow the network by default (pb4u_sim --refine, the Python
    /// Simulator's refine): those of its training loop, unless the export set others
    /// (python -m pb4u.export --refine; the training record keeps the trained number). 0: the network alone.
    int refine = 0;
};

/// A float32 tensor as stored: its shape and row-major values.
struct Tensor {
    std::vector<Index> shape;
    std::vector<Scalar> values;
    Index size() const;
};

/// Mean and std of each input feature (columns that are not normalised have 0 and 1).
struct NormalizerStats {
    VecX mean;
    VecX std;
};

struct Weights {
    ModelConfig config;
    int format_version = 0;
    std::string training;                       ///< JSON: how the weights were made
    NormalizerStats node, edge, world;
    std::map<std::string, Tensor> tensors;      ///< by torch parameter name
    std::filesystem::path source;               ///< the file they were loaded from (empty: built in memory)

    /// The named tensor; throws pb4u::Error when absent.
    const Tensor& tensor(const std::string& name) const;
};

/// Feature widths of parametrisation 1 and 2, in the order of the torch reference's features.py.
inline constexpr Index kNodeFeatures = 16;
inline constexpr Index kEdgeFeatures = 11;
inline constexpr Index kWorldFeatures = 12;
inline constexpr Index kNodeFeatures2 = 18;
inline constexpr Index kEdgeFeatures2 = 14;
inline constexpr Index kWorldFeatures2 = 12;

/// The input widths (node, edge, world) of a configuration's parametrisation.
struct FeatureWidths {
    Index node, edge, world;
};
FeatureWidths feature_widths(const ModelConfig& config);

/// Every parameter the architecture of `config` needs, with its shape, named as in torch.
std::map<std::string, std::vector<Index>> expected_tensors(const ModelConfig& config);

/// Reads and validates a weight file. Throws pb4u::Error with a sentence for a missing file, a
/// file that is not HDF5, another format or architecture, a newer version, a missing or
/// misshapen tensor or normaliser.
Weights load_weights(const std::filesystem::path& path);

}  // namespace pb4u
