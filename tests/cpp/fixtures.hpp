#pragma once
// Small meshes built in code, and helpers shared by the C++ tests.
#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "pb4u/types.hpp"

namespace pb4u::test {

/// (n+1)² vertices on a `size`-metre square in the xz-plane (y = 0), 2n² triangles facing +y.
inline void grid(int n, double size, MatX3& v, MatX3i& f) {
    v.resize((n + 1) * (n + 1), 3);
    f.resize(2 * n * n, 3);
    for (int i = 0; i <= n; ++i)
        for (int j = 0; j <= n; ++j)
            v.row(i * (n + 1) + j) << static_cast<Scalar>(size * j / n), 0.f, static_cast<Scalar>(size * i / n);
    int t = 0;
    for (int i = 0; i < n; ++i)
        for (int j = 0; j < n; ++j) {
            const Index a = i * (n + 1) + j, b = a + 1, c = a + n + 1, d = c + 1;
            f.row(t++) << a, c, b;  // counter-clockwise seen from +y
            f.row(t++) << b, c, d;
        }
}

/// A regular tetrahedron, outward-facing.
inline void tetrahedron(MatX3& v, MatX3i& f) {
    v.resize(4, 3);
    v << 1, 1, 1, 1, -1, -1, -1, 1, -1, -1, -1, 1;
    f.resize(4, 3);
    f << 0, 1, 2, 0, 3, 1, 0, 2, 3, 1, 3, 2;
}

/// A closed UV sphere of radius r centred at the origin, outward-facing: `rings` latitude bands,
/// `segments` longitude bands.
inline void sphere(double r, int rings, int segments, MatX3& v, MatX3i& f) {
    v.resize(2 + (rings - 1) * segments, 3);
    v.row(0) << 0.f, static_cast<Scalar>(r), 0.f;
    v.row(1) << 0.f, static_cast<Scalar>(-r), 0.f;
    const double pi = 3.14159265358979323846;
    for (int i = 1; i < rings; ++i)
        for (int j = 0; j < segments; ++j) {
            const double theta = pi * i / rings, phi = 2 * pi * j / segments;
            v.row(2 + (i - 1) * segments + j) << static_cast<Scalar>(r * std::sin(theta) * std::cos(phi)),
                static_cast<Scalar>(r * std::cos(theta)), static_cast<Scalar>(r * std::sin(theta) * std::sin(phi));
        }
    const auto at = [&](int i, int j) { return static_cast<Index>(2 + (i - 1) * segments + (j % segments)); };
    std::vector<Index> tris;
    for (int j = 0; j < segments; ++j) {
        tris.insert(tris.end(), {0, at(1, j + 1), at(1, j)});
        tris.insert(tris.end(), {1, at(rings - 1, j), at(rings - 1, j + 1)});
        for (int i = 1; i < rings - 1; ++i) {
            tris.insert(tris.end(), {at(i, j), at(i, j + 1), at(i + 1, j)});
            tris.insert(tris.end(), {at(i, j + 1), at(i + 1, j + 1), at(i + 1, j)});
        }
    }
    f = Eigen::Map<const MatX3i>(tris.data(), static_cast<Eigen::Index>(tris.size() / 3), 3);
}

/// A sphere of radius r under the corner region of a grid sheet: its top `gap` below the sheet's
/// plane, centred at (0.3, ·, 0.3) (the grid spans [0, size]² at y = 0).
inline void sphere_under_sheet(double r, double gap, int rings, int segments, MatX3& v, MatX3i& f) {
    sphere(r, rings, segments, v, f);
    v.col(1).array() -= static_cast<Scalar>(r + gap);
    v.col(0).array() += 0.3f;
    v.col(2).array() += 0.3f;
}

/// A fresh empty folder under the system's temporary directory.
inline std::filesystem::path temp_dir(const std::string& name) {
    const auto dir = std::filesystem::temp_directory_path() / ("pb4u_test_" + name);
    std::filesystem::remove_all(dir);
    std::filesystem::create_directories(dir);
    return dir;
}

inline std::filesystem::path write_text(const std::filesystem::path& path, const std::string& text) {
    std::ofstream(path) << text;
    return path;
}

/// The third-party meshes folder, or an empty path when it is absent.
inline std::filesystem::path shared_data() {
    const std::filesystem::path dir(PB4U_SHARED_DATA_DIR);
    return std::filesystem::is_directory(dir) ? dir : std::filesystem::path();
}

}  // namespace pb4u::test
