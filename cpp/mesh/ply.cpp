// pb4u's own PLY reader. Debian 12 packages no PLY library other than assimp, and assimp 5.2's PLY
// reader loops without end on some malformed headers, aborts on bytes in ASCII data and reads out
// of bounds on faces that name missing vertices (all found by tools/fuzz.sh). PLY is small enough
// to read completely and check every value: the header's keywords and types, that the announced
// elements fit in the file, that every ASCII value is a number and every index names a vertex.
#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <limits>
#include <sstream>
#include <string>

#include "pb4u/error.hpp"
#include "raw_mesh.hpp"

namespace pb4u::detail {
namespace fs = std::filesystem;

namespace {

enum class Kind { Int8, UInt8, Int16, UInt16, Int32, UInt32, Float32, Float64, None };
enum class Format { Ascii, LittleEndian, BigEndian };

Kind kind_of(const std::string& name) {
    static const std::pair<const char*, Kind> kinds[] = {
        {"char", Kind::Int8},     {"int8", Kind::Int8},       {"uchar", Kind::UInt8},    {"uint8", Kind::UInt8},
        {"short", Kind::Int16},   {"int16", Kind::Int16},     {"ushort", Kind::UInt16},  {"uint16", Kind::UInt16},
        {"int", Kind::Int32},     {"int32", Kind::Int32},     {"uint", Kind::UInt32},    {"uint32", Kind::UInt32},
        {"float", Kind::Float32}, {"float32", Kind::Float32}, {"double", Kind::Float64}, {"float64", Kind::Float64}};
    for (const auto& [n, k] : kinds) {
        if (name == n) return k;
    }
    return Kind::None;
}

int size_of(Kind k) {
    switch (k) {
        case Kind::Int8: case Kind::UInt8: return 1;
        case Kind::Int16: case Kind::UInt16: return 2;
        case Kind::Int32: case Kind::UInt32: case Kind::Float32: return 4;
        case Kind::Float64: return 8;
        case Kind::None: break;
    }
    return 0;
}

struct Property {
    std::string name;
    Kind value = Kind::None;
    Kind count = Kind::None;  ///< the list's length type; None for a scalar property
    bool is_list() const { return count != Kind::None; }
};

struct Element {
    std::string name;
    std::uint64_t count = 0;
    std::vector<Property> properties;
};

struct Header {
    Format format = Format::Ascii;
    std::vector<Element> elements;
    size_t data_offset = 0;
};

/// Printable, shortened text of a file's bytes for an error message.
std::string shown(const std::string& text, size_t limit) {
    std::string out;
    for (const char c : text.substr(0, limit)) out += std::isprint(static_cast<unsigned char>(c)) ? c : '?';
    return out;
}

Header parse_header(const std::string& data, const std::string& where) {
    auto bad = [&](int line, const std::string& why) {
        fail(where, " has a malformed header (line ", line, "): ", why, ".");
    };
    const size_t limit = std::min<size_t>(data.size(), 65536);
    Header header;
    size_t pos = 0;
    int number = 0;
    bool ended = false;
    while (pos < limit && !ended) {
        const size_t eol = data.find('\n', pos);
        if (eol == std::string::npos || eol >= limit) break;
        std::string line = data.substr(pos, eol - pos);
        pos = eol + 1;
        ++number;
        if (!line.empty() && line.back() == '\r') line.pop_back();
        std::istringstream words(line);
        std::string key;
        words >> key;
        if (number == 1) {
            if (key != "ply") bad(1, "it does not start with 'ply'");
            continue;
        }
        if (key == "comment" || key == "obj_info") continue;
        std::vector<std::string> f;
        for (std::string w; words >> w;) f.push_back(w);
        if (key == "format") {
            if (f.size() != 2 || f[1] != "1.0" ||
                (f[0] != "ascii" && f[0] != "binary_little_endian" && f[0] != "binary_big_endian")) {
                bad(number, "'format' must be ascii, binary_little_endian or binary_big_endian, version 1.0");
            }
            header.format = f[0] == "ascii" ? Format::Ascii
                            : f[0] == "binary_little_endian" ? Format::LittleEndian
                                                             : Format::BigEndian;
        } else if (key == "element") {
            const bool digits = f.size() == 2 && !f[1].empty() && f[1].size() <= 12 &&
                                std::all_of(f[1].begin(), f[1].end(), [](unsigned char c) { return std::isdigit(c); });
            if (!digits) bad(number, "'element' needs a name and a count");
            header.elements.push_back({f[0], std::stoull(f[1]), {}});
        } else if (key == "property") {
            if (header.elements.empty()) bad(number, "a property comes before any element");
            Property p;
            if (f.size() == 4 && f[0] == "list" && kind_of(f[1]) != Kind::None && kind_of(f[2]) != Kind::None) {
                p = {f[3], kind_of(f[2]), kind_of(f[1])};
                if (p.count == Kind::Float32 || p.count == Kind::Float64) bad(number, "a list's length must be an integer type");
            } else if (f.size() == 2 && kind_of(f[0]) != Kind::None) {
                p = {f[1], kind_of(f[0]), Kind::None};
            } else {
                bad(number, "'property' needs a type and a name, or 'list', two types and a name");
            }
            header.elements.back().properties.push_back(p);
        } else if (key == "end_header" && f.empty()) {
            ended = true;
        } else {
            bad(number, "unknown keyword '" + shown(key, 24) + "'");
        }
    }
    if (!ended) fail(where, " has no 'end_header' within its first 64 KiB.");
    header.data_offset = pos;
    return header;
}

/// Reads the values of a PLY body one at a time, in ASCII or binary.
class ValueReader {
public:
    ValueReader(const std::string& data, size_t pos, Format format, const std::string& where)
        : data_(data), pos_(pos), format_(format), where_(where) {
        const std::uint16_t probe = 1;
        const bool host_little = *reinterpret_cast<const unsigned char*>(&probe) == 1;
        swap_ = format != Format::Ascii && host_little != (format == Format::LittleEndian);
    }

    size_t remaining() const { return data_.size() - pos_; }

    double next(Kind kind) {
        ++index_;
        return format_ == Format::Ascii ? next_ascii() : next_binary(kind);
    }

    /// A count or an index: a whole number within [0, limit).
    std::uint64_t next_whole(Kind kind, std::uint64_t limit, const char* what) {
        const double v = next(kind);
        if (!(v >= 0.0 && v < static_cast<double>(limit)) || std::floor(v) != v) {
            PB4U_CHECK(limit > 0, where_, " has ", what, " ", v, " (value ", index_, "), but no vertices.");
            fail(where_, " has ", what, " ", v, " (value ", index_, "), which must be a whole number from 0 to ",
                 limit - 1, ".");
        }
        return static_cast<std::uint64_t>(v);
    }

    [[noreturn]] void truncated() const {
        fail(where_, " is truncated: its header announces more elements than the file holds.");
    }

private:
    double next_ascii() {
        while (pos_ < data_.size() && std::isspace(static_cast<unsigned char>(data_[pos_]))) ++pos_;
        if (pos_ == data_.size()) truncated();
        const char* start = data_.c_str() + pos_;
        char* end = nullptr;
        const double v = std::strtod(start, &end);
        const size_t stop = static_cast<size_t>(end - data_.c_str());
        if (end == start || (stop < data_.size() && !std::isspace(static_cast<unsigned char>(data_[stop])))) {
            size_t token_end = pos_;
            while (token_end < data_.size() && !std::isspace(static_cast<unsigned char>(data_[token_end]))) ++token_end;
            fail(where_, " holds '", shown(data_.substr(pos_, token_end - pos_), 16),
                 "' where its ASCII data needs a number (value ", index_, ").");
        }
        pos_ = stop;
        return v;
    }

    double next_binary(Kind kind) {
        const int size = size_of(kind);
        if (remaining() < static_cast<size_t>(size)) truncated();
        unsigned char bytes[8];
        std::memcpy(bytes, data_.data() + pos_, static_cast<size_t>(size));
        pos_ += static_cast<size_t>(size);
        if (swap_) std::reverse(bytes, bytes + size);
        switch (kind) {
            case Kind::Int8: return static_cast<double>(static_cast<std::int8_t>(bytes[0]));
            case Kind::UInt8: return static_cast<double>(bytes[0]);
            case Kind::Int16: return as<std::int16_t>(bytes);
            case Kind::UInt16: return as<std::uint16_t>(bytes);
            case Kind::Int32: return as<std::int32_t>(bytes);
            case Kind::UInt32: return as<std::uint32_t>(bytes);
            case Kind::Float32: return as<float>(bytes);
            case Kind::Float64: return as<double>(bytes);
            case Kind::None: break;
        }
        return 0.0;
    }

    template <typename T>
    static double as(const unsigned char* bytes) {
        T v;
        std::memcpy(&v, bytes, sizeof(T));
        return static_cast<double>(v);
    }

    const std::string& data_;
    size_t pos_;
    Format format_;
    const std::string& where_;
    bool swap_ = false;   ///< the file's byte order is not the host's
    std::uint64_t index_ = 0;
};

}  // namespace

RawMesh read_ply(const fs::path& path) {
    const std::string where = "The PLY file '" + path.string() + "'";
    std::ifstream in(path, std::ios::binary);
    PB4U_CHECK(in, "Cannot open the PLY file '", path.string(), "'.");
    std::string data(static_cast<size_t>(fs::file_size(path)), '\0');
    in.read(data.data(), static_cast<std::streamsize>(data.size()));
    data.resize(static_cast<size_t>(in.gcount()));

    const Header header = parse_header(data, where);
    const bool ascii = header.format == Format::Ascii;

    // The announced elements must fit in the file before anything is allocated for them: every
    // ASCII value needs a digit and a separator (the last separator may be missing), every binary
    // value its size, every list at least its length.
    long double needed = 0;
    const Element* vertex = nullptr;
    const Element* face = nullptr;
    for (const Element& e : header.elements) {
        long double bytes = 0;
        for (const Property& p : e.properties) bytes += ascii ? 2 : size_of(p.is_list() ? p.count : p.value);
        needed += bytes * static_cast<long double>(e.count);
        if (e.name == "vertex" && vertex == nullptr) vertex = &e;
        if (e.name == "face" && face == nullptr) face = &e;
    }
    if (needed > static_cast<long double>(data.size() - header.data_offset) + 1) {
        fail(where, " is truncated: its header announces more elements than the file holds.");
    }
    PB4U_CHECK(vertex != nullptr, where, " has no 'vertex' element.");
    const std::uint64_t vertex_count = vertex->count;
    PB4U_CHECK(vertex_count <= static_cast<std::uint64_t>(std::numeric_limits<Index>::max()), where, " has ",
               vertex_count, " vertices, more than pb4u can index.");
    int axis_of[3] = {-1, -1, -1};
    for (int a = 0; a < 3; ++a) {
        const char* name = a == 0 ? "x" : a == 1 ? "y" : "z";
        for (size_t i = 0; i < vertex->properties.size(); ++i) {
            if (vertex->properties[i].name == name && !vertex->properties[i].is_list()) axis_of[a] = static_cast<int>(i);
        }
        PB4U_CHECK(axis_of[a] >= 0, where, "'s vertex element has no scalar property '", name, "'.");
    }
    int indices_of = -1;
    if (face != nullptr) {
        for (size_t i = 0; i < face->properties.size(); ++i) {
            const Property& p = face->properties[i];
            if (p.is_list() && (p.name == "vertex_indices" || p.name == "vertex_index")) indices_of = static_cast<int>(i);
        }
        PB4U_CHECK(indices_of >= 0, where, "'s face element has no 'vertex_indices' list.");
        const Kind k = face->properties[static_cast<size_t>(indices_of)].value;
        PB4U_CHECK(k != Kind::Float32 && k != Kind::Float64, where, "'s vertex indices must be an integer type.");
    }

    RawMesh raw;
    raw.xyz.reserve(3 * static_cast<size_t>(vertex_count));
    ValueReader values(data, header.data_offset, header.format, where);
    std::vector<Index> polygon;
    for (const Element& e : header.elements) {
        const bool is_vertex = &e == vertex, is_face = &e == face;
        for (std::uint64_t item = 0; item < e.count; ++item) {
            Scalar xyz[3] = {0, 0, 0};
            for (size_t i = 0; i < e.properties.size(); ++i) {
                const Property& p = e.properties[i];
                if (!p.is_list()) {
                    const double v = values.next(p.value);
                    if (is_vertex) {
                        for (int a = 0; a < 3; ++a) {
                            if (axis_of[a] == static_cast<int>(i)) xyz[a] = static_cast<Scalar>(v);
                        }
                    }
                    continue;
                }
                // a list cannot be longer than the bytes that are left
                const std::uint64_t room = ascii ? values.remaining() / 2 + 1
                                                 : values.remaining() / static_cast<size_t>(size_of(p.value));
                const std::uint64_t n = values.next_whole(p.count, std::uint64_t{1} << 53, "a list length");
                if (n > room) values.truncated();
                const bool indices = is_face && static_cast<int>(i) == indices_of;
                polygon.clear();
                for (std::uint64_t j = 0; j < n; ++j) {
                    if (indices) {
                        polygon.push_back(static_cast<Index>(values.next_whole(p.value, vertex_count, "a vertex index")));
                    } else {
                        (void)values.next(p.value);
                    }
                }
                // polygons become fans of triangles; points and lines are no surface and are left out
                for (size_t j = 1; indices && j + 1 < polygon.size(); ++j) {
                    raw.tri.insert(raw.tri.end(), {polygon[0], polygon[j], polygon[j + 1]});
                }
            }
            if (is_vertex) raw.xyz.insert(raw.xyz.end(), xyz, xyz + 3);
        }
    }
    return raw;
}

}  // namespace pb4u::detail
