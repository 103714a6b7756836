// pb4u_sim: the command-line front door of pb4u. For now it loads a garment (and a body),
// builds their topology and prints what it found.
#include <cstdio>
#include <exception>
#include <string>

#include <CLI/CLI.hpp>

#include "pb4u/error.hpp"
#include "pb4u/mesh.hpp"
#include "pb4u/threads.hpp"
#include "pb4u/topology.hpp"
#include "pb4u/version.hpp"

namespace {

struct Options {
    std::string garment;
    std::string body;
    double scale = 1.0;
    std::string up = "y";
    int threads = 0;
    bool quiet = false;
};

void print_mesh(const char* role, const pb4u::Mesh& mesh) {
    const pb4u::Topology topo = pb4u::build_topology(mesh.num_vertices(), mesh.faces);
    const pb4u::RestGeometry rest = pb4u::rest_geometry(mesh.vertices, topo, 1.0);
    const Eigen::RowVector3f lo = mesh.vertices.colwise().minCoeff();
    const Eigen::RowVector3f size = mesh.vertices.colwise().maxCoeff() - lo;
    std::printf("%s: %s\n", role, mesh.source.c_str());
    std::printf("  vertices %d, triangles %d, edges %d, boundary loops %zu\n", mesh.num_vertices(),
                mesh.num_faces(), topo.num_edges(), topo.boundary_loops.size());
    std::printf("  size %.3f x %.3f x %.3f m, area %.4f m^2, mean edge %.2f mm\n", size[0], size[1], size[2],
                rest.total_area, 1000.0 * rest.mean_edge_length);
    std::printf("  welded %d, collapsed triangles dropped %d, degenerate triangles %d, isolated vertices %d,"
                " non-manifold edges %zu, inconsistently wound edges %d\n",
                mesh.report.welded_vertices, mesh.report.collapsed_faces, rest.degenerate_faces,
                topo.isolated_vertices, topo.non_manifold_edges.size(), topo.inconsistent_winding_edges);
}

int run(const Options& opt) {
    if (opt.threads > 0) pb4u::set_num_threads(opt.threads);
    pb4u::LoadOptions load;
    load.scale = opt.scale;
    load.up = opt.up == "z" ? pb4u::UpAxis::Z : pb4u::UpAxis::Y;
    const pb4u::Mesh garment = pb4u::load_mesh(opt.garment, load);
    const pb4u::Mesh body = opt.body.empty() ? pb4u::Mesh{} : pb4u::load_mesh(opt.body, load);
    if (!opt.quiet) {
        print_mesh("garment", garment);
        if (!opt.body.empty()) print_mesh("body", body);
        std::printf("threads %d\n", pb4u::num_threads());
    }
    return 0;
}

}  // namespace

int main(int argc, char** argv) {
    CLI::App app{"pb4u_sim " PB4U_VERSION_STRING " - resolution-adaptive garment simulation"};
    Options opt;
    app.add_option("--garment,-g", opt.garment, "garment mesh (OBJ, PLY, STL, glTF/GLB, FBX, COLLADA)")->required();
    app.add_option("--body,-b", opt.body, "body mesh");
    app.add_option("--scale", opt.scale, "unit scale applied to both meshes (0.01 for centimetres)")
        ->check(CLI::PositiveNumber);
    app.add_option("--up", opt.up, "up axis of the input files")->check(CLI::IsMember({"y", "z"}));
    app.add_option("--threads", opt.threads, "threads (default: PB4U_NUM_THREADS or all processors)")
        ->check(CLI::PositiveNumber);
    app.add_flag("--quiet,-q", opt.quiet, "print nothing but errors");
    app.set_version_flag("--version", PB4U_VERSION_STRING);
    try {
        app.parse(argc, argv);
    } catch (const CLI::ParseError& e) {
        return app.exit(e);
    }
    try {
        return run(opt);
    } catch (const std::exception& e) {
        std::fprintf(stderr, "pb4u_sim: error: %s\n", e.what());
        return 1;
    }
}
