#pragma once
/// One thread setting for the whole library, reached from C++, Python and the tools.

namespace pb4u {

/// Sets the number of threads every parallel region of libpb4u uses (n >= 1).
void set_num_threads(int n);

/// Returns the number of threads libpb4u uses. The default is the PB4U_NUM_THREADS environment
/// variable when set, otherwise the number of processors.
int num_threads();

/// Returns true when libpb4u was built with OpenMP.
bool has_openmp();

}  // namespace pb4u
