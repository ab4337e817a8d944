/* parse.c — numbers from text (core.h): one strict rule for every way in. */
#include "core/core.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>

int btf_parse_long(const char *s, long lo, long hi, long *out)
{
  if (!s) return -1;
  char *end;
  errno = 0;
  const long x = strtol(s, &end, 10);
  if (errno || end == s || *end || x < lo || x > hi) return -1;
  *out = x;
  return 0;
}

int btf_parse_int(const char *s, int lo, int hi, int *out)
{
  long x;
  if (btf_parse_long(s, lo, hi, &x)) return -1;
  *out = (int)x;
  return 0;
}

int btf_parse_double(const char *s, double lo, double hi, double *out)
{
  if (!s) return -1;
  char *end;
  errno = 0;
  const double x = strtod(s, &end);
  if (errno || end == s || *end || !isfinite(x) || !(x >= lo && x <= hi)) return -1;
  *out = x;
  return 0;
}

int btf_parse_u64(const char *s, uint64_t *out)
{
  if (!s) return -1;
  const char *p = s;
  while (*p == ' ' || *p == '\t') p++;
  if (*p == '-' || *p == '+') return -1;
  char *end;
  errno = 0;
  const unsigned long long x = strtoull(s, &end, 0);
  if (errno || end == s || *end) return -1;
  *out = x;
  return 0;
}
