// The scene-file reader (TOML) and the checks that turn a scene into run settings.
#include "fuzz_input.hpp"
#include "pb4u/scene.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    const auto path = pb4u_fuzz::write_input(data, size, ".toml");
    pb4u_fuzz::expect_error_or_success([&] { (void)pb4u::load_scene(path); });
    return 0;
}
