// Loads a mesh through an installed libpb4u and prints its counts.
#include <cstdio>

#include <pb4u/error.hpp>
#include <pb4u/mesh.hpp>
#include <pb4u/topology.hpp>
#include <pb4u/version.hpp>

int main(int argc, char** argv) {
    if (argc != 2) {
        std::fprintf(stderr, "usage: pb4u_consumer MESH\n");
        return 2;
    }
    try {
        const pb4u::Mesh mesh = pb4u::load_mesh(argv[1]);
        const pb4u::Topology topo = pb4u::build_topology(mesh.num_vertices(), mesh.faces);
        std::printf("pb4u %s: vertices %d faces %d edges %d\n", pb4u::version(), mesh.num_vertices(),
                    mesh.num_faces(), topo.num_edges());
        return 0;
    } catch (const pb4u::Error& e) {
        std::fprintf(stderr, "error: %s\n", e.what());
        return 1;
    }
}
