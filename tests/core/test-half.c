/* test-half.c — float <-> half conversion used by HALF stored BTFs, against
 * the independent reference in util.h (bisection over half codes). */
#include "check.h"
#include "core/exrio-private.h"
#include "util.h"

#include <stdint.h>

static uint32_t bits(float f)
{
  uint32_t u;
  memcpy(&u, &f, 4);
  return u;
}

static float from_bits(uint32_t u)
{
  float f;
  memcpy(&f, &u, 4);
  return f;
}

/* 1 if our round trip equals the reference, bit for bit (NaN: any NaN). */
static int same_round(float x)
{
  float got = btf__half_to_float(btf__float_to_half(x)), want = tu_half_round(x);
  if (isnan(want)) return isnan(got);
  return bits(got) == bits(want);
}

int main(void)
{
  /* every half decodes to its defined value */
  int bad = 0;
  for (unsigned h = 0; h < 65536; h++) {
    double want = tu_half_value(h);
    float got = btf__half_to_float((uint16_t)h);
    if (isnan(want) ? !isnan(got) : ((double)got != want || !signbit(got) != !signbit(want))) bad++;
  }
  CHECK_MSG(bad == 0, "%d halves decode wrongly", bad);

  /* every finite half re-encodes to itself */
  bad = 0;
  for (unsigned h = 0; h < 65536; h++) {
    if (((h >> 10) & 31) == 31) continue;
    if (btf__float_to_half(btf__half_to_float((uint16_t)h)) != h) bad++;
  }
  CHECK_MSG(bad == 0, "%d halves do not survive float -> half", bad);

  /* a sweep over all float bit patterns (every 4099th) */
  bad = 0;
  long n = 0;
  for (uint64_t u = 0; u < (1ULL << 32); u += 4099, n++)
    if (!same_round(from_bits((uint32_t)u))) bad++;
  CHECK_MSG(bad == 0, "%d of %ld sampled floats round differently from the reference", bad, n);

  /* dense around the hard places: ties, normal/subnormal edge, overflow edge */
  const float centres[] = {1.0f, 1.5f, 0x1p-14f, 0x1p-24f, 0x1p-25f, 65504.0f, 65520.0f,
                           1024.0f, 2048.0f, 3.0f * 0x1p-24f, 0x1.ffcp-15f};
  bad = 0;
  for (size_t c = 0; c < sizeof centres / sizeof centres[0]; c++)
    for (int d = -3000; d <= 3000; d++) {
      float x = from_bits(bits(centres[c]) + d);
      if (!same_round(x) || !same_round(-x)) bad++;
    }
  CHECK_MSG(bad == 0, "%d floats near edges round differently from the reference", bad);

  /* known answers */
  CHECK(btf__float_to_half(1.0f) == 0x3c00);
  CHECK(btf__float_to_half(-2.0f) == 0xc000);
  CHECK(btf__float_to_half(65504.0f) == 0x7bff);
  CHECK(btf__float_to_half(65519.0f) == 0x7bff);     /* rounds down to max */
  CHECK(btf__float_to_half(65520.0f) == 0x7c00);     /* tie to even: Inf */
  CHECK(btf__float_to_half(1e6f) == 0x7c00);
  CHECK(btf__float_to_half(-1e6f) == 0xfc00);
  CHECK(btf__float_to_half(INFINITY) == 0x7c00);
  CHECK((btf__float_to_half(NAN) & 0x7c00) == 0x7c00 && (btf__float_to_half(NAN) & 0x3ff));
  CHECK(btf__float_to_half(1.0f + 0x1p-11f) == 0x3c00);        /* tie -> even */
  CHECK(btf__float_to_half(1.0f + 3 * 0x1p-11f) == 0x3c02);    /* tie -> even (up) */
  CHECK(btf__float_to_half(0x1p-24f) == 0x0001);               /* smallest subnormal */
  CHECK(btf__float_to_half(0x1p-25f) == 0x0000);               /* tie -> even zero */
  CHECK(btf__float_to_half(0x1.000002p-25f) == 0x0001);
  CHECK(btf__float_to_half(3 * 0x1p-25f) == 0x0002);           /* 1.5 ulp tie -> 2 */
  CHECK(btf__float_to_half(-0.0f) == 0x8000);
  CHECK(btf__float_to_half(0x1.ff8p-15f) == 0x03ff);           /* largest subnormal */
  CHECK(btf__float_to_half(0x1.ffcp-15f) == 0x0400);           /* tie -> even: normal */
  CHECK(btf__float_to_half(0x1.ffep-15f) == 0x0400);           /* rounds up to normal */
  return check_result("half");
}
