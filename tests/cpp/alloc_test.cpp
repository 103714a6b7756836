// After its first step, a simulator step and a block descent step allocate no memory: every malloc
// of this executable is counted while a step runs (the allocator's own symbols are interposed here,
// nowhere else).
#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#include "fixtures.hpp"
#include "pb4u/block_descent.hpp"
#include "pb4u/body_query.hpp"
#include "pb4u/simulator.hpp"
#include "pb4u/threads.hpp"
#include "pb4u/weights.hpp"

extern "C" {
void* __libc_malloc(size_t);
void* __libc_calloc(size_t, size_t);
void* __libc_realloc(void*, size_t);
void* __libc_memalign(size_t, size_t);
void __libc_free(void*);
}

namespace {
std::atomic<bool> counting{false};
std::atomic<long> allocations{0};
void count() {
    if (counting.load(std::memory_order_relaxed)) allocations.fetch_add(1, std::memory_order_relaxed);
}
}  // namespace

extern "C" {
void* malloc(size_t n) {
    count();
    return __libc_malloc(n);
}
void* calloc(size_t n, size_t m) {
    count();
    return __libc_calloc(n, m);
}
void* realloc(void* p, size_t n) {
    count();
    return __libc_realloc(p, n);
}
void* memalign(size_t a, size_t n) {
    count();
    return __libc_memalign(a, n);
}
void* aligned_alloc(size_t a, size_t n) {
    count();
    return __libc_memalign(a, n);
}
int posix_memalign(void** out, size_t a, size_t n) {
    count();
    *out = __libc_memalign(a, n);
    return *out ? 0 : 12;
}
void free(void* p) { __libc_free(p); }
}

int main() {
    using namespace pb4u;
    const Weights weights = load_weights(PB4U_SOURCE_DIR "/assets/pb4u_default.h5");
    MatX3 v, body_v;
    MatX3i f, body_f;
    test::grid(40, 0.6, v, f);
    test::sphere_under_sheet(0.25, 0.01, 20, 40, body_v, body_f);
    const BodyQuery body(body_v, body_f);
    const BodyFrame frame(&body, body_v.data(), static_cast<Index>(body_v.rows()));
    int failures = 0;
    for (const int threads : {1, 2}) {
        for (const char* propagation : {"weights", "forced"}) {
            set_num_threads(threads);
            // allocations, not stability: the guard off
            Simulator sim(weights, v, f,
                          SimulatorOptions{std::strcmp(propagation, "forced") == 0 ? 5 : 0, std::nullopt,
                                           DivergenceLimits{0.0, 0.0, 0.0, 0}});
            std::vector<std::uint8_t> mask(static_cast<size_t>(v.rows()), 0);
            mask[0] = 1;
            sim.set_pins(mask, v);
            MatX3 prev = v, x = v, next(v.rows(), 3);
            const FrameParams p;
            long during = 0;
            for (int t = 0; t < 4; ++t) {
                allocations = 0;
                counting = t >= 1;   // the first step may size buffers
                sim.step(x, prev, p, frame, next);
                counting = false;
                if (t >= 1) during += allocations.load();
                prev.swap(x);
                x.swap(next);
            }
            std::printf("threads %d, K %s (%d), world edges %d: %ld allocations in 3 steps\n", threads, propagation,
                        sim.steps(), sim.last_world_edges(), during);
            if (during != 0 || sim.last_world_edges() == 0 || !x.allFinite()) ++failures;
        }
    }
    // block descent on the same sheet and sphere, falling, with Chebyshev acceleration; with a pin,
    // and without one (so with the rigid shift)
    for (const int threads : {1, 2}) for (const bool pin : {true, false}) {
        set_num_threads(threads);
        BlockDescent vbd(v, f);
        std::vector<std::uint8_t> mask(static_cast<size_t>(v.rows()), 0);
        mask[0] = pin ? 1 : 0;
        const MatX3d targets = v.cast<double>();
        MatX3d x_t = v.cast<double>(), v_t = MatX3d::Zero(v.rows(), 3), x;
        v_t.col(1).array() = -0.005;
        EnergyConfig config;
        config.collision_weight = 5e5;
        BlockDescentOptions options;
        options.iterations = 12;
        long during = 0;
        int accelerated = 0;
        double shifted = 0.0;
        for (int t = 0; t < 4; ++t) {
            allocations = 0;
            counting = t >= 1;
            const BlockDescentReport r = vbd.step(x_t, v_t, Material{}, 1.0 / 30.0, Vec3d(0, -9.81, 0), config, &body,
                                                  nullptr, mask, &targets, options, x);
            counting = false;
            if (t >= 1) during += allocations.load();
            accelerated += r.accelerated;
            shifted += r.shift;
            v_t = x - x_t;
            x_t = x;
        }
        std::printf("block descent, threads %d, %s, %d colours: %ld allocations in 3 steps (%d accelerated sweeps, "
                    "shifted %.3g m)\n",
                    threads, pin ? "a pin" : "no pin", vbd.num_colours(), during, accelerated, shifted);
        if (during != 0 || accelerated == 0 || !x.allFinite() || (shifted > 0.0) == pin) ++failures;
    }
    return failures == 0 ? 0 : 1;
}
