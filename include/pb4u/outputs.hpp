#pragma once
/// A run's output files, streamed: each frame goes into a temporary file as it is simulated, and
/// the files are renamed over their targets only when the run finishes (or is interrupted), so
/// that memory stays flat with the frame count and a failed run leaves nothing under the final
/// name. Formats by the target's name: a folder or a '#' pattern (OBJ sequence), ".pc2" (a point
/// cache, plus the first frame as OBJ beside it) and ".h5" (positions, faces, the body, energies,
/// timings and attributes).
#include <filesystem>
#include <memory>
#include <string>

#include "pb4u/types.hpp"

namespace pb4u {

struct RunResult;
struct RunSettings;

/// Receives a run's frames in order, the start first, and writes them whole or not at all.
class FrameWriter {
public:
    virtual ~FrameWriter() = default;
    /// One frame: the garment's positions and, with a body, the body's (else null).
    virtual void frame(const MatX3& garment, const MatX3* body) = 0;
    /// Writes what comes after the frames (the per-frame series and the attributes of an .h5) and
    /// renames the files over their targets. Without it (a divergence, an exception) the temporary
    /// files are removed.
    virtual void finish(const RunResult& result) = 0;
};

/// The kinds of output a path names.
enum class OutputKind { ObjSequence, Pc2, H5 };

/// The kind of output `path` names; throws pb4u::Error for an unsupported extension.
OutputKind output_kind(const std::filesystem::path& path);

/// Throws pb4u::Error unless `path` names an output pb4u can write (checked before a run).
void check_output_path(const std::filesystem::path& path);

/// Opens the output `path` for a run of `settings` (its garment's faces, its body's) whose weights
/// file is called `weights_name`.
std::unique_ptr<FrameWriter> open_output(const std::filesystem::path& path, const RunSettings& settings,
                                         const std::string& weights_name);

/// Writes a finished run's frames (RunResult::garment, RunResult::body) to `path` in one go.
void write_result(const RunResult& result, const std::filesystem::path& path, const RunSettings& settings,
                  const std::string& weights_name);

}  // namespace pb4u
