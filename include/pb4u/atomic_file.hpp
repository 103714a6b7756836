#pragma once
/// Output files are written whole or not at all: into a temporary name beside the target,
/// then renamed over it.
#include <filesystem>
#include <fstream>
#include <string>

namespace pb4u {

class AtomicFile {
public:
    /// Opens a temporary file next to `target` for writing (binary mode).
    explicit AtomicFile(const std::filesystem::path& target);
    AtomicFile(const AtomicFile&) = delete;
    AtomicFile& operator=(const AtomicFile&) = delete;
    /// Removes the temporary file unless commit() succeeded.
    ~AtomicFile();

    /// The stream to write into.
    std::ofstream& stream() { return out_; }
    /// The temporary path, for writers that need a file name (HDF5).
    const std::filesystem::path& temporary_path() const { return tmp_; }
    /// Flushes, closes and renames the temporary file over the target.
    void commit();

private:
    std::filesystem::path target_;
    std::filesystem::path tmp_;
    std::ofstream out_;
    bool committed_ = false;
};

}  // namespace pb4u
