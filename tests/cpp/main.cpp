// Catch2 runner with a --nthreads option that sets libpb4u's thread count.
#define CATCH_CONFIG_RUNNER
#include <catch2/catch.hpp>

#include "pb4u/threads.hpp"

int main(int argc, char* argv[]) {
    Catch::Session session;
    int nthreads = 0;
    using Catch::clara::Opt;
    session.cli(session.cli() | Opt(nthreads, "n")["--nthreads"]("threads for libpb4u (default: all)"));
    if (const int rc = session.applyCommandLine(argc, argv); rc != 0) return rc;
    if (nthreads > 0) pb4u::set_num_threads(nthreads);
    return session.run();
}
