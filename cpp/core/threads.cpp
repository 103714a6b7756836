#include "pb4u/threads.hpp"

#include <cstdlib>
#include <string>
#include <thread>

#include "pb4u/error.hpp"

#ifdef PB4U_WITH_OPENMP
#include <omp.h>
#endif

namespace pb4u {
namespace {

int default_threads() {
    if (const char* env = std::getenv("PB4U_NUM_THREADS")) {
        char* end = nullptr;
        const long n = std::strtol(env, &end, 10);
        if (end != env && *end == '\0' && n >= 1 && n <= 4096) return static_cast<int>(n);
    }
    const unsigned hw = std::thread::hardware_concurrency();
    return hw == 0 ? 1 : static_cast<int>(hw);
}

int& thread_setting() {
    static int n = default_threads();
    return n;
}

}  // namespace

void set_num_threads(int n) {
    PB4U_CHECK(n >= 1, "The number of threads must be at least 1, not ", n, ".");
    thread_setting() = n;
#ifdef PB4U_WITH_OPENMP
    omp_set_num_threads(n);
#endif
}

int num_threads() { return thread_setting(); }

bool has_openmp() {
#ifdef PB4U_WITH_OPENMP
    return true;
#else
    return false;
#endif
}

}  // namespace pb4u
