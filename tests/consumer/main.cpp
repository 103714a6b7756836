// An application built against an installed libpb4u (find_package(pb4u)): loads a garment, a body
// and a weight file, simulates frames on the still body and writes the last frame as OBJ.
//
//     pb4u_example GARMENT BODY WEIGHTS OUT.obj [FRAMES]
#include <cstdio>
#include <cstdlib>
#include <string>

#include <pb4u/body_query.hpp>
#include <pb4u/error.hpp>
#include <pb4u/mesh.hpp>
#include <pb4u/simulator.hpp>
#include <pb4u/version.hpp>
#include <pb4u/weights.hpp>

int main(int argc, char** argv) {
    if (argc != 5 && argc != 6) {
        std::fprintf(stderr, "usage: pb4u_example GARMENT BODY WEIGHTS OUT.obj [FRAMES]\n");
        return 2;
    }
    try {
        const pb4u::Mesh garment = pb4u::load_mesh(argv[1]);
        const pb4u::Mesh body = pb4u::load_mesh(argv[2]);
        const pb4u::Weights weights = pb4u::load_weights(argv[3]);
        const int frames = argc == 6 ? std::atoi(argv[5]) : 10;

        pb4u::Simulator sim(weights, garment.vertices, garment.faces);
        const pb4u::BodyQuery body_now(body.vertices, body.faces);   // a still body: one index
        const pb4u::BodyFrame frame(&body_now, body.vertices.data(), body.num_vertices());
        pb4u::FrameParams params;                                     // 30 fps, gravity, cotton

        pb4u::MatX3 prev = garment.vertices, x = garment.vertices, next(garment.num_vertices(), 3);
        pb4u::push_out(body_now, x);
        prev = x;
        double total_ms = 0;
        for (int t = 0; t < frames; ++t) {
            sim.step(x, prev, params, frame, next);
            total_ms += sim.last_timings().total_ms;
            prev.swap(x);
            x.swap(next);
        }
        pb4u::save_obj(argv[4], x, garment.faces);
        std::printf("pb4u %s: vertices %d K %d frames %d ms/frame %.1f wrote %s\n", pb4u::version(),
                    garment.num_vertices(), sim.steps(), frames, frames ? total_ms / frames : 0.0, argv[4]);
        return 0;
    } catch (const pb4u::Error& e) {
        std::fprintf(stderr, "pb4u_example: error: %s\n", e.what());
        return 1;
    }
}
