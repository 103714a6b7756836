// The PC2 point-cache reader (body motions and outputs).
#include "fuzz_input.hpp"
#include "pb4u/motion.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    const auto path = pb4u_fuzz::write_input(data, size, ".pc2");
    pb4u_fuzz::expect_error_or_success([&] { (void)pb4u::read_pc2(path); });
    return 0;
}
