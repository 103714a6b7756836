// The weight-file reader (HDF5), then the network built from what it accepted.
//
// By default an input is the file as a user would hand it over: without a valid seal it is refused
// before HDF5 sees it. With PB4U_FUZZ_SEAL=1 the harness seals each input first (CRC-32 in the
// 512-byte user block), so that HDF5 parses crafted content: that measures libhdf5 itself and
// pb4u's checks of what HDF5 returns (attributes, shapes, sizes).
#include <cstdlib>
#include <string>
#include <vector>

#include <zlib.h>

#include "fuzz_input.hpp"
#include "pb4u/network.hpp"
#include "pb4u/weights.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    static const bool seal = std::getenv("PB4U_FUZZ_SEAL") != nullptr;
    std::vector<std::uint8_t> sealed;
    if (seal) {
        char line[128];
        const unsigned long crc = crc32(crc32(0L, Z_NULL, 0), data, static_cast<uInt>(size));
        const int n = std::snprintf(line, sizeof line, "pb4u-sealed-weights crc32 %08lx length %zu\n", crc, size);
        sealed.assign(512, 0);
        std::copy(line, line + n, sealed.begin());
        sealed.insert(sealed.end(), data, data + size);
        data = sealed.data();
        size = sealed.size();
    }
    const auto path = pb4u_fuzz::write_input(data, size, ".h5");
    pb4u_fuzz::expect_error_or_success([&] {
        const pb4u::Weights w = pb4u::load_weights(path);
        (void)pb4u::Network::from_weights(w);
    });
    return 0;
}
