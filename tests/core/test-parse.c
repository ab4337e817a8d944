/* test-parse.c — the numbers-from-text rule (core.h btf_parse_*): every way
 * in (config, options, device replies, btf-emu) takes a number only when the
 * whole string is one, in range, finite, without a wrapped sign; on refusal
 * *out keeps what it had. Known answers, including the edges strtol and
 * strtod get wrong when used bare: trailing text, an empty string, ERANGE,
 * "nan"/"inf", and strtoull's silent wrap of "-1". And the way back for
 * durations (btf_fmt_clock), which the progress lines and btf scan share. */
#include "check.h"
#include "core/core.h"

#include <math.h>
#include <stdint.h>
#include <string.h>

static int clock_is(double s, const char *want)
{
  char b[32];
  btf_fmt_clock(b, sizeof b, s);
  if (strcmp(b, want)) fprintf(stderr, "btf_fmt_clock(%g) = '%s', not '%s'\n", s, b, want);
  return !strcmp(b, want);
}

int main(void)
{
  long l = 7;
  int i = 7;
  double d = 7;
  uint64_t u = 7;
  CHECK(btf_parse_int("12", 0, 20, &i) == 0 && i == 12);
  CHECK(btf_parse_int("-20", -20, 20, &i) == 0 && i == -20);
  i = 7;
  CHECK(btf_parse_int("12x", 0, 20, &i) == -1 && i == 7);
  CHECK(btf_parse_int("", 0, 20, &i) == -1 && i == 7);
  CHECK(btf_parse_int(NULL, 0, 20, &i) == -1 && i == 7);
  CHECK(btf_parse_int("21", 0, 20, &i) == -1 && i == 7);
  CHECK(btf_parse_int("-1", 0, 20, &i) == -1 && i == 7);
  CHECK(btf_parse_int("0x10", 0, 100, &i) == -1); /* decimal only */
  CHECK(btf_parse_int("1.5", 0, 100, &i) == -1);
  CHECK(btf_parse_long("99999999999999999999", 0, 10, &l) == -1 && l == 7); /* ERANGE */
  CHECK(btf_parse_long("9223372036854775807", 0, 9223372036854775807L, &l) == 0 &&
        l == 9223372036854775807L);
  CHECK(btf_parse_double("1e-3", 0, 1, &d) == 0 && d == 1e-3);
  CHECK(btf_parse_double("-0.5", -1, 1, &d) == 0 && d == -0.5);
  d = 7;
  CHECK(btf_parse_double("nan", -1e300, 1e300, &d) == -1 && d == 7);
  CHECK(btf_parse_double("inf", -INFINITY, INFINITY, &d) == -1 && d == 7);
  CHECK(btf_parse_double("1e400", 0, INFINITY, &d) == -1 && d == 7); /* overflow */
  CHECK(btf_parse_double("1e-400", 0, 1, &d) == -1 && d == 7);       /* underflow */
  CHECK(btf_parse_double("2", 0, 1, &d) == -1);
  CHECK(btf_parse_double("1 ", 0, 2, &d) == -1); /* trailing text, even a space */
  CHECK(btf_parse_double("", 0, 2, &d) == -1);
  CHECK(btf_parse_u64("0x10", &u) == 0 && u == 16); /* a seed may be hex */
  CHECK(btf_parse_u64("18446744073709551615", &u) == 0 && u == UINT64_MAX);
  u = 7;
  CHECK(btf_parse_u64("-1", &u) == -1 && u == 7); /* strtoull would give 2^64 - 1 */
  CHECK(btf_parse_u64(" -1", &u) == -1 && u == 7);
  CHECK(btf_parse_u64("+1", &u) == -1);
  CHECK(btf_parse_u64("18446744073709551616", &u) == -1 && u == 7);
  CHECK(btf_parse_u64("", &u) == -1 && btf_parse_u64(NULL, &u) == -1);
  CHECK(clock_is(0, "0:00") && clock_is(59.4, "0:59") && clock_is(59.6, "1:00"));
  CHECK(clock_is(3599.4, "59:59") && clock_is(3600, "1:00:00") && clock_is(90061, "25:01:01"));
  CHECK(clock_is(-1, "--:--") && clock_is(NAN, "--:--") && clock_is(INFINITY, "--:--") &&
        clock_is(2e7, "--:--"));
  return check_result("parse");
}
