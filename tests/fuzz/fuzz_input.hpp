#pragma once
// Shared by the fuzz targets: each input is written to a file (the readers take paths), read back by
// the reader under test, and any pb4u::Error is the expected outcome for a bad input. Anything else
// (a crash, a sanitizer report, another exception type, an abort) is a finding.
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <unistd.h>

#include "pb4u/error.hpp"

namespace pb4u_fuzz {

/// A per-process scratch file with the given extension, rewritten for each input.
inline std::filesystem::path write_input(const std::uint8_t* data, std::size_t size, const std::string& extension) {
    static const std::filesystem::path dir = [] {
        const char* tmp = std::getenv("TMPDIR");
        std::filesystem::path d = std::filesystem::path(tmp ? tmp : "/tmp") / ("pb4u_fuzz_" + std::to_string(getpid()));
        std::filesystem::create_directories(d);
        return d;
    }();
    const std::filesystem::path path = dir / ("input" + extension);
    std::ofstream out(path, std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
    return path;
}

/// Runs `read` and accepts pb4u::Error, the library's one way to refuse an input.
template <class Read>
void expect_error_or_success(Read&& read) {
    try {
        read();
    } catch (const pb4u::Error&) {
    }
}

}  // namespace pb4u_fuzz
