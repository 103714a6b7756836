#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <system_error>

#include "pb4u/atomic_file.hpp"
#include "pb4u/error.hpp"
#include "pb4u/motion.hpp"
#include "pc2_format.hpp"

namespace pb4u {
using detail::kPc2Magic;
using Header = detail::Pc2Header;

PointCache read_pc2(const std::filesystem::path& path) {
    std::error_code ec;
    PB4U_CHECK(std::filesystem::is_regular_file(path, ec), "The point cache '", path.string(), "' does not exist.");
    std::ifstream in(path, std::ios::binary);
    Header h{};
    in.read(reinterpret_cast<char*>(&h), sizeof h);
    PB4U_CHECK(in.gcount() == sizeof h && std::memcmp(h.magic, kPc2Magic, sizeof kPc2Magic) == 0, "'", path.string(),
               "' is not a PC2 point cache (its header does not start with POINTCACHE2).");
    PB4U_CHECK(h.version == 1, "The point cache '", path.string(), "' has version ", h.version, "; pb4u reads version 1.");
    PB4U_CHECK(h.points > 0 && h.samples > 0, "The point cache '", path.string(), "' has ", h.points, " points and ",
               h.samples, " samples; both must be positive.");
    const auto size = std::filesystem::file_size(path, ec);
    const std::uintmax_t expected = sizeof h + std::uintmax_t(12) * std::uintmax_t(h.points) * std::uintmax_t(h.samples);
    PB4U_CHECK(!ec && size == expected, "The point cache '", path.string(), "' is ", size, " bytes; its header promises ",
               expected, " (", h.samples, " samples of ", h.points, " points). Is it truncated?");
    PointCache cache;
    cache.start_frame = h.start_frame;
    cache.sample_rate = h.sample_rate;
    cache.frames.resize(static_cast<size_t>(h.samples));
    for (MatX3& frame : cache.frames) {
        frame.resize(h.points, 3);
        in.read(reinterpret_cast<char*>(frame.data()), static_cast<std::streamsize>(sizeof(float) * frame.size()));
        PB4U_CHECK(in.good(), "Reading the point cache '", path.string(), "' failed.");
        PB4U_CHECK(frame.allFinite(), "The point cache '", path.string(), "' holds a non-finite position.");
    }
    return cache;
}

void write_pc2(const std::filesystem::path& path, const std::vector<MatX3>& frames, double start_frame,
               double sample_rate) {
    PB4U_CHECK(!frames.empty(), "A point cache needs at least one frame.");
    const Header h = detail::pc2_header(static_cast<std::int32_t>(frames.front().rows()),
                                        static_cast<std::int32_t>(frames.size()), start_frame, sample_rate);
    AtomicFile file(path);
    file.stream().write(reinterpret_cast<const char*>(&h), sizeof h);
    for (const MatX3& frame : frames) {
        PB4U_CHECK(frame.rows() == h.points, "Every frame of a point cache needs ", h.points, " points.");
        file.stream().write(reinterpret_cast<const char*>(frame.data()),
                            static_cast<std::streamsize>(sizeof(float) * frame.size()));
    }
    file.commit();
}

}  // namespace pb4u
