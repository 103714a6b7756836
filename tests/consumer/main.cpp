// An application built against an installed libpb4u (find_package(pb4u)): loads a garment, a body
// and a weight file, simulates frames on the still body as pb4u_sim does (pb4u::run_simulation:
// the network and the weights' own block descent sweeps, the divergence guard) and writes the last
// frame as OBJ.
//
//     pb4u_example GARMENT BODY WEIGHTS OUT.obj [FRAMES]
#include <cstdio>
#include <cstdlib>
#include <string>

#include <pb4u/error.hpp>
#include <pb4u/mesh.hpp>
#include <pb4u/runner.hpp>
#include <pb4u/version.hpp>
#include <pb4u/weights.hpp>

int main(int argc, char** argv) {
    if (argc != 5 && argc != 6) {
        std::fprintf(stderr, "usage: pb4u_example GARMENT BODY WEIGHTS OUT.obj [FRAMES]\n");
        return 2;
    }
    try {
        pb4u::RunSettings run;                                  // 30 fps, gravity, cotton, a still body
        run.garment = pb4u::load_mesh(argv[1]);
        run.body = pb4u::load_mesh(argv[2]);
        run.weights = pb4u::load_weights(argv[3]);
        run.frames = argc == 6 ? std::atoi(argv[5]) : 10;
        const pb4u::RunResult r = pb4u::run_simulation(run);
        pb4u::save_obj(argv[4], r.garment.back(), run.garment.faces);
        double total_ms = 0;
        for (const double ms : r.frame_ms) total_ms += ms;
        std::printf("pb4u %s: vertices %d K %d refine %d frames %d ms/frame %.1f wrote %s\n", pb4u::version(),
                    static_cast<int>(r.vertices), r.k, r.refine, r.frames, r.frames ? total_ms / r.frames : 0.0,
                    argv[4]);
        return 0;
    } catch (const pb4u::Error& e) {
        std::fprintf(stderr, "pb4u_example: error: %s\n", e.what());
        return 1;
    }
}
