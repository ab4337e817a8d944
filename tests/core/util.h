/* util.h — temp directories and small file helpers for the core tests. */
#ifndef BTF_TEST_CORE_UTIL_H
#define BTF_TEST_CORE_UTIL_H
#include <ftw.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

/* mkdtemp under $TMPDIR (or /tmp); exits on failure. */
static inline char *tu_tmpdir(const char *tag)
{
  const char *base = getenv("TMPDIR");
  if (!base || !*base) base = "/tmp";
  char *p = malloc(strlen(base) + strlen(tag) + 32);
  sprintf(p, "%s/btfd-%s-XXXXXX", base, tag);
  if (!mkdtemp(p)) {
    perror("mkdtemp");
    exit(2);
  }
  return p;
}

static int tu_rm_one(const char *path, const struct stat *st, int flag, struct FTW *f)
{
  (void)st; (void)flag; (void)f;
  return remove(path);
}

static inline void tu_rm_rf(const char *path)
{
  nftw(path, tu_rm_one, 16, FTW_DEPTH | FTW_PHYS);
}

static inline char *tu_path(const char *a, const char *b)
{
  char *p = malloc(strlen(a) + strlen(b) + 2);
  sprintf(p, "%s/%s", a, b);
  return p;
}

static inline long tu_file_size(const char *path)
{
  struct stat st;
  return stat(path, &st) ? -1 : (long)st.st_size;
}

static inline int tu_copy(const char *from, const char *to)
{
  FILE *a = fopen(from, "rb"), *b = fopen(to, "wb");
  if (!a || !b) {
    if (a) fclose(a);
    if (b) fclose(b);
    return -1;
  }
  char buf[65536];
  size_t n;
  while ((n = fread(buf, 1, sizeof buf, a)) > 0) fwrite(buf, 1, n, b);
  fclose(a);
  return fclose(b);
}

/* Reference half <-> float, written independently of core/exrio.c: the value
 * of a half is (-1)^s * 2^(e-15) * (1 + m/1024), or m * 2^-24 for e = 0. */
static inline double tu_half_value(unsigned h)
{
  unsigned s = h >> 15, e = (h >> 10) & 31, m = h & 1023;
  double v = e == 0 ? ldexp((double)m, -24) : e == 31 ? (m ? NAN : INFINITY)
                                                      : ldexp(1.0 + m / 1024.0, (int)e - 15);
  return s ? -v : v;
}

/* The float that rounding x to the nearest half (ties to even significand)
 * gives, found by bisection over the ordered positive half codes. */
static inline float tu_half_round(float x)
{
  if (isnan(x)) return x;
  double a = fabs((double)x);
  double r;
  if (a >= 65520.0) r = INFINITY;
  else {
    unsigned lo = 0, hi = 0x7bff; /* values increase with the code */
    while (hi - lo > 1) {
      unsigned mid = (lo + hi) / 2;
      if (tu_half_value(mid) <= a) lo = mid;
      else hi = mid;
    }
    double dl = a - tu_half_value(lo), dh = tu_half_value(hi) - a;
    unsigned pick = dl < dh ? lo : dh < dl ? hi : ((lo & 1) ? hi : lo);
    if (a >= tu_half_value(0x7bff)) pick = 0x7bff;
    r = tu_half_value(pick);
  }
  return (float)(signbit(x) ? -r : r);
}
/* Runs `'exe' 'arg' 2>&1` and returns its output (up to 1 MiB, caller
 * frees); *status is pclose's status, -1 if it could not start. */
static inline char *tu_run_capture(const char *exe, const char *arg, int *status)
{
  char cmd[8192];
  snprintf(cmd, sizeof cmd, "'%s' '%s' 2>&1", exe, arg);
  FILE *p = popen(cmd, "r");
  char *out = calloc(1, 1 << 20);
  size_t n = p ? fread(out, 1, (1 << 20) - 1, p) : 0;
  *status = p ? pclose(p) : -1;
  out[n] = 0;
  return out;
}

#endif
