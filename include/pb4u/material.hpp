#pragma once
/// Cloth material: StVK Lamé parameters of the membrane, bending stiffness and area density.
#include <string>
#include <vector>

namespace pb4u {

struct Material {
    double mu = 23600.0;          ///< Pa, StVK shear modulus
    double lambda = 44400.0;      ///< Pa, StVK first Lamé parameter
    double bending = 3.96e-5;     ///< N·m, bending stiffness k_b
    double density = 0.20022;     ///< kg/m², area density

    /// Throws pb4u::Error unless every value is positive and finite.
    void validate() const;
};

/// The ranges the network is trained on (REFERENCE §3): presets lie inside them.
struct MaterialRanges {
    double mu_min = 15909.0, mu_max = 63636.0;
    double lambda_min = 3535.0, lambda_max = 93334.0;
    double bending_min = 6.37e-8, bending_max = 1.314e-3;
    double density_min = 0.0434, density_max = 0.7;
};

/// Names of the material presets: cotton (the SNUG/HOOD default), silk, denim, leather.
std::vector<std::string> material_presets();
/// The preset of that name; throws pb4u::Error listing the presets.
Material material_preset(const std::string& name);
/// Parses a preset name or explicit values "mu=...,lambda=...,bending=...,density=..." (missing
/// values from cotton, or from a preset named first: "denim,density=0.5").
Material parse_material(const std::string& text);

}  // namespace pb4u
