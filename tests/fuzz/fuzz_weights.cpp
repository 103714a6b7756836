// The weight-file reader (HDF5), then the network built from what it accepted.
#include "fuzz_input.hpp"
#include "pb4u/network.hpp"
#include "pb4u/weights.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    const auto path = pb4u_fuzz::write_input(data, size, ".h5");
    pb4u_fuzz::expect_error_or_success([&] {
        const pb4u::Weights w = pb4u::load_weights(path);
        (void)pb4u::Network::from_weights(w);
    });
    return 0;
}
