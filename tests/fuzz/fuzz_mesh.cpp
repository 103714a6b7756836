// Mesh readers: OBJ (tinyobjloader) by default; PB4U_FUZZ_MESH_EXT=.ply/.stl/... picks an assimp format.
#include <cstdlib>

#include "fuzz_input.hpp"
#include "pb4u/mesh.hpp"
#include "pb4u/topology.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    static const std::string ext = [] {
        const char* e = std::getenv("PB4U_FUZZ_MESH_EXT");
        return std::string(e ? e : ".obj");
    }();
    const auto path = pb4u_fuzz::write_input(data, size, ext);
    pb4u_fuzz::expect_error_or_success([&] {
        const pb4u::Mesh mesh = pb4u::load_mesh(path);
        // what every simulation does next with a loaded garment
        const pb4u::Topology topo = pb4u::build_topology(static_cast<pb4u::Index>(mesh.vertices.rows()), mesh.faces);
        (void)pb4u::rest_geometry(mesh.vertices, topo, 1.0);
    });
    return 0;
}
