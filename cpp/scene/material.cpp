#include "pb4u/material.hpp"

#include <cmath>
#include <cstdlib>
#include <map>
#include <sstream>

#include "pb4u/error.hpp"

namespace pb4u {
namespace {

const std::map<std::string, Material>& presets() {
    // Within the trained ranges; silk light and soft, denim and leather stiff and heavy.
    static const std::map<std::string, Material> table{
        {"cotton", {23600.0, 44400.0, 3.96e-5, 0.20022}},
        {"silk", {16500.0, 20000.0, 2.0e-7, 0.06}},
        {"denim", {60000.0, 90000.0, 8.0e-4, 0.40}},
        {"leather", {63000.0, 93000.0, 1.3e-3, 0.65}},
    };
    return table;
}

std::string trim(const std::string& s) {
    const size_t a = s.find_first_not_of(" \t"), b = s.find_last_not_of(" \t");
    return a == std::string::npos ? std::string() : s.substr(a, b - a + 1);
}

}  // namespace

void Material::validate() const {
    const std::pair<const char*, double> values[] = {{"mu", mu}, {"lambda", lambda}, {"bending", bending}, {"density", density}};
    for (const auto& [name, value] : values) {
        PB4U_CHECK(std::isfinite(value) && value > 0.0, "The material's ", name, " must be a positive number, not ",
                   value, ".");
    }
}

std::vector<std::string> material_presets() {
    std::vector<std::string> names;
    for (const auto& [name, m] : presets()) names.push_back(name);
    return names;
}

Material material_preset(const std::string& name) {
    const auto it = presets().find(name);
    if (it != presets().end()) return it->second;
    std::string list;
    for (const auto& n : material_presets()) list += (list.empty() ? "" : ", ") + n;
    fail("Unknown material '", name, "'; the presets are ", list, ", or give values as mu=...,lambda=...,bending=...,density=....");
}

Material parse_material(const std::string& text) {
    Material m = material_preset("cotton");
    std::stringstream parts(text);
    std::string part;
    bool first = true;
    while (std::getline(parts, part, ',')) {
        part = trim(part);
        const size_t eq = part.find('=');
        if (eq == std::string::npos) {
            PB4U_CHECK(first, "In the material '", text, "', only the first item may be a preset name.");
            m = material_preset(part);
        } else {
            const std::string key = trim(part.substr(0, eq)), value = trim(part.substr(eq + 1));
            char* end = nullptr;
            const double x = std::strtod(value.c_str(), &end);
            PB4U_CHECK(end != value.c_str() && *end == '\0', "The material value '", part, "' is not a number.");
            if (key == "mu") m.mu = x;
            else if (key == "lambda") m.lambda = x;
            else if (key == "bending") m.bending = x;
            else if (key == "density") m.density = x;
            else fail("Unknown material value '", key, "'; use mu, lambda, bending or density.");
        }
        first = false;
    }
    m.validate();
    return m;
}

}  // namespace pb4u
