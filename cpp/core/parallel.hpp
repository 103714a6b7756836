#pragma once
// The library's one parallel loop (internal): OpenMP over [0, n) with pb4u's thread setting, and a
// plain loop for one thread (libgomp allocates a fresh team for every one-thread region).
#include "pb4u/threads.hpp"

#ifdef PB4U_WITH_OPENMP
#include <omp.h>
#endif

namespace pb4u::detail {

/// Calls body(i, thread) for i in [0, n), statically partitioned; `thread` < num_threads().
template <class I, class Body>
void parallel_for(I n, Body&& body) {
#ifdef PB4U_WITH_OPENMP
    const int threads = num_threads();
    if (threads > 1 && n > 1) {
#pragma omp parallel for schedule(static) num_threads(threads)
        for (I i = 0; i < n; ++i) body(i, omp_get_thread_num());
        return;
    }
#endif
    for (I i = 0; i < n; ++i) body(i, 0);
}

/// The same with dynamic scheduling in chunks of `chunk` (uneven work such as BVH queries).
template <class I, class Body>
void parallel_for_dynamic(I n, int chunk, Body&& body) {
#ifdef PB4U_WITH_OPENMP
    const int threads = num_threads();
    if (threads > 1 && n > chunk) {
#pragma omp parallel for schedule(dynamic, chunk) num_threads(threads)
        for (I i = 0; i < n; ++i) body(i, omp_get_thread_num());
        return;
    }
#endif
    (void)chunk;
    for (I i = 0; i < n; ++i) body(i, 0);
}

}  // namespace pb4u::detail
