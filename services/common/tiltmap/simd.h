// The fast paths this build may take, decided at compile time in one place.
//
//   TILTMAP_SSE2            SSE2 intrinsics (every x86-64 CPU has them): <immintrin.h> is included
//   TILTMAP_X86_ASM         the few lines of x86-64 inline assembly (mls_grid's cell walk)
//   TILTMAP_TARGET_CLONES   a function compiled for AVX-512 and AVX2 too, the one the CPU can run
//                           picked at load time (empty where there is no such thing)
//
// Every fast path has a plain C++ twin.  Configure with -DTILTMAP_SIMD=OFF (it defines
// TILTMAP_NO_SIMD) to build only the twins: `make test` builds that tree's unit tests and runs them,
// and it is what an ARM board (a Raspberry Pi, a Jetson) gets anyway.
#pragma once

#if !defined(TILTMAP_NO_SIMD) && defined(__SSE2__)
#define TILTMAP_SSE2 1
#include <immintrin.h>
#endif

#if !defined(TILTMAP_NO_SIMD) && defined(__x86_64__)
#define TILTMAP_X86_ASM 1
#endif

#if !defined(TILTMAP_NO_SIMD) && defined(__x86_64__) && defined(__GNUC__) && defined(__linux__)
#define TILTMAP_TARGET_CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define TILTMAP_TARGET_CLONES
#endif
