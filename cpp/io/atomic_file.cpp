#include "pb4u/atomic_file.hpp"

#include <atomic>
#include <system_error>

#include <unistd.h>

#include "pb4u/error.hpp"

namespace pb4u {
namespace fs = std::filesystem;

namespace {
fs::path temporary_name(const fs::path& target) {
    static std::atomic<unsigned> counter{0};
    fs::path tmp = target;
    tmp += detail::concat(".tmp-", ::getpid(), "-", counter++);
    return tmp;
}
}  // namespace

AtomicFile::AtomicFile(const fs::path& target) : target_(target), tmp_(temporary_name(target)) {
    const fs::path dir = target.has_parent_path() ? target.parent_path() : fs::path(".");
    std::error_code ec;
    PB4U_CHECK(fs::is_directory(dir, ec), "Cannot write '", target.string(), "': the folder '",
               dir.string(), "' does not exist.");
    out_.open(tmp_, std::ios::binary | std::ios::trunc);
    PB4U_CHECK(out_.is_open(), "Cannot write '", target.string(), "': permission denied or disk full.");
}

AtomicFile::~AtomicFile() {
    if (!committed_) {
        out_.close();
        std::error_code ec;
        fs::remove(tmp_, ec);
    }
}

void AtomicFile::commit() {
    // a writer that needed the file name (HDF5) closed the stream and wrote the file itself
    if (out_.is_open()) {
        out_.flush();
        const bool ok = out_.good();
        out_.close();
        PB4U_CHECK(ok && !out_.fail(), "Writing '", target_.string(), "' failed (disk full?).");
    }
    std::error_code ec;
    fs::rename(tmp_, target_, ec);
    PB4U_CHECK(!ec, "Cannot replace '", target_.string(), "': ", ec.message(), ".");
    committed_ = true;
}

}  // namespace pb4u
