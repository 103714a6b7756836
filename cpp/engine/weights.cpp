#include "pb4u/weights.hpp"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <fstream>
#include <sstream>
#include <filesystem>
#include <limits>
#include <type_traits>
#include <memory>
#include <system_error>

#include <hdf5.h>
#include <zlib.h>

#include "pb4u/error.hpp"
#include "../io/h5_handle.hpp"

namespace pb4u {

const char* propagation_name(Propagation p) {
    switch (p) {
        case Propagation::Gated: return "gated";
        case Propagation::EdgeMlp: return "edge_mlp";
        case Propagation::None: return "none";
    }
    return "none";
}

Propagation parse_propagation(const std::string& name) {
    if (name == "gated") return Propagation::Gated;
    if (name == "edge_mlp") return Propagation::EdgeMlp;
    if (name == "none") return Propagation::None;
    fail("Unknown propagation '", name, "'; choose gated, edge_mlp or none.");
}

const char* scaling_name(UpdateScaling s) {
    switch (s) {
        case UpdateScaling::Vertex: return "vertex";
        case UpdateScaling::Global: return "global";
        case UpdateScaling::Off: return "off";
        case UpdateScaling::Observed: return "observed";
    }
    return "off";
}

UpdateScaling parse_scaling(const std::string& name) {
    if (name == "vertex") return UpdateScaling::Vertex;
    if (name == "global") return UpdateScaling::Global;
    if (name == "off") return UpdateScaling::Off;
    if (name == "observed") return UpdateScaling::Observed;
    fail("Unknown update scaling '", name, "'; choose vertex, global, off or observed.");
}
namespace {

using Handle = detail::H5Handle;

/// HDF5 prints its own error stack by default; the library must not print.
void silence_hdf5() { H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr); }

bool has_attribute(hid_t object, const char* name) { return H5Aexists(object, name) > 0; }

std::string read_string_attribute(hid_t object, const char* name, const std::string& file) {
    PB4U_CHECK(has_attribute(object, name), "The weight file '", file, "' lacks the attribute '", name, "'.");
    Handle attr(H5Aopen(object, name, H5P_DEFAULT), H5Aclose);
    Handle type(H5Aget_type(attr.get()), H5Tclose);
    PB4U_CHECK(H5Tget_class(type.get()) == H5T_STRING, "The attribute '", name, "' in '", file, "' is not a string.");
    if (H5Tis_variable_str(type.get()) > 0) {
        Handle mem(H5Tcopy(H5T_C_S1), H5Tclose);
        H5Tset_size(mem.get(), H5T_VARIABLE);
        H5Tset_cset(mem.get(), H5Tget_cset(type.get()));
        char* value = nullptr;
        PB4U_CHECK(H5Aread(attr.get(), mem.get(), &value) >= 0 && value != nullptr, "Cannot read the attribute '", name,
                   "' in '", file, "'.");
        std::string out(value);
        H5free_memory(value);
        return out;
    }
    const size_t size = H5Tget_size(type.get());
    std::string out(size, '\0');
    PB4U_CHECK(H5Aread(attr.get(), type.get(), out.data()) >= 0, "Cannot read the attribute '", name, "' in '", file, "'.");
    out.erase(out.find_last_not_of('\0') + 1);
    return out;
}

template <typename T>
T read_number_attribute(hid_t object, const char* name, const std::string& file) {
    PB4U_CHECK(has_attribute(object, name), "The weight file '", file, "' lacks the attribute '", name, "'.");
    Handle attr(H5Aopen(object, name, H5P_DEFAULT), H5Aclose);
    Handle type(H5Aget_type(attr.get()), H5Tclose);
    const H5T_class_t cls = H5Tget_class(type.get());
    PB4U_CHECK(cls == H5T_INTEGER || cls == H5T_FLOAT, "The attribute '", name, "' in '", file, "' is not a number.");
    double value = 0.0;
    PB4U_CHECK(H5Aread(attr.get(), H5T_NATIVE_DOUBLE, &value) >= 0, "Cannot read the attribute '", name, "' in '",
               file, "'.");
    PB4U_CHECK(std::isfinite(value), "The attribute '", name, "' in '", file, "' is not a finite number.");
    if constexpr (std::is_integral_v<T>) {
        PB4U_CHECK(value >= static_cast<double>(std::numeric_limits<T>::min()) &&
                       value <= static_cast<double>(std::numeric_limits<T>::max()) && value == std::floor(value),
                   "The attribute '", name, "' in '", file, "' is ", value, ", not a whole number in range.");
    }
    return static_cast<T>(value);
}

std::string shape_text(const std::vector<Index>& shape) {
    std::string s = "(";
    for (size_t i = 0; i < shape.size(); ++i) s += (i ? ", " : "") + std::to_string(shape[i]);
    return s + (shape.size() == 1 ? ",)" : ")");
}

/// A float dataset; `expected` (when not empty) is its shape, checked before anything is allocated,
/// and no dataset may claim more values than the file could hold (4 bytes each, uncompressed).
Tensor read_dataset(hid_t file_id, const std::string& path, const std::string& file,
                    const std::vector<Index>& expected = {}) {
    Tensor t;
    PB4U_CHECK(H5Lexists(file_id, path.c_str(), H5P_DEFAULT) > 0, "missing");
    Handle set(H5Dopen2(file_id, path.c_str(), H5P_DEFAULT), H5Dclose);
    PB4U_CHECK(set.valid(), "Cannot open '", path, "' in '", file, "'.");
    Handle space(H5Dget_space(set.get()), H5Sclose);
    const int rank = H5Sget_simple_extent_ndims(space.get());
    PB4U_CHECK(rank >= 0 && rank <= 8, "'", path, "' in '", file, "' has an unreadable shape.");
    std::vector<hsize_t> dims(static_cast<size_t>(rank));
    H5Sget_simple_extent_dims(space.get(), dims.data(), nullptr);
    std::error_code ec;
    const std::uintmax_t file_bytes = std::filesystem::file_size(file, ec);
    long double count_claimed = 1;
    for (const hsize_t d : dims) {
        count_claimed *= static_cast<long double>(d);
        t.shape.push_back(d <= static_cast<hsize_t>(std::numeric_limits<Index>::max()) ? static_cast<Index>(d) : -1);
    }
    if (!expected.empty() && t.shape != expected) {
        std::string claimed = "(";
        for (size_t i = 0; i < dims.size(); ++i) claimed += (i ? ", " : "") + std::to_string(dims[i]);
        fail("The tensor '", path, "' in '", file, "' has shape ", claimed, dims.size() == 1 ? ",)" : ")",
             "; the model needs ", shape_text(expected), ".");
    }
    PB4U_CHECK(!ec && count_claimed * 4 <= static_cast<long double>(file_bytes), "'", path, "' in '", file,
               "' claims more values than the file holds: the file is truncated or corrupt.");
    const size_t count = static_cast<size_t>(count_claimed);
    t.values.resize(count);
    if (count > 0) {
        PB4U_CHECK(H5Dread(set.get(), H5T_NATIVE_FLOAT, H5S_ALL, H5S_ALL, H5P_DEFAULT, t.values.data()) >= 0,
                   "Cannot read '", path, "' in '", file, "': the file may be truncated or corrupt.");
    }
    for (const Scalar v : t.values) {
        PB4U_CHECK(std::isfinite(v), "'", path, "' in '", file, "' holds a non-finite value.");
    }
    return t;
}


void add_mlp(std::map<std::string, std::vector<Index>>& out, const std::string& name, Index inputs, Index latent,
             int hidden, Index outputs, bool layer_norm) {
    Index in = inputs;
    for (int k = 0; k < hidden; ++k) {
        out[name + "." + std::to_string(2 * k) + ".weight"] = {latent, in};
        out[name + "." + std::to_string(2 * k) + ".bias"] = {latent};
        in = latent;
    }
    out[name + "." + std::to_string(2 * hidden) + ".weight"] = {outputs, in};
    out[name + "." + std::to_string(2 * hidden) + ".bias"] = {outputs};
    if (layer_norm) {
        out[name + "." + std::to_string(2 * hidden + 1) + ".weight"] = {outputs};
        out[name + "." + std::to_string(2 * hidden + 1) + ".bias"] = {outputs};
    }
}

NormalizerStats read_normalizer(hid_t file_id, const std::string& name, Index width, const std::string& file) {
    NormalizerStats stats;
    for (const char* key : {"mean", "std"}) {
        const std::string path = "normalizers/" + name + "/" + key;
        PB4U_CHECK(H5Lexists(file_id, "normalizers", H5P_DEFAULT) > 0 &&
                       H5Lexists(file_id, ("normalizers/" + name).c_str(), H5P_DEFAULT) > 0 &&
                       H5Lexists(file_id, path.c_str(), H5P_DEFAULT) > 0,
                   "The weight file '", file, "' lacks the ", name, " normaliser's ", key, ".");
        const Tensor t = read_dataset(file_id, path, file, {width});
        PB4U_CHECK(t.shape.size() == 1 && t.shape[0] == width, "The ", name, " normaliser in '", file, "' has shape ",
                   shape_text(t.shape), "; the model has ", width, " ", name, " features.");
        VecX v = Eigen::Map<const VecX>(t.values.data(), width);
        if (std::string(key) == "std") {
            PB4U_CHECK((v.array() > 0).all(), "The ", name, " normaliser in '", file, "' has a std that is not positive.");
            stats.std = v;
        } else {
            stats.mean = v;
        }
    }
    return stats;
}

}  // namespace

Index Tensor::size() const {
    Index n = 1;
    for (const Index d : shape) n *= d;
    return n;
}

const Tensor& Weights::tensor(const std::string& name) const {
    const auto it = tensors.find(name);
    PB4U_CHECK(it != tensors.end(), "The weights have no tensor '", name, "'.");
    return it->second;
}

FeatureWidths feature_widths(const ModelConfig& c) {
    PB4U_CHECK(c.parametrisation == 1 || c.parametrisation == 2, "Unknown model parametrisation ", c.parametrisation,
               "; this pb4u knows 1 and 2.");
    if (c.parametrisation == 1) return {kNodeFeatures, kEdgeFeatures, kWorldFeatures};
    return {kNodeFeatures2, kEdgeFeatures2, kWorldFeatures2};
}

std::map<std::string, std::vector<Index>> expected_tensors(const ModelConfig& c) {
    std::map<std::string, std::vector<Index>> out;
    const Index C = c.latent;
    const int H = c.hidden_layers;
    const FeatureWidths widths = feature_widths(c);
    add_mlp(out, "node_encoder", widths.node, C, H, C, true);
    add_mlp(out, "edge_encoder", widths.edge, C, H, C, true);
    add_mlp(out, "world_encoder", widths.world, C, H, C, true);
    if (c.propagation == Propagation::Gated) {
        out["gate.weight"] = {C, C};
        out["gate.bias"] = {C};
    } else if (c.propagation == Propagation::EdgeMlp) {
        add_mlp(out, "message", 3 * C, C, H, C, false);
    }
    if (c.propagation != Propagation::None) {
        out["propagation_norm.weight"] = {C};
        out["propagation_norm.bias"] = {C};
        add_mlp(out, "update", 2 * C, C, H, C, true);
    }
    for (int i = 0; i < c.mgn_layers; ++i) {
        const std::string p = "layers." + std::to_string(i) + ".";
        add_mlp(out, p + "edge", 3 * C, C, H, C, true);
        add_mlp(out, p + "world", 2 * C, C, H, C, true);
        add_mlp(out, p + "node", 3 * C, C, H, C, true);
    }
    add_mlp(out, "decoder", C, C, H, 3, false);
    return out;
}

namespace {
/// The seal in the 512-byte user block (python/pb4u/weights.py writes it): "pb4u-sealed-weights
/// crc32 <hex> length <bytes>". It is checked before HDF5 parses anything, and a file without one
/// is refused: libhdf5 1.10 crashes on some damaged files (tools/fuzz.sh found overflows in it).
void check_seal(const std::filesystem::path& path, const std::string& file) {
    constexpr size_t kSealSize = 512;
    static const std::string magic = "pb4u-sealed-weights";
    std::ifstream in(path, std::ios::binary);
    std::string head(kSealSize, '\0');
    in.read(head.data(), static_cast<std::streamsize>(kSealSize));
    static const std::string hdf5_signature = "\x89HDF\r\n\x1a\n";
    const bool sealed = static_cast<size_t>(in.gcount()) >= magic.size() && head.compare(0, magic.size(), magic) == 0;
    std::string after(hdf5_signature.size(), '\0');
    in.read(after.data(), static_cast<std::streamsize>(after.size()));
    in.clear();
    in.seekg(static_cast<std::streamoff>(kSealSize));
    PB4U_CHECK(sealed || head.compare(0, hdf5_signature.size(), hdf5_signature) == 0 || after == hdf5_signature, "'", file,
               "' is not an HDF5 weight file.");
    PB4U_CHECK(sealed, "The weight file '", file,
               "' has no pb4u seal, so pb4u does not let HDF5 read it (libhdf5 can crash on damaged files). Files "
               "written by `python -m pb4u.export` are sealed; seal an edited one with `python -m pb4u.weights seal "
               "FILE`.");
    std::istringstream words(head.substr(0, head.find('\n')));
    std::string m, crc_key, length_key, crc_text;
    unsigned long long length = 0;
    words >> m >> crc_key >> crc_text >> length_key >> length;
    const bool hex = std::all_of(crc_text.begin(), crc_text.end(), [](unsigned char c) { return std::isxdigit(c); });
    PB4U_CHECK(words && crc_key == "crc32" && length_key == "length" && crc_text.size() == 8 && hex, "The weight file '", file,
               "' has a damaged seal.");
    const unsigned long expected = std::stoul(crc_text, nullptr, 16);
    uLong crc = crc32(0L, Z_NULL, 0);
    unsigned long long seen = 0;
    std::vector<char> buffer(1 << 16);
    while (in) {
        in.read(buffer.data(), static_cast<std::streamsize>(buffer.size()));
        const std::streamsize got = in.gcount();
        if (got <= 0) break;
        crc = crc32(crc, reinterpret_cast<const Bytef*>(buffer.data()), static_cast<uInt>(got));
        seen += static_cast<unsigned long long>(got);
    }
    PB4U_CHECK(seen == length && crc == expected, "The weight file '", file,
               "' is truncated or corrupt: its checksum does not match its seal. Copy or export it again.");
}
}  // namespace

Weights load_weights(const std::filesystem::path& path) {
    const std::string file = path.string();
    std::error_code ec;
    PB4U_CHECK(std::filesystem::is_regular_file(path, ec), "The weight file '", file, "' does not exist.");
    check_seal(path, file);
    silence_hdf5();
    PB4U_CHECK(H5Fis_hdf5(file.c_str()) > 0, "'", file, "' is not an HDF5 weight file.");
    Handle h5(H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
    PB4U_CHECK(h5.valid(), "Cannot open the weight file '", file, "': it may be truncated or corrupt.");
    const hid_t root = h5.get();
    PB4U_CHECK(has_attribute(root, "format") && read_string_attribute(root, "format", file) == "pb4u-weights", "'", file,
               "' is an HDF5 file but not a pb4u weight file.");
    Weights w;
    w.format_version = read_number_attribute<int>(root, "format_version", file);
    PB4U_CHECK(w.format_version <= kWeightFormatVersion, "'", file, "' has weight format version ", w.format_version,
               "; this pb4u reads versions up to ", kWeightFormatVersion, ". Update pb4u.");
    const std::string architecture = read_string_attribute(root, "architecture", file);
    PB4U_CHECK(architecture == "pb4u-gnet", "'", file, "' holds a '", architecture, "' model, not pb4u-gnet.");
    ModelConfig& c = w.config;
    c.latent = read_number_attribute<int>(root, "config.latent", file);
    c.hidden_layers = read_number_attribute<int>(root, "config.hidden_layers", file);
    c.mgn_layers = read_number_attribute<int>(root, "config.mgn_layers", file);
    c.k_base = read_number_attribute<int>(root, "config.k_base", file);
    c.l_base = read_number_attribute<double>(root, "config.l_base", file);
    c.gamma = read_number_attribute<double>(root, "config.gamma", file);
    const std::string propagation = read_string_attribute(root, "config.propagation", file);
    const std::string scaling = read_string_attribute(root, "config.scaling", file);
    c.fixed_k = read_number_attribute<int>(root, "config.fixed_k", file);
    c.k_max = read_number_attribute<int>(root, "config.k_max", file);
    c.contact_radius = read_number_attribute<double>(root, "config.contact_radius", file);
    c.output_scale = read_number_attribute<double>(root, "config.output_scale", file);
    // files of format 1 were written before parametrisation 2 existed
    c.parametrisation = has_attribute(root, "config.parametrisation")
                            ? read_number_attribute<int>(root, "config.parametrisation", file)
                            : 1;
    PB4U_CHECK(c.parametrisation == w.format_version, "'", file, "' is inconsistent: weight format version ",
               w.format_version, " holds a model of parametrisation ", c.parametrisation, ".");
    PB4U_CHECK(std::isfinite(c.output_scale), "'", file, "' has a non-finite output scale.");
    // written before the supported base existed: the whole external acceleration
    c.supported_base = has_attribute(root, "config.supported_base") &&
                       read_number_attribute<int>(root, "config.supported_base", file) != 0;
    PB4U_CHECK(!c.supported_base || c.parametrisation == 2, "'", file,
               "' takes its base from the body's support, which only parametrisation 2 does.");
    // written before networks were trained for refinement: the network alone
    c.refine = has_attribute(root, "config.refine") ? read_number_attribute<int>(root, "config.refine", file) : 0;
    PB4U_CHECK(c.refine >= 0 && c.refine <= 100000, "'", file, "' asks for ", c.refine,
               " block descent sweeps after each step; it must be between 0 and 100000.");
    PB4U_CHECK(c.latent > 0 && c.latent <= 4096 && c.hidden_layers >= 0 && c.hidden_layers <= 16 && c.mgn_layers >= 0 &&
                   c.mgn_layers <= 256 && c.k_base > 0 && c.l_base > 0 && std::isfinite(c.l_base),
               "'", file, "' has an impossible configuration (latent ", c.latent, ", hidden layers ", c.hidden_layers,
               ", MGN layers ", c.mgn_layers, ", k_base ", c.k_base, ", l_base ", c.l_base, ").");
    try {
        c.propagation = parse_propagation(propagation);
        c.scaling = parse_scaling(scaling);
    } catch (const Error& e) {
        fail("'", file, "': ", e.what());
    }
    if (has_attribute(root, "training")) w.training = read_string_attribute(root, "training", file);
    const FeatureWidths widths = feature_widths(c);
    w.node = read_normalizer(root, "node", widths.node, file);
    w.edge = read_normalizer(root, "edge", widths.edge, file);
    w.world = read_normalizer(root, "world", widths.world, file);
    for (const auto& [name, shape] : expected_tensors(c)) {
        const std::string key = "tensors/" + name;
        PB4U_CHECK(H5Lexists(root, "tensors", H5P_DEFAULT) > 0 && H5Lexists(root, key.c_str(), H5P_DEFAULT) > 0,
                   "'", file, "' lacks the tensor '", name, "' of shape ", shape_text(shape), ".");
        Tensor t = read_dataset(root, key, file, shape);
        PB4U_CHECK(t.shape == shape, "The tensor '", name, "' in '", file, "' has shape ", shape_text(t.shape),
                   "; the model needs ", shape_text(shape), ".");
        w.tensors.emplace(name, std::move(t));
    }
    w.source = path;
    return w;
}

}  // namespace pb4u
