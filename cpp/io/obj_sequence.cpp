#include <algorithm>
#include <cstdio>
#include <system_error>

#include "pb4u/error.hpp"
#include "pb4u/mesh.hpp"
#include "pb4u/motion.hpp"

namespace pb4u {
namespace fs = std::filesystem;

namespace {

/// Splits "dir/frame_####.obj" into the text before and after the run of '#' and its width.
bool split_pattern(const std::string& pattern, std::string& head, std::string& tail, size_t& width) {
    const size_t start = pattern.find('#');
    if (start == std::string::npos) return false;
    size_t end = start;
    while (end < pattern.size() && pattern[end] == '#') ++end;
    head = pattern.substr(0, start);
    tail = pattern.substr(end);
    width = end - start;
    return true;
}

std::string frame_name(const std::string& head, const std::string& tail, size_t width, int frame) {
    std::string number = std::to_string(frame);
    if (number.size() < width) number.insert(0, width - number.size(), '0');
    return head + number + tail;
}

}  // namespace

fs::path obj_sequence_path(const std::string& pattern, int frame) {
    std::string head, tail;
    size_t width = 0;
    PB4U_CHECK(split_pattern(pattern, head, tail, width), "The output pattern '", pattern,
               "' needs a run of '#' for the frame number (e.g. out/frame_####.obj).");
    return frame_name(head, tail, width, frame);
}

std::vector<fs::path> obj_sequence_files(const std::string& pattern, int first) {
    std::error_code ec;
    std::vector<fs::path> files;
    if (fs::is_directory(pattern, ec)) {
        for (const auto& entry : fs::directory_iterator(pattern)) {
            std::string ext = entry.path().extension().string();
            std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
            if (entry.is_regular_file() && ext == ".obj") files.push_back(entry.path());
        }
        std::sort(files.begin(), files.end());
        PB4U_CHECK(!files.empty(), "The folder '", pattern, "' holds no .obj files for a mesh sequence.");
        return files;
    }
    std::string head, tail;
    size_t width = 0;
    PB4U_CHECK(split_pattern(pattern, head, tail, width), "'", pattern,
               "' is neither a folder nor a pattern with '#' for the frame number (e.g. body_####.obj).");
    for (int frame = first; fs::is_regular_file(frame_name(head, tail, width, frame), ec); ++frame) {
        files.emplace_back(frame_name(head, tail, width, frame));
    }
    PB4U_CHECK(!files.empty(), "No file matches the sequence '", pattern, "' from frame ", first, " on.");
    return files;
}

std::vector<MatX3> read_obj_sequence(const std::string& pattern) {
    std::vector<fs::path> files = obj_sequence_files(pattern, 0);
    if (files.empty()) files = obj_sequence_files(pattern, 1);
    LoadOptions raw;
    raw.weld = false;  // frames must keep the file's vertex order
    std::vector<MatX3> frames;
    for (const fs::path& file : files) {
        frames.push_back(load_mesh(file, raw).vertices);
        PB4U_CHECK(frames.back().rows() == frames.front().rows(), "'", file.string(), "' has ", frames.back().rows(),
                   " vertices; the sequence's first frame has ", frames.front().rows(), ".");
    }
    return frames;
}

void write_obj_sequence(const std::string& pattern, const std::vector<MatX3>& frames, ConstRef<MatX3i> faces,
                        int first) {
    obj_sequence_path(pattern, first);   // a pattern without '#' fails before anything is written
    for (size_t f = 0; f < frames.size(); ++f) {
        save_obj(obj_sequence_path(pattern, first + static_cast<int>(f)), frames[f], faces);
    }
}

std::unique_ptr<BodyMotion> load_mesh_sequence(const std::string& path, Index body_vertices, double fps, bool loop) {
    std::vector<MatX3> frames;
    std::string ext = fs::path(path).extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
    if (ext == ".pc2") {
        PointCache cache = read_pc2(path);
        frames = std::move(cache.frames);
        // PC2 samples are `sample_rate` frames apart.
        if (cache.sample_rate > 0.0) fps /= cache.sample_rate;
    } else {
        frames = read_obj_sequence(path);
    }
    PB4U_CHECK(frames.front().rows() == body_vertices, "The body motion '", path, "' moves ", frames.front().rows(),
               " vertices, but the body has ", body_vertices,
               ". A mesh sequence must follow the body's own vertex order.");
    return std::make_unique<SequenceMotion>(std::move(frames), fps, loop);
}

}  // namespace pb4u
