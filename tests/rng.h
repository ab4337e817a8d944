/* rng.h — the tests' random numbers: xorshift64 uniform in (0, 1) and a
 * Box-Muller normal. The including file defines `static uint64_t rng`, its
 * seed, before the #include, so each test keeps its own reproducible stream. */
#ifndef BTF_TEST_RNG_H
#define BTF_TEST_RNG_H
#include <math.h>
#include <stdint.h>

static inline double urand(void)
{
  rng ^= rng << 13;
  rng ^= rng >> 7;
  rng ^= rng << 17;
  return ((rng >> 11) + 0.5) / 9007199254740992.0;
}
static inline double nrand(void) { return sqrt(-2 * log(urand())) * cos(6.283185307179586 * urand()); }
#endif
