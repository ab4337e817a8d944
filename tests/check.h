/* check.h — the smallest test harness: CHECK prints the failing expression
 * with file and line and counts it (CHECK_EQ and CHECK_NEAR print both
 * sides as well); main returns check_result(). A test
 * must be able to fail, so every CHECK compares against an independent
 * computation or a known answer. Exit 77 means "skipped" to meson. */
#ifndef BTF_CHECK_H
#define BTF_CHECK_H
#include <math.h>
#include <stdio.h>

static int check_failures, check_count;

#define CHECK(cond)                                                            \
  do {                                                                         \
    check_count++;                                                             \
    if (!(cond)) {                                                             \
      check_failures++;                                                        \
      fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
    }                                                                          \
  } while (0)

#define CHECK_MSG(cond, ...)                                                   \
  do {                                                                         \
    check_count++;                                                             \
    if (!(cond)) {                                                             \
      check_failures++;                                                        \
      fprintf(stderr, "%s:%d: CHECK failed: %s: ", __FILE__, __LINE__, #cond); \
      fprintf(stderr, __VA_ARGS__);                                            \
      fputc('\n', stderr);                                                     \
    }                                                                          \
  } while (0)

/* a == b for integers (long long), printing both sides when not */
#define CHECK_EQ(a, b)                                                         \
  do {                                                                         \
    long long ea_ = (long long)(a), eb_ = (long long)(b);                      \
    CHECK_MSG(ea_ == eb_, "%lld vs %lld", ea_, eb_);                           \
  } while (0)

/* |a-b| <= tol * max(1, |b|) */
#define CHECK_NEAR(a, b, tol)                                                  \
  do {                                                                         \
    double ca_ = (a), cb_ = (b);                                               \
    double sc_ = fabs(cb_) > 1 ? fabs(cb_) : 1;                                \
    CHECK_MSG(fabs(ca_ - cb_) <= (tol) * sc_, "%.9g vs %.9g (tol %g)", ca_, cb_, (double)(tol)); \
  } while (0)

/* A test that ran no check proved nothing: it fails (a skip is exit 77,
 * before this). */
static inline int check_result(const char *name)
{
  fprintf(stderr, "%s: %d checks, %d failed\n", name, check_count, check_failures);
  if (!check_count) fprintf(stderr, "%s: no check ran: a test that cannot fail\n", name);
  return check_failures || !check_count ? 1 : 0;
}
#endif
