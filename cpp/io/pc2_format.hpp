#pragma once
// The PC2 point cache's fixed header (internal): read and written by cpp/io/pc2.cpp and streamed
// by cpp/sim/outputs.cpp.
#include <cstdint>
#include <cstring>

namespace pb4u::detail {

inline constexpr char kPc2Magic[12] = {'P', 'O', 'I', 'N', 'T', 'C', 'A', 'C', 'H', 'E', '2', '\0'};

/// The fixed 32-byte header of a PC2 file (little-endian, as Blender and 3ds Max write it).
#pragma pack(push, 1)
struct Pc2Header {
    char magic[12];
    std::int32_t version;
    std::int32_t points;
    float start_frame;
    float sample_rate;
    std::int32_t samples;
};
#pragma pack(pop)
static_assert(sizeof(Pc2Header) == 32, "PC2 header is 32 bytes");

/// A version-1 header for `points` points, `samples` samples.
inline Pc2Header pc2_header(std::int32_t points, std::int32_t samples, double start_frame, double sample_rate) {
    Pc2Header h{};
    std::memcpy(h.magic, kPc2Magic, sizeof kPc2Magic);
    h.version = 1;
    h.points = points;
    h.start_frame = static_cast<float>(start_frame);
    h.sample_rate = static_cast<float>(sample_rate);
    h.samples = samples;
    return h;
}

}  // namespace pb4u::detail
