#include <cstdio>

#include "pb4u/atomic_file.hpp"
#include "pb4u/error.hpp"
#include "pb4u/mesh.hpp"

namespace pb4u {

void save_obj(const std::filesystem::path& path, ConstRef<MatX3> vertices, ConstRef<MatX3i> faces) {
    validate_mesh(vertices, faces, "mesh to write");
    AtomicFile file(path);
    std::ofstream& out = file.stream();
    out << "# pb4u\n";
    char line[96];
    for (Eigen::Index i = 0; i < vertices.rows(); ++i) {
        // %.9g keeps every float32 bit: a written mesh reads back identical.
        std::snprintf(line, sizeof line, "v %.9g %.9g %.9g\n", vertices(i, 0), vertices(i, 1), vertices(i, 2));
        out << line;
    }
    for (Eigen::Index f = 0; f < faces.rows(); ++f) {
        out << "f " << faces(f, 0) + 1 << ' ' << faces(f, 1) + 1 << ' ' << faces(f, 2) + 1 << '\n';
    }
    file.commit();
}

}  // namespace pb4u
