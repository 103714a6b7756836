#include "pb4u/outputs.hpp"

#include <algorithm>
#include <cctype>
#include <cstdint>
#include <cstring>
#include <system_error>
#include <vector>

#include <hdf5.h>

#include "pb4u/atomic_file.hpp"
#include "pb4u/error.hpp"
#include "pb4u/mesh.hpp"
#include "pb4u/motion.hpp"
#include "pb4u/runner.hpp"
#include "pb4u/version.hpp"
#include "../io/h5_handle.hpp"
#include "../io/pc2_format.hpp"

namespace pb4u {
namespace fs = std::filesystem;
namespace {

using detail::H5Handle;

// ---- HDF5 ---------------------------------------------------------------------------------------

void h5_dataset(hid_t file, const std::string& name, hid_t mem_type, hid_t file_type, const std::vector<hsize_t>& dims,
                const void* data) {
    H5Handle lcpl(H5Pcreate(H5P_LINK_CREATE), H5Pclose);
    H5Pset_create_intermediate_group(lcpl.get(), 1);
    H5Handle space(H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr), H5Sclose);
    H5Handle set(H5Dcreate2(file, name.c_str(), file_type, space.get(), lcpl.get(), H5P_DEFAULT, H5P_DEFAULT), H5Dclose);
    PB4U_CHECK(set.get() >= 0 && H5Dwrite(set.get(), mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data) >= 0,
               "Cannot write '", name, "' into the HDF5 output.");
}

void h5_faces(hid_t file, const std::string& name, const MatX3i& faces) {
    h5_dataset(file, name, H5T_NATIVE_INT32, H5T_STD_I32LE, {static_cast<hsize_t>(faces.rows()), 3}, faces.data());
}

void h5_series(hid_t file, const std::string& name, const std::vector<double>& v) {
    h5_dataset(file, name, H5T_NATIVE_DOUBLE, H5T_IEEE_F64LE, {static_cast<hsize_t>(v.size())}, v.data());
}

void h5_attribute(hid_t object, const char* name, double value) {
    H5Handle space(H5Screate(H5S_SCALAR), H5Sclose);
    H5Handle attr(H5Acreate2(object, name, H5T_IEEE_F64LE, space.get(), H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
    H5Awrite(attr.get(), H5T_NATIVE_DOUBLE, &value);
}

void h5_attribute(hid_t object, const char* name, const std::string& value) {
    // variable-length UTF-8: h5py reads it as str
    H5Handle type(H5Tcopy(H5T_C_S1), H5Tclose);
    H5Tset_size(type.get(), H5T_VARIABLE);
    H5Tset_cset(type.get(), H5T_CSET_UTF8);
    H5Handle space(H5Screate(H5S_SCALAR), H5Sclose);
    H5Handle attr(H5Acreate2(object, name, type.get(), space.get(), H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
    const char* text = value.c_str();
    H5Awrite(attr.get(), type.get(), &text);
}

/// An (frames × V × 3) float32 dataset that grows by one frame at a time, one chunk per frame.
class H5Frames {
public:
    H5Frames(hid_t file, const std::string& name, Index vertices) : name_(name), vertices_(static_cast<hsize_t>(vertices)) {
        const hsize_t dims[3] = {0, vertices_, 3}, max[3] = {H5S_UNLIMITED, vertices_, 3};
        const hsize_t chunk[3] = {1, std::max<hsize_t>(vertices_, 1), 3};
        H5Handle lcpl(H5Pcreate(H5P_LINK_CREATE), H5Pclose);
        H5Pset_create_intermediate_group(lcpl.get(), 1);
        H5Handle dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
        H5Pset_chunk(dcpl.get(), 3, chunk);
        H5Handle space(H5Screate_simple(3, dims, max), H5Sclose);
        set_ = std::make_unique<H5Handle>(
            H5Dcreate2(file, name.c_str(), H5T_IEEE_F32LE, space.get(), lcpl.get(), dcpl.get(), H5P_DEFAULT), H5Dclose);
        PB4U_CHECK(set_->valid(), "Cannot create '", name, "' in the HDF5 output.");
    }

    void append(const MatX3& x) {
        PB4U_CHECK(static_cast<hsize_t>(x.rows()) == vertices_, "Every frame of '", name_, "' needs ", vertices_,
                   " vertices.");
        const hsize_t dims[3] = {frames_ + 1, vertices_, 3};
        PB4U_CHECK(H5Dset_extent(set_->get(), dims) >= 0, "Cannot grow '", name_, "' in the HDF5 output.");
        H5Handle file_space(H5Dget_space(set_->get()), H5Sclose);
        const hsize_t start[3] = {frames_, 0, 0}, count[3] = {1, vertices_, 3};
        H5Sselect_hyperslab(file_space.get(), H5S_SELECT_SET, start, nullptr, count, nullptr);
        H5Handle mem_space(H5Screate_simple(3, count, nullptr), H5Sclose);
        PB4U_CHECK(H5Dwrite(set_->get(), H5T_NATIVE_FLOAT, mem_space.get(), file_space.get(), H5P_DEFAULT, x.data()) >= 0,
                   "Cannot write a frame of '", name_, "' into the HDF5 output (disk full?).");
        ++frames_;
    }

    void close() { set_.reset(); }

private:
    std::string name_;
    hsize_t vertices_, frames_ = 0;
    std::unique_ptr<H5Handle> set_;
};

/// One .h5 file: the frames as they come, the series and the attributes at the end.
class H5Writer : public FrameWriter {
public:
    H5Writer(const fs::path& path, const RunSettings& s, const std::string& weights_name)
        : out_(path), path_(path), fps_(s.fps), weights_name_(weights_name) {
        out_.stream().close();
        H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
        file_ = std::make_unique<H5Handle>(
            H5Fcreate(out_.temporary_path().string().c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT), H5Fclose);
        PB4U_CHECK(file_->valid(), "Cannot create the HDF5 output '", path.string(), "'.");
        garment_ = std::make_unique<H5Frames>(file_->get(), "garment/positions", s.garment.num_vertices());
        h5_faces(file_->get(), "garment/faces", s.garment.faces);
        if (s.body) {
            body_ = std::make_unique<H5Frames>(file_->get(), "body/positions", s.body->num_vertices());
            h5_faces(file_->get(), "body/faces", s.body->faces);
        }
    }

    void frame(const MatX3& garment, const MatX3* body) override {
        garment_->append(garment);
        if (body_ && body != nullptr) body_->append(*body);
    }

    void finish(const RunResult& r) override {
        const hid_t f = file_->get();
        for (const auto& [term, values] : r.energy) h5_series(f, "energy/" + term, values);
        for (const auto& [stage, values] : r.timing) h5_series(f, "timing/" + stage, values);
        h5_series(f, "stretch", r.stretch);
        if (!r.penetration.empty()) h5_series(f, "penetration", r.penetration);
        h5_series(f, "frame_ms", r.frame_ms);
        h5_attribute(f, "fps", fps_);
        h5_attribute(f, "K", static_cast<double>(r.k));
        h5_attribute(f, "frames", static_cast<double>(r.frames_done()));
        h5_attribute(f, "weights", weights_name_);
        h5_attribute(f, "version", std::string(version()));
        std::string effects;
        for (const std::string& e : r.effects) effects += (effects.empty() ? "" : ",") + e;
        h5_attribute(f, "effects", effects);
        garment_->close();
        if (body_) body_->close();
        PB4U_CHECK(H5Fflush(f, H5F_SCOPE_GLOBAL) >= 0, "Writing the HDF5 output '", path_.string(), "' failed (disk full?).");
        file_.reset();
        out_.commit();
    }

private:
    AtomicFile out_;                      // destroyed last: removes the file unless committed
    fs::path path_;
    double fps_;
    std::string weights_name_;
    std::unique_ptr<H5Handle> file_;      // closed after its datasets
    std::unique_ptr<H5Frames> garment_, body_;
};

// ---- PC2 ----------------------------------------------------------------------------------------

using detail::Pc2Header;

/// A point cache written frame by frame; its sample count goes into the header at the end; the
/// first frame as OBJ beside it (for the topology).
class Pc2Writer : public FrameWriter {
public:
    Pc2Writer(const fs::path& path, const RunSettings& s) : out_(path), path_(path), faces_(s.garment.faces) {
        header_ = detail::pc2_header(static_cast<std::int32_t>(s.garment.num_vertices()), 0, 0.0, 1.0);
        out_.stream().write(reinterpret_cast<const char*>(&header_), sizeof header_);
    }

    void frame(const MatX3& garment, const MatX3*) override {
        if (header_.samples == 0) first_ = garment;
        out_.stream().write(reinterpret_cast<const char*>(garment.data()),
                            static_cast<std::streamsize>(sizeof(float) * garment.size()));
        PB4U_CHECK(out_.stream().good(), "Writing '", path_.string(), "' failed (disk full?).");
        ++header_.samples;
    }

    void finish(const RunResult&) override {
        PB4U_CHECK(header_.samples > 0, "A point cache needs at least one frame.");
        out_.stream().seekp(0);
        out_.stream().write(reinterpret_cast<const char*>(&header_), sizeof header_);
        fs::path first = path_;
        save_obj(first.replace_extension(".obj"), first_, faces_);
        out_.commit();
    }

private:
    AtomicFile out_;
    fs::path path_;
    MatX3i faces_;
    MatX3 first_;
    Pc2Header header_{};
};

// ---- OBJ sequence -------------------------------------------------------------------------------

/// One OBJ per frame, each written under a temporary name and all renamed at the end.
class ObjSequenceWriter : public FrameWriter {
public:
    ObjSequenceWriter(const fs::path& path, const RunSettings& s) : faces_(s.garment.faces) {
        pattern_ = path.string();
        if (path.filename().string().find('#') == std::string::npos) {
            fs::create_directories(path);
            pattern_ = (path / "frame_####.obj").string();
        } else if (path.has_parent_path()) {
            fs::create_directories(path.parent_path());
        }
        obj_sequence_path(pattern_, 0);   // checks the pattern
    }

    ~ObjSequenceWriter() override {
        std::error_code ec;
        for (const fs::path& p : pending_) fs::remove(partial(p), ec);
    }

    void frame(const MatX3& garment, const MatX3*) override {
        const fs::path target = obj_sequence_path(pattern_, static_cast<int>(pending_.size()));
        save_obj(partial(target), garment, faces_);
        pending_.push_back(target);
    }

    void finish(const RunResult&) override {
        for (size_t i = 0; i < pending_.size(); ++i) {
            std::error_code ec;
            fs::rename(partial(pending_[i]), pending_[i], ec);
            PB4U_CHECK(!ec, "Cannot write '", pending_[i].string(), "': ", ec.message(), ".");
        }
        pending_.clear();
    }

private:
    static fs::path partial(const fs::path& target) { return fs::path(target.string() + ".partial"); }
    std::string pattern_;
    MatX3i faces_;
    std::vector<fs::path> pending_;
};

}  // namespace

OutputKind output_kind(const fs::path& path) {
    std::string ext = path.extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
    const std::string name = path.filename().string();
    if (ext == ".pc2") return OutputKind::Pc2;
    if (ext == ".h5" || ext == ".hdf5") return OutputKind::H5;
    if (name.find('#') != std::string::npos && ext == ".obj") return OutputKind::ObjSequence;
    PB4U_CHECK(ext.empty(), "The output '", path.string(), "' has an unsupported format: use a folder, a pattern "
               "such as out/frame_####.obj, a .pc2 point cache or an .h5 file.");
    return OutputKind::ObjSequence;  // a folder
}

void check_output_path(const fs::path& path) {
    const OutputKind kind = output_kind(path);
    const fs::path parent = path.has_parent_path() ? path.parent_path() : fs::path(".");
    std::error_code ec;
    PB4U_CHECK(kind == OutputKind::ObjSequence || fs::is_directory(parent, ec), "The output folder '",
               parent.string(), "' does not exist.");
}

std::unique_ptr<FrameWriter> open_output(const fs::path& path, const RunSettings& s, const std::string& weights_name) {
    switch (output_kind(path)) {
        case OutputKind::Pc2: return std::make_unique<Pc2Writer>(path, s);
        case OutputKind::H5: return std::make_unique<H5Writer>(path, s, weights_name);
        case OutputKind::ObjSequence: break;
    }
    return std::make_unique<ObjSequenceWriter>(path, s);
}

void write_result(const RunResult& r, const fs::path& path, const RunSettings& s, const std::string& weights_name) {
    PB4U_CHECK(!r.garment.empty(), "The run kept no frames to write (RunSettings::keep_frames was off); give its "
               "outputs to run_simulation instead.");
    const std::unique_ptr<FrameWriter> out = open_output(path, s, weights_name);
    for (size_t t = 0; t < r.garment.size(); ++t) out->frame(r.garment[t], t < r.body.size() ? &r.body[t] : nullptr);
    out->finish(r);
}

}  // namespace pb4u
