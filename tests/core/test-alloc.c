/* test-alloc.c — btf_alloc's contract (core.h): 64-byte alignment below
 * 2 MB, 2 MB alignment (huge-page advice) from 2 MB up, every byte
 * writable, btf_calloc zeroed and refusing an overflowing n * size. Whether
 * the kernel backed a buffer with huge pages depends on its THP mode and
 * free memory, so that is reported (from /proc/self/smaps), not asserted. */
#include "check.h"
#include "core/core.h"

#include <stdint.h>
#include <stdio.h>
#include <string.h>

#define MB ((size_t)1 << 20)

/* kB of AnonHugePages in the mapping that holds p, or -1 if unknown */
static long huge_kb(const void *p)
{
  FILE *f = fopen("/proc/self/smaps", "r");
  if (!f) return -1;
  char line[256];
  int in = 0;
  long kb = -1;
  uintptr_t a = (uintptr_t)p;
  while (fgets(line, sizeof line, f)) {
    unsigned long lo, hi;
    if (sscanf(line, "%lx-%lx ", &lo, &hi) == 2 && strchr(line, '-') < strchr(line, ' ')) {
      in = a >= lo && a < hi;
      continue;
    }
    if (in && sscanf(line, "AnonHugePages: %ld kB", &kb) == 1) break;
  }
  fclose(f);
  return kb;
}

int main(void)
{
  const size_t small[] = {0, 1, 63, 64, 1000, 2 * MB - 1};
  for (size_t i = 0; i < sizeof small / sizeof *small; i++) {
    unsigned char *p = btf_alloc(small[i]);
    CHECK_MSG(p != NULL, "btf_alloc(%zu) failed", small[i]);
    if (!p) continue;
    CHECK_MSG((uintptr_t)p % 64 == 0, "btf_alloc(%zu) = %p not 64-byte aligned", small[i],
              (void *)p);
    memset(p, 0xa5, small[i]);
    btf_free(p);
  }
  const size_t large[] = {2 * MB, 3 * MB + 5, 64 * MB};
  for (size_t i = 0; i < sizeof large / sizeof *large; i++) {
    unsigned char *p = btf_alloc(large[i]);
    CHECK_MSG(p != NULL, "btf_alloc(%zu) failed", large[i]);
    if (!p) continue;
    CHECK_MSG((uintptr_t)p % (2 * MB) == 0, "btf_alloc(%zu) = %p not 2 MB aligned", large[i],
              (void *)p);
    memset(p, 0x5a, large[i]);
    size_t bad = 0;
    for (size_t k = 0; k < large[i]; k += 4093) bad += p[k] != 0x5a;
    CHECK_MSG(bad == 0 && p[large[i] - 1] == 0x5a, "btf_alloc(%zu): %zu bytes lost", large[i],
              bad);
    if (large[i] == 64 * MB)
      fprintf(stderr, "64 MB buffer: AnonHugePages %ld kB of its mapping (THP mode decides)\n",
              huge_kb(p));
    btf_free(p);
  }
  float *z = btf_calloc(3 * MB / sizeof(float), sizeof(float));
  CHECK(z != NULL);
  if (z) {
    size_t nz = 0;
    for (size_t k = 0; k < 3 * MB / sizeof(float); k++) nz += z[k] != 0;
    CHECK_MSG(nz == 0, "btf_calloc: %zu entries not zero", nz);
    CHECK((uintptr_t)z % (2 * MB) == 0);
    btf_free(z);
  }
  CHECK_MSG(btf_calloc(SIZE_MAX / 2, 4) == NULL, "btf_calloc: n * size overflow not refused");
  CHECK_MSG(btf_alloc(SIZE_MAX - 4096) == NULL, "btf_alloc: an impossible size not refused");
  btf_free(NULL);
  return check_result("alloc");
}
